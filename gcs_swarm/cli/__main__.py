"""``python -m gcs_swarm.cli``: the ``gcs-swarm`` command (the tests and the demo's screenshots run it so)."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())

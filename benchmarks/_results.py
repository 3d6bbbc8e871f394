"""Where the benchmarks write their JSON: outside the repository, by default.

``$GCS_SWARM_BENCH_DIR`` if set, else ``~/.cache/gcs-swarm/benchmarks`` (a benchmark's results
are this machine's figures, not sources); each script prints the file it wrote.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

__all__ = ["results_dir", "write_results"]


def results_dir() -> Path:
    """The directory the benchmarks write to (created)."""
    env = os.environ.get("GCS_SWARM_BENCH_DIR")
    d = Path(env).expanduser() if env else Path.home() / ".cache" / "gcs-swarm" / "benchmarks"
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_results(name: str, data: dict[str, Any]) -> Path:
    """Write ``data`` (with the machine's facts) to ``NAME.json`` in :func:`results_dir`; its path."""
    out = results_dir() / f"{name}.json"
    out.write_text(json.dumps({"benchmark": name, "python": sys.version.split()[0], "machine": platform.machine(),
                               "cpus": os.cpu_count(), **data}, indent=2) + "\n")
    return out

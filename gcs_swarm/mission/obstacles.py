"""The mission's static obstacles: :class:`~gcs_swarm.control.obstacles.ObstacleSet`, re-exported.

The geometry lives in :mod:`gcs_swarm.control.obstacles` (the controller's repulsion and the
flight log's analysis read it; ``mission -> control`` is the import direction).
"""

from ..control.obstacles import ObstacleSet

__all__ = ["ObstacleSet"]

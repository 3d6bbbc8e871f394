"""The point-mass vehicle model, re-exported from :mod:`gcs_swarm.dynamics`.

The model lives on the ground-station side so that the ground station (its offline flight and
feasibility prediction) never imports the simulator; the simulator flies the same airframe.
"""

from gcs_swarm.dynamics import Disturbance, PointMassModel, VehicleLimits, saturate_norm

__all__ = ["Disturbance", "PointMassModel", "VehicleLimits", "saturate_norm"]

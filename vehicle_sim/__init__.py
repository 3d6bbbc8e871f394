"""vehicle_sim: a lightweight SITL-style fleet of MAVLink vehicles (ArduCopter or PX4 flavour)."""

from .dynamics import Disturbance, PointMassModel, VehicleLimits, saturate_norm

__version__ = "0.1.0"

__all__ = ["Disturbance", "PointMassModel", "VehicleLimits", "__version__", "saturate_norm"]

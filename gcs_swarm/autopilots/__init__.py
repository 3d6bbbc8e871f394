"""One profile per autopilot the ground station flies: ArduCopter and PX4.

Everything on the ground-station side that differs between them (modes, the entry into the
flying mode, take-off, the GCS-loss failsafe's parameters, the loop delay, the drag
feed-forward) is read from :func:`profile_for`, never from a table of its own::

    from gcs_swarm.autopilots import profile_for
    p = profile_for(vehicle.session.autopilot)
    await vehicle.set_mode(p.flying_mode)          # GUIDED / OFFBOARD
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from ..errors import ModeError
from .arducopter import ARDUCOPTER
from .base import AutopilotKind, AutopilotProfile, GcsLossParams
from .px4 import PX4
from .readiness import FORCE_DISARM_MAGIC, MAV_SYS_STATUS_PREARM_CHECK, ReadinessFacts

__all__ = ["ARDUCOPTER", "FORCE_DISARM_MAGIC", "MAV_SYS_STATUS_PREARM_CHECK", "PROFILES", "PX4", "AutopilotKind",
           "AutopilotProfile", "GcsLossParams", "ReadinessFacts", "profile_for"]

#: The autopilots the ground station can fly, by kind.
PROFILES: Mapping[AutopilotKind, AutopilotProfile] = MappingProxyType(
    {p.kind: p for p in (ARDUCOPTER, PX4)})


def profile_for(kind: AutopilotKind | str) -> AutopilotProfile:
    """The profile of autopilot ``kind`` (an :class:`AutopilotKind` or its value, "ardupilot" / "px4").

    Raises
    ------
    ModeError
        For an autopilot the ground station cannot fly (``GENERIC``), naming the ones it can.
    """
    try:
        return PROFILES[AutopilotKind(kind)]
    except (KeyError, ValueError):
        raise ModeError(f"no autopilot profile for {kind!r}: the ground station flies "
                        f"{', '.join(p.name for p in PROFILES.values())}") from None

"""Geofences: built from the mission, checked against its plan, uploaded to every autopilot.

- :mod:`.geometry`: :class:`Fence` and :class:`Zone` (pure, mission frame, local NED).
- :mod:`.envelope`: :func:`mission_fence` (the ``geofence:`` section or the envelope + margin)
  and :func:`check_fence` (does the plan stay inside).
- :mod:`.items`: the fence as MAVLink mission items (MAV_MISSION_TYPE_FENCE, lat/lon from
  each vehicle's origin) and as each autopilot's parameters.

The upload itself (mission protocol, parameters, read-back, restore) is
:mod:`gcs_swarm.live.geofence`'s.
"""

from __future__ import annotations

from .envelope import FenceVerdict, check_fence, mission_fence
from .geometry import Fence, Zone, envelope_polygon

__all__ = ["Fence", "FenceVerdict", "Zone", "check_fence", "envelope_polygon", "mission_fence"]

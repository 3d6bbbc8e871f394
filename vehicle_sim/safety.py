"""A simulated autopilot's battery and geofence, and the failsafes they trigger.

Every poll of an armed vehicle (:meth:`SafetyFailsafes._safety_poll`) drains its pack
(:mod:`vehicle_sim.battery`, by the thrust its airframe makes) and judges its position against
its fence (:mod:`vehicle_sim.geofence`). The failsafes act as the real ones do:

- **battery**: ArduCopter, ``BATT_LOW_VOLT`` > 0 and the pack under it for ``BATT_LOW_TIMER``
  seconds: "Battery 1 is low", then ``BATT_FS_LOW_ACT`` (1 land, 2 RTL, 3 SmartRTL (RTL), 4
  SmartRTL or land, 5 terminate). PX4: the remaining fraction under ``BAT_LOW_THR`` and
  ``COM_LOW_BAT_ACT`` 2 (land) / 3 (return at the critical level).
- **fence**: the zones, the ceiling and the floor of the vehicle's fence, its action once per
  breach.

``SIM_BATT_VOLTAGE`` (ArduCopter) forces the pack's voltage, as in SITL; the fleet's
``set_battery_voltage`` and vehicle-sim's ``--batt-voltage IDX@T=V`` do the same on either flavour.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from .autopilot_base import POLL_S
from .battery import Battery, thrust_ratio
from .geofence import FenceCheck, fence_action_mode
from .modes import Behaviour, ModeSpec
from .setpoints import SetpointHandling

__all__ = ["SafetyFailsafes"]


class SafetyFailsafes(SetpointHandling):
    """Battery and geofence (see the module)."""

    _missions: dict[int, list[Any]]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.battery = Battery(cells=4 if self.px4 else 3)
        self._batt_sim_v = self.params["SIM_BATT_VOLTAGE"] if not self.px4 else math.nan
        self._batt_low_since = math.inf
        self._batt_failsafe = False
        self._fence: tuple[int, FenceCheck] | None = None
        self._fence_breached = False
        self._floor_armed = False
        self.fence_breaches = 0

    def _enter(self, spec: ModeSpec, now_s: float) -> None:
        raise NotImplementedError  # FlightModes'

    def _safety_poll(self, now_s: float, on_ground: bool) -> bool:
        """Drain the pack, judge the fence; True if a failsafe changed the mode."""
        st, i = self.state, self.index
        b = self.battery
        if not self.px4 and self.params["SIM_BATT_VOLTAGE"] != self._batt_sim_v:
            self._batt_sim_v = self.params["SIM_BATT_VOLTAGE"]  # SITL's knob: the pack reads it from now on
            b.force_voltage(self._batt_sim_v)
        b.apply_due(now_s)
        b.step(POLL_S, 0.0 if on_ground else thrust_ratio(st.model.accel_ned_mps2[i]), armed=True)
        if self._battery_failsafe(now_s, on_ground):
            return True
        return self._fence_failsafe(now_s, on_ground)

    # ---- battery --------------------------------------------------------------------------
    def _battery_failsafe(self, now_s: float, on_ground: bool) -> bool:
        if self._batt_failsafe or on_ground:
            return False
        pr, b = self.params, self.battery
        if self.px4:
            act = int(pr["COM_LOW_BAT_ACT"])
            low = b.soc < pr["BAT_LOW_THR"] or b.voltage_v < 3.5 * b.cells
            mode = {2: "LAND", 3: "RTL"}.get(act)
            delay = 0.0
        else:
            low = pr["BATT_LOW_VOLT"] > 0 and b.voltage_v < pr["BATT_LOW_VOLT"]
            act = int(pr["BATT_FS_LOW_ACT"])
            mode = {1: "LAND", 2: "RTL", 3: "RTL", 4: "RTL"}.get(act)
            delay = pr["BATT_LOW_TIMER"]
        if not low:
            self._batt_low_since = math.inf
            return False
        if self._batt_low_since == math.inf:
            self._batt_low_since = now_s
        if now_s - self._batt_low_since < delay:
            return False
        self._batt_failsafe = True
        self._text(mav.MAV_SEVERITY_CRITICAL, f"Battery 1 is low {b.voltage_v:.2f}V" if not self.px4
                   else "Low battery level! Landing" if mode == "LAND" else "Low battery level!")
        if (not self.px4 and act == 5) or mode is None:
            if not self.px4 and act == 5:
                self._set_armed(False, now_s)
                return True
            return False
        self._enter(self.flavour.mode(mode), now_s)
        return True

    # ---- geofence -------------------------------------------------------------------------
    def _fence_zones(self) -> FenceCheck:
        items = self._missions.get(mav.MAV_MISSION_TYPE_FENCE, [])
        if self._fence is None or self._fence[0] != id(items):
            st, i = self.state, self.index
            self._fence = (id(items), FenceCheck(items, lambda lat, lon: st.lla_to_ned(i, lat, lon, 0.0)[:2]))
        return self._fence[1]

    def _fence_breach(self, pos: Any) -> str | None:
        pr = self.params
        alt = -float(pos[2])
        zones = self._fence_zones()
        if self.px4:
            if pr["GF_ACTION"] == 0:
                return None
            if 0 < pr["GF_MAX_VER_DIST"] < alt:
                return f"altitude {alt:.1f} m above the {pr['GF_MAX_VER_DIST']:g} m maximum"
            if 0 < pr["GF_MAX_HOR_DIST"] < math.hypot(pos[0], pos[1]):
                return "beyond the maximum distance from home"
            return zones.horizontal_breach((float(pos[0]), float(pos[1])))
        if pr["FENCE_ENABLE"] < 1:
            return None
        bits = int(pr["FENCE_TYPE"])
        if bits & 1 and alt > pr["FENCE_ALT_MAX"]:
            return f"altitude {alt:.1f} m above the {pr['FENCE_ALT_MAX']:g} m maximum"
        if bits & 8:
            if alt > pr["FENCE_ALT_MIN"]:
                self._floor_armed = True
            elif self._floor_armed:
                return f"altitude {alt:.1f} m under the {pr['FENCE_ALT_MIN']:g} m minimum"
        if bits & 2 and math.hypot(pos[0], pos[1]) > pr["FENCE_RADIUS"]:
            return "outside the circle fence"
        if bits & 4:
            return zones.horizontal_breach((float(pos[0]), float(pos[1])))
        return None

    def _fence_failsafe(self, now_s: float, on_ground: bool) -> bool:
        if on_ground:
            return False
        why = self._fence_breach(self.state.model.pos_ned_m[self.index])
        if why is None:
            self._fence_breached = False
            return False
        if self._fence_breached:
            return False
        self._fence_breached = True
        self.fence_breaches += 1
        self._text(mav.MAV_SEVERITY_CRITICAL, ("Geofence violated: " if self.px4 else "Fence Breached: ") + why)
        action = self.params["GF_ACTION"] if self.px4 else self.params["FENCE_ACTION"]
        mode, disarm = fence_action_mode(self.px4, action)
        if disarm:
            self._set_armed(False, now_s)
            return True
        if mode is None:
            return False
        spec = self.flavour.mode(self.flavour.hold_mode if mode == "HOLD" else mode)
        if spec is self.mode or (self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL) and mode != "LAND"):
            return False
        self._enter(spec, now_s)
        return True

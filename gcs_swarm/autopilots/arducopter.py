"""ArduCopter's profile: what the ground station relies on when it flies one.

Where each value comes from:

- ``GUIDED`` takes SET_POSITION_TARGET_LOCAL_NED at once, no stream needed before it; without a
  setpoint for ``GUID_TIMEOUT`` (3 s) it brakes on its current path and hovers, still in GUIDED
  (README "The simulated fleet"; docs/real_autopilots.md: "ArduCopter hovers braked in GUIDED").
- ``BRAKE`` is its hold (mode 17, ArduCopter/mode.h); ``LAND``; an RTL is confirmed by ``RTL``,
  ``SMART_RTL`` or the ``LAND`` it ends in (:mod:`gcs_swarm.live.landing`).
- Take-off is GUIDED, arm, MAV_CMD_NAV_TAKEOFF with the altitude above home, lat/lon 0 meaning
  "here" (README "Flying a mission"; :meth:`gcs_swarm.link.outbox.Outbox.takeoff`); a setpoint
  sent while it climbs replaces the take-off target, so none is sent until it is up.
- Its parameter protocol casts an integer to PARAM_VALUE's float.
- GCS loss: ``FS_GCS_ENABLE`` 5 (land) / 1 (RTL) / 0 (off), ``FS_GCS_TIMEOUT`` 2-120 s, both
  default off / 5 s (README "Flying a mission", :mod:`gcs_swarm.live.failsafe`); they act on
  the HEARTBEATs of ``SYSID_MYGCS``.
- Loop delay 0.15 s, the general allowance :data:`gcs_swarm.control.timescale.LOOP_LATENCY_S`
  (without it the last seconds of each stage went unstable on real ArduCopter SITL;
  benchmarks/README.md).
- No drag feed-forward: its velocity loop holds the reference by itself (docs/autopilot_models.md).
- Geofence (AC_Fence): ``FENCE_ENABLE`` 1; ``FENCE_TYPE`` bits 1 ceiling, 2 circle round home,
  4 polygons and circles of the uploaded fence, 8 floor; ``FENCE_ALT_MAX`` 10-1000 m above
  home, ``FENCE_ALT_MIN`` (enforced once reached), ``FENCE_MARGIN``; ``FENCE_ACTION`` 0 report,
  1 RTL (or land), 2 land, 4 brake (or land).
- Battery failsafe: ``BATT_LOW_VOLT`` [V] (0 off) and ``BATT_FS_LOW_ACT`` 1 land / 2 RTL,
  after ``BATT_LOW_TIMER`` s under it (default 10 s: 2 s here, for the backstop to act in time).
"""

from __future__ import annotations

from .base import AutopilotKind, AutopilotProfile, BatteryParams, FenceParams, GcsLossParams
from .readiness import ARDUPILOT_READINESS

__all__ = ["ARDUCOPTER", "ARDUCOPTER_MODES"]

#: ArduCopter's ``custom_mode`` numbers (ArduCopter/mode.h), as HEARTBEAT carries them and
#: MAV_CMD_DO_SET_MODE's param2 takes them (:mod:`gcs_swarm.link.modes` encodes them).
ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
    "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27,
}

ARDUCOPTER = AutopilotProfile(
    kind=AutopilotKind.ARDUPILOT,
    name="ArduCopter",
    plant="arducopter",
    flying_mode="GUIDED",
    hold_mode="BRAKE",
    land_mode="LAND",
    rtl_modes=("RTL", "SMART_RTL", "LAND"),
    takeoff="command",
    mode_entry_stream_s=0.0,
    takeoff_alt_amsl=False,
    command_unset=0.0,
    param_int_bytewise=False,
    loop_latency_s=0.15,
    drag_feedforward_per_s=0.0,
    consistent_velocity=False,
    setpoint_timeout_s=3.0,
    gcs_loss=GcsLossParams(action_param="FS_GCS_ENABLE", land=5, rtl=1, off=0,
                           timeout_param="FS_GCS_TIMEOUT", timeout_min_s=2.0, timeout_max_s=120.0,
                           timeout_whole_s=False),
    readiness=ARDUPILOT_READINESS,
    fence=FenceParams(enable_param="FENCE_ENABLE", type_param="FENCE_TYPE",
                      type_bits=(("ceiling", 1), ("circle", 2), ("polygon", 4), ("floor", 8)),
                      ceiling_param="FENCE_ALT_MAX", floor_param="FENCE_ALT_MIN", action_param="FENCE_ACTION",
                      actions=(("report", 0), ("rtl", 1), ("land", 2), ("hold", 4)), margin_param="FENCE_MARGIN",
                      ceiling_range_m=(10.0, 1000.0)),
    battery=BatteryParams(capacity_param="BATT_CAPACITY", low_param="BATT_LOW_VOLT", low_is_fraction=False, action_param="BATT_FS_LOW_ACT",
                          land=1, rtl=2, also_set=(("BATT_LOW_TIMER", 2.0),)),
)

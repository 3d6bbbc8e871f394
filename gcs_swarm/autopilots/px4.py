"""PX4's profile: what the ground station relies on when it flies one.

Where each value comes from:

- ``OFFBOARD`` is entered only after more than a second of setpoints at more than 2 Hz: the
  ground station streams 1.5 s (a hold where each vehicle stands) before it asks for the mode;
  without a setpoint for ``COM_OF_LOSS_T`` (1 s) it leaves OFFBOARD (docs/real_autopilots.md).
- ``HOLD`` (AUTO.LOITER) is its hold; ``LAND``; an RTL is confirmed by ``RTL`` or the ``LAND``
  it ends in.
- Take-off is a setpoint stream, OFFBOARD, arm, and the stream climbs it (README "Flying a
  mission"); MAV_CMD_NAV_TAKEOFF's altitude is AMSL (docs/real_autopilots.md), NaN meaning "here".
- Its parameter protocol copies an integer's bytes into PARAM_VALUE's float.
- GCS loss: ``NAV_DLL_ACT`` 3 (land) / 2 (Return) / 0 (off), ``COM_DL_LOSS_T`` whole seconds
  5-300 (default off / 10 s); ``COM_OBL_RC_ACT`` 5 (Hold when the setpoints stop), where its
  default without RC is Return: a swarm returning at once flies crossing lines home (a trio
  came 0.69 m apart in vehicle-sim) (README "Flying a mission", :mod:`gcs_swarm.live.failsafe`).
- Loop delay 0.2 s: PX4 answers later than ArduCopter. Measured on PX4 SIH (7 instances,
  seven_real, cap 1.43 rad/s at 0.15 s): the last ~4 s of every stage oscillated at ~5 rad/s,
  saturated at 3 m/s^2 (deadline errors 0.21-0.55 m against a 0.4 m tolerance); at 0.3 s
  (1.0 rad/s) ten real PX4 were 0.32 / 0.35 m off quick_demo's restore deadline (tolerance
  0.3 m); 0.2 s (1.25 rad/s) flew the same start within 0.23 m and seven_real within 0.18 m,
  and offline it still rides out 0.15 s of extra latency (benchmarks/README.md).
- Drag feed-forward 0.78 1/s, the linear drag of its SIH airframe fitted to the recording (a
  real airframe has less: ``--px4-drag``), since its velocity loop closes none on it; its
  reported velocity wanders ~0.2 m/s against its own positions and is made consistent first
  (README "Setpoints", docs/autopilot_models.md, :mod:`gcs_swarm.flight.estimate`).
"""

from __future__ import annotations

from .base import AutopilotKind, AutopilotProfile, BatteryParams, FenceParams, GcsLossParams
from .readiness import PX4_READINESS

__all__ = ["PX4", "PX4_MODES", "PX4_MODE_ALIASES"]

# PX4 main modes (px4_custom_mode.h) and AUTO sub modes.
_PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
             "STABILIZED": 7, "RATTITUDE": 8}

#: PX4 mode names -> (main mode, sub mode), packed into bits 16..23 and 24..31 of
#: ``custom_mode`` and taken as MAV_CMD_DO_SET_MODE's param2 / param3
#: (:mod:`gcs_swarm.link.modes` encodes them). Short names as QGroundControl shows them.
PX4_MODES: dict[str, tuple[int, int]] = {
    **{name: (main, 0) for name, main in _PX4_MAIN.items() if name != "AUTO"},
    "HOLD": (4, 3), "TAKEOFF": (4, 2), "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6),
    "READY": (4, 1), "FOLLOW_TARGET": (4, 8), "PRECLAND": (4, 9),
}
#: Other names of PX4's modes, as operators and other ground stations write them.
PX4_MODE_ALIASES: dict[str, str] = {
    "LOITER": "HOLD", "AUTO.LOITER": "HOLD", "AUTO.TAKEOFF": "TAKEOFF", "AUTO.MISSION": "MISSION",
    "AUTO.RTL": "RTL", "AUTO.LAND": "LAND", "AUTO.READY": "READY", "POSITION": "POSCTL",
    "ALTITUDE": "ALTCTL"}

PX4 = AutopilotProfile(
    kind=AutopilotKind.PX4,
    name="PX4",
    plant="px4",
    flying_mode="OFFBOARD",
    hold_mode="HOLD",
    land_mode="LAND",
    rtl_modes=("RTL", "LAND"),
    takeoff="stream",
    mode_entry_stream_s=1.5,
    takeoff_alt_amsl=True,
    command_unset=float("nan"),
    param_int_bytewise=True,
    loop_latency_s=0.2,
    drag_feedforward_per_s=0.78,
    consistent_velocity=True,
    setpoint_timeout_s=1.0,
    gcs_loss=GcsLossParams(action_param="NAV_DLL_ACT", land=3, rtl=2, off=0,
                           timeout_param="COM_DL_LOSS_T", timeout_min_s=5.0, timeout_max_s=300.0,
                           timeout_whole_s=True, also_set=(("COM_OBL_RC_ACT", 5.0),)),
    readiness=PX4_READINESS,
    # the geofence is on with the uploaded zones and GF_ACTION (1 warning, 2 hold, 3 return,
    # 5 land); GF_MAX_VER_DIST [m above home] is its ceiling (0: none); it has no floor
    fence=FenceParams(enable_param=None, type_param=None, type_bits=(), ceiling_param="GF_MAX_VER_DIST",
                      floor_param=None, action_param="GF_ACTION",
                      actions=(("report", 1), ("hold", 2), ("rtl", 3), ("land", 5)), margin_param=None,
                      ceiling_range_m=(1.0, 10000.0)),
    # BAT_LOW_THR is a remaining fraction; COM_LOW_BAT_ACT 2 land / 3 return (at the critical level)
    battery=BatteryParams(capacity_param="BAT1_CAPACITY", low_param="BAT_LOW_THR", low_is_fraction=True, action_param="COM_LOW_BAT_ACT",
                          land=2, rtl=3),
)

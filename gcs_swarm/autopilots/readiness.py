"""What an autopilot reports about being ready to fly, and how its return altitude is set.

:class:`ReadinessFacts` is the part of an :class:`~gcs_swarm.autopilots.base.AutopilotProfile`
that the readiness board (:mod:`gcs_swarm.live.readiness`) and the fleet-wide return
(:mod:`gcs_swarm.live.fleet_actions`) read: which message carries the estimator's health and
which of its flags a position-holding flight needs, how its pre-arm failures are worded in
STATUSTEXT, and the parameter of its RTL altitude.

Both autopilots report the pre-arm state in SYS_STATUS as the sensor bit
``MAV_SYS_STATUS_PREARM_CHECK`` (present and enabled; healthy when the checks pass), GPS in
GPS_RAW_INT and home in HOME_POSITION; those are MAVLink's, not a profile's.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ARDUPILOT_READINESS", "FORCE_DISARM_MAGIC", "MAV_SYS_STATUS_PREARM_CHECK", "PX4_READINESS",
           "ReadinessFacts"]

#: SYS_STATUS sensor bit of the pre-arm checks (MAV_SYS_STATUS_SENSOR enum, MAVLink common).
MAV_SYS_STATUS_PREARM_CHECK = 0x1000_0000
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that disarms in the air (both autopilots: ArduPilot's
#: AP_Arming ``magic_force_disarm``, PX4's Commander ``21196``): the motors stop, it falls.
FORCE_DISARM_MAGIC = 21196


@dataclass(frozen=True, slots=True)
class ReadinessFacts:
    """One autopilot's readiness reports.

    Attributes
    ----------
    estimator_message : str
        The message of its estimator's health (``EKF_STATUS_REPORT``, ``ESTIMATOR_STATUS``).
    estimator_message_id : int
        Its MAVLink id (what SET_MESSAGE_INTERVAL asks for).
    estimator_needed : tuple of (int, str)
        The flags [bit, what it means] that must all be set before take-off.
    estimator_bad : tuple of (int, str)
        The flags that must all be clear.
    prearm_prefixes : tuple of str
        How its STATUSTEXT lines of failed pre-arm checks begin.
    rtl_alt_param : str
        The parameter of the altitude an RTL returns at.
    rtl_alt_units_per_m : float
        That parameter's units per metre (ArduCopter's RTL_ALT is in cm).
    rtl_alt_min_m, rtl_alt_max_m : float
        The range it takes [m].
    """

    estimator_message: str
    estimator_message_id: int
    estimator_needed: tuple[tuple[int, str], ...]
    estimator_bad: tuple[tuple[int, str], ...]
    prearm_prefixes: tuple[str, ...]
    rtl_alt_param: str
    rtl_alt_units_per_m: float
    rtl_alt_min_m: float
    rtl_alt_max_m: float


#: ArduPilot: EKF_STATUS_REPORT (id 193), EKF_STATUS_FLAGS (ardupilotmega.xml); AP_NavEKF3's
#: pre-arm needs attitude, velocities and an absolute horizontal and vertical position, and no
#: constant-position mode (no GPS yet), no "uninitialised" and no GPS glitch. ArduCopter says
#: "PreArm: ..." every 30 s while a check fails (AP_Arming::update, PREARM_DISPLAY_PERIOD);
#: RTL_ALT [cm], 200..300000 (Copter's parameter table).
ARDUPILOT_READINESS = ReadinessFacts(
    estimator_message="EKF_STATUS_REPORT",
    estimator_message_id=193,
    estimator_needed=((1, "attitude"), (2, "horizontal velocity"), (4, "vertical velocity"),
                      (8, "relative horizontal position"), (16, "absolute horizontal position"),
                      (32, "absolute vertical position")),
    estimator_bad=((128, "constant position mode"), (1024, "uninitialised"), (32768, "GPS glitching")),
    prearm_prefixes=("PreArm:",),
    rtl_alt_param="RTL_ALT",
    rtl_alt_units_per_m=100.0,
    rtl_alt_min_m=2.0,
    rtl_alt_max_m=3000.0,
)

#: PX4: ESTIMATOR_STATUS (id 230), ESTIMATOR_STATUS_FLAGS (common.xml; 1024 is a GPS glitch,
#: 2048 an accelerometer error here). Its constant-position flag is no sign of trouble: PX4 SIH
#: (v1.14, measured here) reports 0x03ff, the flag beside every position flag, while it arms and
#: flies; nor does it report SYS_STATUS's pre-arm bit (present 0x0300402f). Commander's health report says "Preflight Fail: ..."
#: (and "Arming denied: ..." when an arm is refused); RTL_RETURN_ALT [m], 0..150 (RTL parameters).
PX4_READINESS = ReadinessFacts(
    estimator_message="ESTIMATOR_STATUS",
    estimator_message_id=230,
    estimator_needed=((1, "attitude"), (2, "horizontal velocity"), (4, "vertical velocity"),
                      (8, "relative horizontal position"), (16, "absolute horizontal position"),
                      (32, "absolute vertical position")),
    estimator_bad=((1024, "GPS glitch"), (2048, "accelerometer error")),
    prearm_prefixes=("Preflight Fail:", "PreArm:"),
    rtl_alt_param="RTL_RETURN_ALT",
    rtl_alt_units_per_m=1.0,
    rtl_alt_min_m=0.0,
    rtl_alt_max_m=150.0,
)

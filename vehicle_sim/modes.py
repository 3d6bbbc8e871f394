"""Flight-mode tables and conventions of the two autopilot flavours the simulator imitates.

* **ArduCopter**: ``custom_mode`` is the mode number (GUIDED = 4); HEARTBEAT ``base_mode`` is
  STABILIZE | MANUAL_INPUT | CUSTOM_MODE (+ GUIDED_ENABLED while the position controller runs,
  + SAFETY_ARMED), as ``GCS_MAVLINK_Copter::base_mode()`` computes it.
* **PX4**: ``custom_mode`` packs ``main_mode << 16 | sub_mode << 24`` (OFFBOARD = 6 << 16,
  HOLD = AUTO(4) / LOITER(3)); ``base_mode`` is CUSTOM_MODE (+ MANUAL_INPUT | STABILIZE for
  manual modes, AUTO | GUIDED | STABILIZE for auto and offboard modes, + SAFETY_ARMED), as
  ``get_mavlink_mode_state()`` in PX4's commander does.

The simulator gives every mode one of a few :class:`Behaviour` s. Manual modes (STABILIZE,
ALT_HOLD, POSCTL...) have no pilot here, so they behave like centred sticks: hold.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from .errors import SimConfigError

__all__ = ["ARDUCOPTER", "FLAVOURS", "PX4", "Behaviour", "Flavour", "ModeSpec", "flavour_named"]


class Behaviour(enum.Enum):
    """What the simulated autopilot does in a mode."""

    HOLD = "hold"  #: brake to the stopping point and hold it (LOITER, BRAKE, HOLD, manual modes)
    GUIDED = "guided"  #: follow external setpoints (ArduCopter GUIDED, PX4 OFFBOARD)
    TAKEOFF = "takeoff"  #: climb to the takeoff altitude, then HOLD (PX4 AUTO.TAKEOFF)
    LAND = "land"  #: descend at the landing speed and disarm on touchdown
    RTL = "rtl"  #: climb to the return altitude, fly home, land


@dataclass(frozen=True, slots=True)
class ModeSpec:
    """One flight mode of a flavour.

    Attributes
    ----------
    name : str
        The name ground stations show (``GUIDED``, ``OFFBOARD``, ``HOLD``).
    custom_mode : int
        HEARTBEAT ``custom_mode`` of the mode.
    behaviour : Behaviour
        What the simulator does in it.
    armable : bool
        Whether arming is allowed in this mode.
    auto : bool
        Whether the position controller runs (ArduPilot's GUIDED_ENABLED bit, PX4's auto set).
    """

    name: str
    custom_mode: int
    behaviour: Behaviour
    armable: bool = True
    auto: bool = True


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Flavour:
    """The conventions of one autopilot family."""

    name: str
    mav_autopilot: int
    modes: tuple[ModeSpec, ...]
    boot_mode: str
    guided_mode: str
    hold_mode: str
    land_mode: str
    rtl_mode: str
    takeoff_mode: str | None
    flight_sw_version: int
    capabilities: int
    _by_name: dict[str, ModeSpec] = field(init=False, repr=False, compare=False)
    _by_custom: dict[int, ModeSpec] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {m.name: m for m in self.modes})
        object.__setattr__(self, "_by_custom", {m.custom_mode: m for m in self.modes})

    def mode(self, name: str) -> ModeSpec:
        """The mode called ``name`` (KeyError naming the known modes otherwise)."""
        try:
            return self._by_name[name.upper()]
        except KeyError:
            raise KeyError(f"{self.name} has no mode {name!r}; known: {sorted(self._by_name)}") from None

    def mode_from_custom(self, custom_mode: int) -> ModeSpec | None:
        """The mode with HEARTBEAT ``custom_mode``, or None if the flavour has none."""
        return self._by_custom.get(int(custom_mode))

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        """``custom_mode`` of MAV_CMD_DO_SET_MODE (param2 = mode or PX4 main mode, param3 = sub)."""
        main = int(param2) if math.isfinite(param2) else -1
        if self.mav_autopilot == mav.MAV_AUTOPILOT_PX4:
            return _px4(main, int(param3) if math.isfinite(param3) else 0) if main >= 0 else -1
        return main

    def base_mode(self, mode: ModeSpec, armed: bool) -> int:
        """HEARTBEAT ``base_mode`` as the real autopilot computes it."""
        f = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mav_autopilot == mav.MAV_AUTOPILOT_PX4:
            if mode.auto:
                f |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
                f |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            else:
                f |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            f |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if mode.auto:
                f |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            f |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return f


_H, _G, _T, _L, _R = Behaviour.HOLD, Behaviour.GUIDED, Behaviour.TAKEOFF, Behaviour.LAND, Behaviour.RTL

_COMMON_CAPS = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)

#: ArduCopter 4.6 (mode numbers from ArduCopter/mode.h; armable per Mode::allows_arming()).
ARDUCOPTER = Flavour(
    name="ardupilot",
    mav_autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=(
        ModeSpec("STABILIZE", 0, _H, auto=False),
        ModeSpec("ACRO", 1, _H, auto=False),
        ModeSpec("ALT_HOLD", 2, _H, auto=False),
        ModeSpec("AUTO", 3, _H, armable=False),
        ModeSpec("GUIDED", 4, _G),
        ModeSpec("LOITER", 5, _H),
        ModeSpec("RTL", 6, _R, armable=False),
        ModeSpec("CIRCLE", 7, _H, armable=False),
        ModeSpec("LAND", 9, _L, armable=False),
        ModeSpec("POSHOLD", 16, _H),
        ModeSpec("BRAKE", 17, _H, armable=False),
        ModeSpec("SMART_RTL", 21, _R, armable=False),
    ),
    boot_mode="STABILIZE",
    guided_mode="GUIDED",
    hold_mode="BRAKE",
    land_mode="LAND",
    rtl_mode="RTL",
    takeoff_mode=None,
    flight_sw_version=(4 << 24) | (6 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_DEV,
    capabilities=_COMMON_CAPS
    | mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mav.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
)

#: PX4 1.15 (main/sub modes from px4_custom_mode.h).
PX4 = Flavour(
    name="px4",
    mav_autopilot=mav.MAV_AUTOPILOT_PX4,
    modes=(
        ModeSpec("MANUAL", _px4(1), _H, auto=False),
        ModeSpec("ALTCTL", _px4(2), _H, auto=False),
        ModeSpec("POSCTL", _px4(3), _H, auto=False),
        ModeSpec("READY", _px4(4, 1), _H),
        ModeSpec("TAKEOFF", _px4(4, 2), _T),
        ModeSpec("HOLD", _px4(4, 3), _H),
        ModeSpec("MISSION", _px4(4, 4), _H),
        ModeSpec("RTL", _px4(4, 5), _R, armable=False),
        ModeSpec("LAND", _px4(4, 6), _L, armable=False),
        ModeSpec("ACRO", _px4(5), _H, auto=False),
        ModeSpec("OFFBOARD", _px4(6), _G),
        ModeSpec("STABILIZED", _px4(7), _H, auto=False),
    ),
    boot_mode="HOLD",
    guided_mode="OFFBOARD",
    hold_mode="HOLD",
    land_mode="LAND",
    rtl_mode="RTL",
    takeoff_mode="TAKEOFF",
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL,
    capabilities=_COMMON_CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
)

#: The flavours by ``--autopilot`` name.
FLAVOURS: dict[str, Flavour] = {"ardupilot": ARDUCOPTER, "px4": PX4}


def flavour_named(name: str) -> Flavour:
    """The flavour called ``name`` (``ardupilot`` or ``px4``); SimConfigError otherwise."""
    try:
        return FLAVOURS[name.lower()]
    except (KeyError, AttributeError):
        raise SimConfigError(f"unknown autopilot {name!r}; choose one of {sorted(FLAVOURS)}",
                             field="autopilot", value=name) from None

"""Flight modes per autopilot: names <-> HEARTBEAT.custom_mode, and MAV_CMD_DO_SET_MODE params.

ArduCopter numbers its modes in ``custom_mode`` directly (GUIDED = 4). PX4 packs a main mode
into bits 16..23 and a sub mode into bits 24..31 of ``custom_mode`` (OFFBOARD = 6 << 16,
HOLD = AUTO(4) << 16 | LOITER(3) << 24), and takes them as param2 / param3 of
MAV_CMD_DO_SET_MODE. Both accept MAV_CMD_DO_SET_MODE with param1 =
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, which is what the session sends.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..autopilots.arducopter import ARDUCOPTER_MODES
from ..autopilots.base import AutopilotKind  # defined with the profiles, kept importable here
from ..autopilots.px4 import PX4_MODE_ALIASES, PX4_MODES
from ..errors import ModeError

__all__ = [
    "ARDUCOPTER_MODES",
    "PX4_MODES",
    "AutopilotKind",
    "ModeCommand",
    "autopilot_kind",
    "decode_mode",
    "encode_mode",
]

# MAV_AUTOPILOT values (common.xml).
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_AUTOPILOT_PX4 = 12
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def autopilot_kind(mav_autopilot: int) -> AutopilotKind:
    """Map a ``MAV_AUTOPILOT`` value to an :class:`AutopilotKind` (anything else is GENERIC)."""
    if mav_autopilot == _MAV_AUTOPILOT_ARDUPILOTMEGA:
        return AutopilotKind.ARDUPILOT
    if mav_autopilot == _MAV_AUTOPILOT_PX4:
        return AutopilotKind.PX4
    return AutopilotKind.GENERIC


# the tables live with each autopilot's profile (gcs_swarm.autopilots), kept importable here
_ARDUCOPTER_NAMES = {v: k for k, v in ARDUCOPTER_MODES.items()}
_PX4_ALIASES = PX4_MODE_ALIASES
_PX4_NAMES = {main | (sub << 8): name for name, (main, sub) in PX4_MODES.items()}


@dataclass(frozen=True, slots=True)
class ModeCommand:
    """One flight mode of one autopilot, ready to command and to check.

    Attributes
    ----------
    name : str
        Canonical name (``"GUIDED"``, ``"OFFBOARD"``, ``"HOLD"``).
    custom_mode : int
        The ``HEARTBEAT.custom_mode`` that confirms the vehicle is in this mode.
    params : tuple of float
        param1..param3 of MAV_CMD_DO_SET_MODE.
    """

    name: str
    custom_mode: int
    params: tuple[float, float, float]


def encode_mode(kind: AutopilotKind, name: str) -> ModeCommand:
    """The :class:`ModeCommand` of mode ``name`` (case-insensitive) on autopilot ``kind``.

    Raises
    ------
    ModeError
        If the autopilot has no such mode (the message lists the modes it has).
    """
    key = name.strip().upper()
    if kind is AutopilotKind.PX4:
        key = _PX4_ALIASES.get(key, key)
        if key not in PX4_MODES:
            raise ModeError(f"PX4 has no mode {name!r}; known: {', '.join(sorted(PX4_MODES))}")
        main, sub = PX4_MODES[key]
        return ModeCommand(key, (main << 16) | (sub << 24),
                        (float(_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)))
    if kind is AutopilotKind.ARDUPILOT:
        if key not in ARDUCOPTER_MODES:
            raise ModeError(f"ArduCopter has no mode {name!r}; known: "
                            f"{', '.join(sorted(ARDUCOPTER_MODES))}")
        number = ARDUCOPTER_MODES[key]
        return ModeCommand(key, number, (float(_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0.0))
    raise ModeError(f"cannot set mode {name!r}: autopilot kind {kind} has no known mode table")


def decode_mode(kind: AutopilotKind, custom_mode: int) -> str:
    """The name of ``HEARTBEAT.custom_mode`` on autopilot ``kind`` (``"MODE(n)"`` if unknown)."""
    if kind is AutopilotKind.ARDUPILOT:
        return _ARDUCOPTER_NAMES.get(custom_mode, f"MODE({custom_mode})")
    if kind is AutopilotKind.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = _PX4_NAMES.get(main | (sub << 8))
        if name is None and main != 4:
            name = _PX4_NAMES.get(main)  # non-AUTO modes ignore the sub mode
        return name or f"MODE({main}.{sub})"
    return f"MODE({custom_mode})"

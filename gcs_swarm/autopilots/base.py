"""What a ground station must know of an autopilot to fly it: one frozen profile per autopilot.

An :class:`AutopilotProfile` holds every fact the ground station's behaviour depends on that
differs between ArduCopter and PX4: the mode it flies in and the modes it holds, lands and
returns in, how it is taken into that mode (PX4 needs a setpoint stream first), how it takes
off, the parameters of its GCS-loss failsafe, the loop delay its answer costs the controller,
the drag feed-forward its velocity loop needs, and how its parameter protocol and commands
encode values. The profiles themselves are :mod:`gcs_swarm.autopilots.arducopter` and
:mod:`gcs_swarm.autopilots.px4`, each citing where its values were measured.

This package is a leaf: it imports nothing of ``gcs_swarm`` but its errors, so that the link,
the flight kernel and the live loop all read it (``tests/test_import_direction.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from .readiness import ReadinessFacts

__all__ = ["AutopilotKind", "AutopilotProfile", "BatteryParams", "FenceParams", "GcsLossParams"]


class AutopilotKind(StrEnum):
    """Which autopilot firmware a vehicle runs, from ``HEARTBEAT.autopilot``."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    GENERIC = "generic"


@dataclass(frozen=True, slots=True)
class GcsLossParams:
    """The parameters of an autopilot's failsafe for a lost ground station.

    Attributes
    ----------
    action_param : str
        The parameter that chooses the action (``FS_GCS_ENABLE``, ``NAV_DLL_ACT``).
    land, rtl, off : int
        Its values for ``--gcs-loss land``, ``rtl`` and ``off``.
    timeout_param : str
        The parameter of the silence [s] after which it acts.
    timeout_min_s, timeout_max_s : float
        The range it takes [s].
    timeout_whole_s : bool
        It takes whole seconds only.
    also_set : tuple of (str, float)
        Further parameters written (after the two) while the failsafe is set.
    """

    action_param: str
    land: int
    rtl: int
    off: int
    timeout_param: str
    timeout_min_s: float
    timeout_max_s: float
    timeout_whole_s: bool
    also_set: tuple[tuple[str, float], ...] = ()

    def action_value(self, action: str) -> int:
        """The ``action_param`` value of ``action`` ("land", "rtl" or "off")."""
        values = {"land": self.land, "rtl": self.rtl, "off": self.off}
        if action not in values:
            raise ValueError(f"the GCS-loss action must be land, rtl or off, got {action!r}")
        return values[action]


@dataclass(frozen=True, slots=True)
class FenceParams:
    """The parameters of an autopilot's geofence (beside the zones, uploaded as mission items
    of MAV_MISSION_TYPE_FENCE).

    Attributes
    ----------
    enable_param : str or None
        Turns the fence on (``FENCE_ENABLE`` 1); None: the fence is on with its action.
    type_param : str or None
        A bit mask of what is enforced (``FENCE_TYPE``); ``type_bits`` its bits by part
        ("ceiling", "circle", "polygon", "floor").
    ceiling_param : str
        The altitude ceiling [m above home] (``FENCE_ALT_MAX``, ``GF_MAX_VER_DIST``).
    floor_param : str or None
        The floor [m above home], None where there is none.
    action_param : str
        The breach action; ``actions`` its values by ``geofence.action`` ("rtl", "land", "hold", "report").
    margin_param : str or None
        The distance [m] it keeps from the fence (``FENCE_MARGIN``), None where there is none.
    ceiling_range_m : (float, float)
        The ceilings it takes [m].
    """

    enable_param: str | None
    type_param: str | None
    type_bits: tuple[tuple[str, int], ...]
    ceiling_param: str
    floor_param: str | None
    action_param: str
    actions: tuple[tuple[str, int], ...]
    margin_param: str | None
    ceiling_range_m: tuple[float, float]

    def action_value(self, action: str) -> int:
        """The ``action_param`` value of ``action``."""
        values = dict(self.actions)
        if action not in values:
            raise ValueError(f"the geofence action must be one of {', '.join(values)}, got {action!r}")
        return values[action]


@dataclass(frozen=True, slots=True)
class BatteryParams:
    """The parameters of an autopilot's own low-battery failsafe (the ground station's backstop).

    Attributes
    ----------
    low_param : str
        The threshold: a pack voltage [V] (``BATT_LOW_VOLT``) or, with ``low_is_fraction``, a
        remaining fraction 0..1 (``BAT_LOW_THR``).
    low_is_fraction : bool
    action_param : str
        What it does under the threshold (``BATT_FS_LOW_ACT``, ``COM_LOW_BAT_ACT``).
    land, rtl : int
        Its values for land and return.
    capacity_param : str
        The pack's capacity [mAh] (``BATT_CAPACITY``, ``BAT1_CAPACITY``).
    also_set : tuple of (str, float)
        Further parameters written with them.
    """

    capacity_param: str
    low_param: str
    low_is_fraction: bool
    action_param: str
    land: int
    rtl: int
    also_set: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True, slots=True)
class AutopilotProfile:
    """One autopilot's conventions, as the ground station relies on them.

    Attributes
    ----------
    kind : AutopilotKind
        The ``HEARTBEAT.autopilot`` it is recognised by.
    name : str
        What the operator reads (``"ArduCopter"``, ``"PX4"``).
    plant : str
        Its model for the in-memory flight (:data:`gcs_swarm.flight.plants.PLANTS`).
    flying_mode : str
        The mode it takes setpoints in (``GUIDED``, ``OFFBOARD``); out of it a vehicle is left
        to its pilot or failsafe.
    hold_mode : str
        The mode it holds its position in when told to (``--on-exit hold``).
    land_mode : str
        The mode of a landing (DO_SET_MODE when MAV_CMD_NAV_LAND is refused).
    rtl_modes : tuple of str
        The modes that confirm a return to launch: the RTL mode first (DO_SET_MODE when
        MAV_CMD_NAV_RETURN_TO_LAUNCH is refused), then the modes an RTL may go on in.
    takeoff : {"command", "stream"}
        ``command``: mode, arm, then MAV_CMD_NAV_TAKEOFF, and no setpoint until it has climbed
        (a setpoint replaces the take-off target); ``stream``: a setpoint stream first, then
        mode and arm, and the stream climbs it.
    mode_entry_stream_s : float
        Setpoints to stream [s, vehicle time] before the flying mode is asked for (0: none needed).
    takeoff_alt_amsl : bool
        MAV_CMD_NAV_TAKEOFF's altitude is above mean sea level (else above home).
    command_unset : float
        What a COMMAND_LONG's unused position / yaw parameter carries for "current" (0 or NaN).
    param_int_bytewise : bool
        Its parameter protocol copies an integer's bytes into PARAM_VALUE's float (else it
        casts the value).
    loop_latency_s : float
        The loop delay [s] the time-scaling cap allows for: telemetry age and the autopilot's
        answer to a changed setpoint (a fleet is re-planned for its largest).
    drag_feedforward_per_s : float
        The default drag feed-forward [1/s] added to its velocity setpoints (times the velocity).
    consistent_velocity : bool
        Its reported velocity is made consistent with its positions before it is flown on
        (:class:`gcs_swarm.flight.estimate.ConsistentVelocity`).
    setpoint_timeout_s : float
        How long [s, vehicle time] it flies on without a setpoint before its own failsafe takes
        it (the ground station's keep-alive stays far inside it).
    gcs_loss : GcsLossParams
        Its GCS-loss failsafe.
    readiness : ReadinessFacts
        What it reports about being ready to fly, and its RTL altitude parameter.
    fence : FenceParams
        Its geofence's parameters.
    battery : BatteryParams
        Its low-battery failsafe.
    """

    kind: AutopilotKind
    name: str
    plant: str
    flying_mode: str
    hold_mode: str
    land_mode: str
    rtl_modes: tuple[str, ...]
    takeoff: Literal["command", "stream"]
    mode_entry_stream_s: float
    takeoff_alt_amsl: bool
    command_unset: float
    param_int_bytewise: bool
    loop_latency_s: float
    drag_feedforward_per_s: float
    consistent_velocity: bool
    setpoint_timeout_s: float
    gcs_loss: GcsLossParams
    readiness: ReadinessFacts
    fence: FenceParams
    battery: BatteryParams

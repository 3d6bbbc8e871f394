"""The vehicles' own failsafe for a dead ground station: set before take-off, restored after landing.

If the ground station dies in flight (a crash, ``kill -9``, a flat laptop battery), nothing it
does can bring the fleet down: each vehicle must do that by itself. Both autopilots can, once
told to, when the ground station's HEARTBEAT stops:

============  =================================  ======================  ========================
autopilot     action parameter                   ``land`` / ``rtl`` /    timeout parameter
                                                 ``off``
============  =================================  ======================  ========================
ArduCopter    ``FS_GCS_ENABLE`` (default 0)      5 / 1 / 0               ``FS_GCS_TIMEOUT`` [s],
                                                                         2-120, default 5
PX4           ``NAV_DLL_ACT`` (default 0)        3 / 2 / 0               ``COM_DL_LOSS_T`` [s],
                                                                         whole, 5-300, default 10
============  =================================  ======================  ========================

PX4 is also given ``COM_OBL_RC_ACT = 5`` (Hold) with ``land`` / ``rtl``: its setpoints stop
first, and after ``COM_OF_LOSS_T`` (1 s) a PX4 without RC takes ``NAV_RCL_ACT``, Return, by
default. A swarm returning at once flies straight lines to homes in another order than its
formation's, and they cross (a trio came 0.69 m apart in vehicle-sim, radius 2 m); holding,
each waits where it is for the link-loss action, as ArduCopter brakes and hovers after
``GUID_TIMEOUT``. A second ground station can then take the fleet over where it stopped
(:mod:`gcs_swarm.live.takeover`).

Both ship with it off. :class:`GcsLossFailsafe` reads each vehicle's values, writes the ones
asked for (the timeout first, so the action never runs with the old one), reads them back and
refuses the flight naming every vehicle that did not take them; it restores what it read once
a vehicle has landed (disarmed). A vehicle still armed at the end (``--on-exit hold``, or one
that did not land) keeps the failsafe, and the operator is told so. ``keep`` leaves the
parameters alone.

Our HEARTBEAT is what holds the failsafe off, so with it set the runner sends 20 per timeout
(every 0.25 s for 5 s) rather than MAVLink's usual one a second: on a link losing 30 % of its
datagrams five lost in a row (0.2 % of the windows at 1 Hz) would land a healthy vehicle. The
period is in *vehicle* time (:class:`gcs_swarm.link.FleetLink`): a simulator at speed-up K ages
a timeout K times faster than the wall clock. While the setpoints stream, each HEARTBEAT rides
in the datagram of the link's next setpoint, so the faster rate costs no datagram of its own.
Only HEARTBEAT holds it off: ArduPilot resets its GCS-loss timer on our HEARTBEAT (and on
MANUAL_CONTROL / RC overrides), not on setpoints.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Literal

from ..autopilots import PROFILES, profile_for
from ..errors import FlightError, ParamError
from ..link import AutopilotKind, FleetVehicle
from ..link.together import all_or_cancel

__all__ = ["GCS_LOSS_ACTIONS", "GcsLossAction", "GcsLossFailsafe", "check_gcs_loss", "gcs_loss_params"]

GcsLossAction = Literal["land", "rtl", "off", "keep"]
#: The ``--gcs-loss`` choices.
GCS_LOSS_ACTIONS: tuple[str, ...] = ("land", "rtl", "off", "keep")

_ROUNDS = 3  # reads / writes that time out are tried this many times (each with the link's resends)
# the timeouts at least one of the autopilots takes (each profile's gcs_loss has its own range)
_TIMEOUT_MIN_S = min(p.gcs_loss.timeout_min_s for p in PROFILES.values())
_TIMEOUT_MAX_S = max(p.gcs_loss.timeout_max_s for p in PROFILES.values())
_TIMEOUT_RANGES = ", ".join(
    f"{p.name}'s {p.gcs_loss.timeout_param} takes {'whole seconds ' if p.gcs_loss.timeout_whole_s else ''}"
    f"{p.gcs_loss.timeout_min_s:g}-{p.gcs_loss.timeout_max_s:g}{'' if p.gcs_loss.timeout_whole_s else ' s'}"
    for p in PROFILES.values())


def check_gcs_loss(action: str, timeout_s: float) -> None:
    """Raise ValueError unless ``action`` is a ``--gcs-loss`` choice and ``timeout_s`` [s] one
    that at least one of the autopilots takes (2-300 s)."""
    if action not in GCS_LOSS_ACTIONS:
        raise ValueError(f"the GCS-loss action must be one of {', '.join(GCS_LOSS_ACTIONS)}, got {action!r}")
    if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s)
            and _TIMEOUT_MIN_S <= timeout_s <= _TIMEOUT_MAX_S):
        raise ValueError(f"the GCS-loss timeout must be within {_TIMEOUT_MIN_S:g}..{_TIMEOUT_MAX_S:g} s "
                         f"({_TIMEOUT_RANGES}), got {timeout_s!r}")


def gcs_loss_params(kind: AutopilotKind, action: str, timeout_s: float) -> dict[str, float]:
    """The parameters (in the order to write them) that make a ``kind`` autopilot ``action``
    after ``timeout_s`` [s, vehicle time] without our HEARTBEAT; ``{}`` for ``keep``.

    Raises
    ------
    FlightError
        The autopilot cannot take ``timeout_s``, naming its parameter and range.
    """
    check_gcs_loss(action, timeout_s)
    if action == "keep":
        return {}
    g = profile_for(kind).gcs_loss
    if action == "off":
        return {g.action_param: g.off}
    lo, hi, whole = g.timeout_min_s, g.timeout_max_s, g.timeout_whole_s
    if not lo <= timeout_s <= hi or (whole and timeout_s != int(timeout_s)):
        raise FlightError(f"GCS-loss timeout {timeout_s:g} s: {kind.value}'s {g.timeout_param} takes "
                          f"{'whole seconds ' if whole else ''}{lo:g}-{hi:g} s")
    out: dict[str, float] = {g.timeout_param: float(timeout_s), g.action_param: g.action_value(action)}
    out.update(g.also_set)  # PX4: hold when the setpoints stop, not Return (see the module docstring)
    return out


async def _patient(op: Callable[..., Awaitable[float]], *args: Any, rounds: int = _ROUNDS) -> float:
    """``op(*args)`` (a parameter read or write, itself resent with backoff), again after a
    ``"TIMEOUT"``: on a link losing 30 % of its datagrams each way a round trip fails half the
    time, and a fleet's start-up makes dozens of them."""
    for k in range(rounds):
        try:
            return await op(*args)
        except ParamError as exc:
            if exc.result != "TIMEOUT" or k == rounds - 1:
                raise
    raise AssertionError("unreachable")


class GcsLossFailsafe:
    """Set every vehicle's GCS-loss failsafe, check it, and put the old values back.

    Parameters
    ----------
    action : {"land", "rtl", "off", "keep"}
    timeout_s : float
        Silence [s, vehicle time] after which the vehicles act.
    message : callable
        Where notes for the operator go (the runner's status printer).
    """

    def __init__(self, action: str, timeout_s: float, *, message: Callable[[str], None] = print) -> None:
        check_gcs_loss(action, timeout_s)
        self.action = action
        self.timeout_s = float(timeout_s)
        self._message = message
        #: per vehicle name: the values read before writing, in the order they were written
        self.saved: dict[str, dict[str, float]] = {}

    async def apply(self, vehicles: Sequence[FleetVehicle], kinds: Sequence[AutopilotKind]) -> None:
        """Read, write and read back every vehicle's failsafe parameters, all at once.

        Raises
        ------
        FlightError
            Naming each vehicle that did not take them (parameter, value asked, value it has,
            or why not); the vehicles already changed are restored first.
        """
        wanted = {v.name: gcs_loss_params(k, self.action, self.timeout_s) for v, k in zip(vehicles, kinds, strict=True)}
        if not any(wanted.values()):
            return

        async def one(v: FleetVehicle) -> None:
            params = wanted[v.name]
            # reads of different parameters go out together (one round trip on a lossy link,
            # not one per parameter); the writes one at a time, in the order of gcs_loss_params
            # (the timeout before the action: a vehicle taken over in flight never has the new
            # action with the old, maybe shorter, timeout)
            values = await all_or_cancel(*(_patient(v.read_param, name) for name in params))
            self.saved[v.name] = dict(zip(params, values, strict=True))
            for name, value in params.items():
                await _patient(v.set_param, name, value)
            # read back: what the vehicle holds now
            got = await all_or_cancel(*(_patient(v.read_param, name) for name in params))
            for (name, value), have in zip(params.items(), got, strict=True):
                if have != value:
                    raise ParamError(v.name, name, value, "NOT_KEPT", have)

        results = await asyncio.gather(*(one(v) for v in vehicles), return_exceptions=True)
        bad = [(v, r) for v, r in zip(vehicles, results, strict=True) if isinstance(r, BaseException)]
        if not bad:
            names = ", ".join(f"{k}={v:g}" for k, v in next(p for p in wanted.values() if p).items())
            self._message(f"gcs-swarm: GCS-loss failsafe set on {len(vehicles)} vehicle(s) ({self.action} after "
                          f"{self.timeout_s:g} s without this ground station; {names})")
            return
        for _, r in bad:
            if not isinstance(r, ParamError | asyncio.TimeoutError | OSError):
                raise r
        await self.restore(vehicles, quiet=True)
        raise FlightError(f"GCS-loss failsafe not taken by {len(bad)} vehicle(s), not flying: "
                          + "; ".join(str(r) for _, r in bad[:10]))

    async def restore(self, vehicles: Sequence[FleetVehicle], *, quiet: bool = False) -> dict[str, str]:
        """Write back the values read by :meth:`apply` on every vehicle of ``vehicles`` that is
        disarmed; the armed ones keep the failsafe (and the operator is told). Returns the
        failures by vehicle name."""
        todo = [v for v in vehicles if v.name in self.saved]
        armed = [v for v in todo if v.heartbeat is None or v.heartbeat.armed]
        down = [v for v in todo if v not in armed]

        async def one(v: FleetVehicle) -> None:
            # all at once (a disarmed vehicle acts on none of them, so their order does not
            # matter); each is tried to its end, and the first failure is reported
            saved = self.saved[v.name]
            results = await asyncio.gather(*(_patient(v.set_param, name, value) for name, value in saved.items()),
                                           return_exceptions=True)
            for r in results:
                if isinstance(r, BaseException):
                    raise r
            del self.saved[v.name]

        results = await asyncio.gather(*(one(v) for v in down), return_exceptions=True)
        failures = {v.name: str(r) for v, r in zip(down, results, strict=True) if isinstance(r, BaseException)}
        if not quiet:
            if down and not failures:
                self._message(f"gcs-swarm: GCS-loss failsafe restored on {len(down)} vehicle(s)")
            if failures:
                self._message("gcs-swarm: could not restore the GCS-loss failsafe: " + "; ".join(failures.values()))
            if armed:
                self._message(f"gcs-swarm: {len(armed)} vehicle(s) still armed keep the GCS-loss failsafe "
                              f"({self.action} after {self.timeout_s:g} s without a ground station): "
                              + ", ".join(v.name for v in armed[:10]))
        return failures

"""Landings that finish: land / RTL / hold / kill, retried until each vehicle confirms, or named.

A COMMAND_ACK is not proof (the vehicle's HEARTBEAT is), and a lost one is not failure: on a
link losing half its datagrams, three tries of MAV_CMD_NAV_LAND fail often enough to leave
vehicles armed in GUIDED at altitude. :func:`bring_down` therefore, per vehicle at once:

1. sends the command (land: MAV_CMD_NAV_LAND, then DO_SET_MODE LAND if that is refused; RTL:
   MAV_CMD_NAV_RETURN_TO_LAUNCH, then DO_SET_MODE RTL; hold: DO_SET_MODE to the autopilot's hold
   mode, BRAKE / HOLD; kill: MAV_CMD_COMPONENT_ARM_DISARM with param2 21196, the force disarm
   that stops the motors in the air), each try with the link's own retries;
2. watches HEARTBEAT: the command is *confirmed* when a HEARTBEAT received after the first try
   shows the commanded mode (for RTL also LAND, which an RTL ends in, and on ArduCopter
   SMART_RTL: :func:`confirming_modes`, from the autopilot's profile), or when
   the vehicle is disarmed; a try that did not confirm is followed by another after a backoff
   (1 s, x1.5, at most 8 s, vehicle time);
3. for land and RTL, then waits until HEARTBEAT shows the vehicle disarmed (landed).

Everything ends by ``deadline_s`` [s, the ``now`` clock's time base; the runner passes
``FlyOptions.land_timeout_s`` of fleet time]; what has not confirmed by then is named in the
:class:`LandingReport` with what was last seen. A vehicle that was confirmed in the commanded
mode and then left it (a pilot took over) is not commanded again, and is named too.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..autopilots import ARDUCOPTER, PROFILES, AutopilotKind
from ..errors import CommandError
from ..link import FleetVehicle
from ..link.commands import PendingCommand

__all__ = ["LandingReport", "bring_down", "confirming_modes"]

_RETRY_S = 1.0  # first backoff between tries [s, vehicle time]
_RETRY_GROWTH = 1.5
_RETRY_MAX_S = 8.0
_CONFIRM_S = 2.0  # how long a try waits for its HEARTBEAT [s, vehicle time]
_POLL_S = 0.25


@dataclass
class LandingReport:
    """How :func:`bring_down` ended.

    Attributes
    ----------
    action : {"land", "rtl", "hold", "kill"}
    confirmed : list of str
        The vehicles confirmed (disarmed, or for hold in the hold mode).
    not_confirmed : dict of str to str
        The others, each with what was last seen (mode, armed, the last command's result).
    tries : dict of str to int
        Commands sent per vehicle.
    acks : dict of str to str
        Per vehicle, the last command and its COMMAND_ACK (``MAV_CMD_NAV_LAND -> MAV_RESULT_ACCEPTED``;
        ``TIMEOUT``: none came, the HEARTBEAT may still confirm it).
    """

    action: str
    confirmed: list[str] = field(default_factory=list)
    not_confirmed: dict[str, str] = field(default_factory=dict)
    tries: dict[str, int] = field(default_factory=dict)
    acks: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.not_confirmed

    @property
    def line(self) -> str:
        """One line for the operator (the last line ``fly`` prints)."""
        what = {"land": "landed and disarmed", "rtl": "returned and disarmed", "hold": "holding",
                "kill": "disarmed (killed)"}[self.action]
        total = len(self.confirmed) + len(self.not_confirmed)
        if self.ok:
            return f"{self.action}: {total}/{total} vehicles confirmed {what}"
        names = "; ".join(f"{k} ({v})" for k, v in list(self.not_confirmed.items())[:20])
        more = f" and {len(self.not_confirmed) - 20} more" if len(self.not_confirmed) > 20 else ""
        return (f"{self.action}: {len(self.not_confirmed)}/{total} vehicle(s) NOT confirmed {what}: "
                f"{names}{more}")

    def as_dict(self) -> dict[str, Any]:
        return {"action": self.action, "confirmed": len(self.confirmed),
                "not_confirmed": dict(self.not_confirmed), "tries": dict(self.tries)}

    def of(self, name: str) -> str:
        """What ended ``name``'s part: ``confirmed`` or why not, with its last ACK."""
        state = "confirmed" if name in self.confirmed else f"NOT confirmed: {self.not_confirmed.get(name, '?')}"
        return f"{state} (ack: {self.acks.get(name, 'none')})"


async def bring_down(vehicles: Sequence[FleetVehicle], action: str, *, hold_modes: Sequence[str],
                     deadline_s: float, now: Callable[[], float],
                     sleep: Callable[[float], Awaitable[None]], wait_disarmed: bool = True) -> LandingReport:
    """Land, return or hold every vehicle, retrying until each confirms (see the module docstring).

    Parameters
    ----------
    vehicles : sequence of FleetVehicle
    action : {"land", "rtl", "hold", "kill"}
    hold_modes : sequence of str
        Per vehicle, its autopilot's hold mode (``"BRAKE"``, ``"HOLD"``).
    deadline_s : float
        When to give up [s, ``now``'s time base].
    now, sleep : callables
        The clock (fleet time [s]) and a sleep in it.
    wait_disarmed : bool
        For land and RTL, wait for the disarm (False: the commanded mode is enough).
    """
    if action not in ("land", "rtl", "hold", "kill"):
        raise ValueError(f"bring_down: action must be 'land', 'rtl', 'hold' or 'kill', got {action!r}")
    report = LandingReport(action)
    results = await asyncio.gather(*(
        _one(v, action, hold, deadline_s, now, sleep, wait_disarmed, report)
        for v, hold in zip(vehicles, hold_modes, strict=True)))
    for v, why in zip(vehicles, results, strict=True):
        if why is None:
            report.confirmed.append(v.name)
        else:
            report.not_confirmed[v.name] = why
    return report


def confirming_modes(kind: AutopilotKind | None, action: str, hold_mode: str) -> tuple[str, ...]:
    """The modes whose HEARTBEAT confirms ``action`` on a ``kind`` autopilot, the one to command
    first: the hold mode, its profile's land mode, or its RTL modes (an RTL lands in RTL, or
    ends in LAND; ArduCopter's may be a SMART_RTL). An autopilot without a profile is taken
    as ArduCopter."""
    if action == "hold":
        return (hold_mode,)
    if action == "kill":
        return ()  # only the disarm confirms it
    p = PROFILES.get(kind, ARDUCOPTER) if kind is not None else ARDUCOPTER
    return (p.land_mode,) if action == "land" else p.rtl_modes


def _seen(v: FleetVehicle) -> str:
    hb = v.heartbeat
    if hb is None:
        return "no HEARTBEAT"
    return f"{'armed' if hb.armed else 'disarmed'} in {hb.mode}"


async def _one(v: FleetVehicle, action: str, hold_mode: str, deadline_s: float, now: Callable[[], float],
               sleep: Callable[[float], Awaitable[None]], wait_disarmed: bool, report: LandingReport) -> str | None:
    """None when ``v`` is confirmed, else why not."""
    fleet = v.fleet
    started = fleet.now()  # ground-station time: HEARTBEATs received after it count
    modes = confirming_modes(v.session.autopilot, action, hold_mode)
    customs = {v.session.mode_spec(m).custom_mode for m in modes} if v.session.autopilot is not None else set()

    def in_mode() -> bool:
        hb = v.heartbeat
        return hb is not None and hb.rx_time_s >= started and hb.custom_mode in customs

    def disarmed() -> bool:
        hb = v.heartbeat
        return hb is not None and not hb.armed

    last = ""
    backoff = _RETRY_S
    use_mode = action == "hold"  # land / RTL: the NAV command first, DO_SET_MODE if refused
    tries = 0
    while not (disarmed() or in_mode()):
        if now() >= deadline_s:
            return f"{_seen(v)} after {tries} command(s); last: {last or 'none'}"
        tries += 1
        report.tries[v.name] = tries
        try:
            if action == "kill":
                fin = await v.command(lambda t: v.session.disarm(t, force=True), check=False)
            elif use_mode:
                def set_mode(t: float) -> PendingCommand:
                    return v.session.set_mode(modes[0], t)[0]
                fin = await v.command(set_mode, check=False)
            elif action == "land":
                fin = await v.command(v.session.land, check=False)
            else:
                fin = await v.command(v.session.return_to_launch, check=False)
            last = f"{fin.command_name} -> {fin.result}"
            report.acks[v.name] = last
            if not fin.ok and fin.result != "TIMEOUT":
                use_mode = True  # refused: ask for the mode itself
        except (CommandError, OSError) as exc:
            last = str(exc)
        until = min(deadline_s, now() + _CONFIRM_S)
        while now() < until and not (disarmed() or in_mode()):
            await sleep(_POLL_S)
        if disarmed() or in_mode():
            break
        await sleep(min(backoff, max(0.0, deadline_s - now())))
        backoff = min(backoff * _RETRY_GROWTH, _RETRY_MAX_S)
    if action in ("hold", "kill") or not wait_disarmed:
        return None
    while not disarmed():
        if now() >= deadline_s:
            return f"{_seen(v)}, not disarmed by the deadline"
        hb = v.heartbeat
        if hb is not None and hb.custom_mode not in customs and hb.rx_time_s >= started:
            return f"left {action} for {hb.mode} (taken over?), still armed"
        await sleep(_POLL_S)
    return None


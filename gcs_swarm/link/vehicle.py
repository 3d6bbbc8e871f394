"""One vehicle of a fleet (:class:`~.fleet.FleetLink`): its commands as awaitables.

Each command is tracked by the vehicle's sans-IO :class:`~.session.VehicleSession` (retries,
ACKs) and resolved by the fleet when it finishes; a refusal raises :class:`CommandError`
carrying the vehicle, the command and the result. Mode and arming are confirmed in HEARTBEAT.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any, Protocol

from ..errors import CommandError, ParamError
from .commands import PendingCommand
from .demux import VehicleKey
from .events import CommandFinished, Heartbeat
from .interface import Link
from .mission_transfer import MissionItem, MissionOp
from .params import ParamFinished, ParamOp
from .session import VehicleSession

__all__ = ["CommandChannel", "FleetVehicle"]

_MODE_POLL_S = 0.1  # how often set_mode looks at HEARTBEAT while its command is in flight [s]
_RETRYABLE_ARM = {"MAV_RESULT_FAILED", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_DENIED", "TIMEOUT"}


class CommandChannel(Protocol):
    """What a vehicle's commands need from the fleet around it (:class:`~.fleet.FleetLink` is
    one): its clock, a sleep, and the commands' futures (sent by the fleet's pump)."""

    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...

    def register_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> asyncio.Future[Any]: ...

    def withdraw_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> None: ...


class FleetVehicle:
    """One discovered vehicle: awaitable commands that raise :class:`CommandError`."""

    def __init__(self, fleet: CommandChannel, index: int, key: VehicleKey, link: Link,
                 session: VehicleSession) -> None:
        self.fleet = fleet
        self.index = index
        self.key = key
        self.link = link
        self.session = session
        self._changed = asyncio.Event()
        self.refusals: list[CommandFinished] = []  # arm attempts the autopilot refused

    def __repr__(self) -> str:
        return f"FleetVehicle({self.index}, {self.name})"

    @property
    def name(self) -> str:
        return self.session.name

    @property
    def sysid(self) -> int:
        return self.session.sysid

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self.session.heartbeat

    def mark_changed(self) -> None:
        """Wake whoever waits for news of this vehicle (the fleet calls it)."""
        self._changed.set()

    async def wait_change(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` [s] for news of this vehicle (heartbeat, origin, position)."""
        self._changed.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), timeout_s)

    async def command(self, make: Callable[[float], PendingCommand], *, check: bool = True) -> CommandFinished:
        """Run one tracked command to its end; raise :class:`CommandError` unless accepted."""
        pending = make(self.fleet.now())
        fin = await self._await(pending)
        if check and not fin.ok:
            raise self.session.command_error(fin)
        return fin

    async def set_mode(self, mode: str, *, timeout_s: float = 30.0, confirm_s: float = 2.0) -> None:
        """Switch mode and wait until HEARTBEAT shows it.

        HEARTBEAT is the proof, not the ACK: a HEARTBEAT received after a send that shows the
        mode ends the wait at once (the command's own retries are withdrawn), and a command
        whose every ACK was lost is sent again while the time lasts. ``timeout_s`` [s, ground
        station time] is two lifetimes of a command on the runner's lossy-link settings (five
        tries, 1 + 2 + 4 + 4 + 4 s): on a link losing 30 % each way, one lifetime's five sends
        are all lost once in 400 tries, and a ten-vehicle start-up would fail once in 40.

        The command is resent while the heartbeat disagrees: an ArduPilot booting resets the
        mode to STABILIZE when it reports "ArduPilot Ready", after having acknowledged ours.
        """
        fleet = self.fleet
        deadline = fleet.now() + timeout_s
        spec = self.session.mode_spec(mode)
        last = "no ACK"

        def shows_mode(since_s: float) -> bool:
            hb = self.session.heartbeat
            return hb is not None and hb.custom_mode == spec.custom_mode and hb.rx_time_s >= since_s

        while fleet.now() < deadline:
            sent_s = fleet.now()
            attempt = asyncio.ensure_future(
                self.command(lambda now: self.session.set_mode(mode, now)[0], check=False))
            try:
                while not attempt.done():
                    if shows_mode(sent_s):
                        return  # (the finally withdraws the command's further tries)
                    await asyncio.wait({attempt}, timeout=_MODE_POLL_S)
            finally:
                if not attempt.done():
                    attempt.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await attempt
            fin = attempt.result()
            last = fin.result
            if fin.ok or fin.result == "TIMEOUT":
                # Wait for HEARTBEATs sent after the ACK; two that disagree mean the mode
                # did not stick (or was reset): send the command again.
                acked_s = fleet.now()
                until = min(deadline, acked_s + confirm_s)
                disagree = 0
                seen: Heartbeat | None = None
                while fleet.now() < until and disagree < 2:
                    hb = self.session.heartbeat
                    if hb is not None and hb is not seen and hb.rx_time_s >= acked_s:
                        seen = hb
                        if hb.custom_mode == spec.custom_mode:
                            return
                        disagree += 1
                    await self.wait_change(until - fleet.now())
                hb = self.session.heartbeat
                # the latest HEARTBEAT, if it came after our first send, is the mode now: on a
                # lossy link every ACK may be lost and the retries use up the whole timeout, so
                # the window after the "ACK" can be empty
                if shows_mode(sent_s):
                    return
                last = f"{fin.result}, heartbeat still shows {hb.mode if hb else '?'}"
            else:
                raise self.session.command_error(fin)
        raise CommandError(self.name, "MAV_CMD_DO_SET_MODE", "NOT_CONFIRMED",
                           f"mode {spec.name} not seen in HEARTBEAT within {timeout_s:g} s (last: {last})")

    async def ensure_mode(self, mode: str, **kwargs: float) -> None:
        """Set ``mode`` unless HEARTBEAT already shows it (a booting ArduPilot may have reset it)."""
        hb = self.session.heartbeat
        if hb is None or hb.custom_mode != self.session.mode_spec(mode).custom_mode:
            await self.set_mode(mode, **kwargs)

    async def arm(self, *, mode: str | None = None, timeout_s: float = 90.0, retry_s: float = 2.0,
                  force: bool = False) -> None:
        """Arm, retrying while the autopilot refuses (no position estimate yet) until ``timeout_s``.

        With ``mode``, the mode is checked in HEARTBEAT (and set again if needed) before every
        attempt. Confirmed by HEARTBEAT's armed flag.
        """
        fleet = self.fleet
        deadline = fleet.now() + timeout_s
        last: CommandFinished | None = None
        while True:
            if mode is not None:
                await self.ensure_mode(mode)
            fin = await self.command(lambda now: self.session.arm(now, force=force), check=False)
            last = fin
            if fin.ok:
                until = min(deadline, fleet.now() + 3.0)
                while fleet.now() < until:
                    hb = self.session.heartbeat
                    if hb is not None and hb.armed:
                        return
                    await self.wait_change(until - fleet.now())
                if self.session.heartbeat is not None and self.session.heartbeat.armed:
                    return
            elif fin.result not in _RETRYABLE_ARM:
                raise self.session.command_error(fin)
            else:
                self.refusals.append(fin)
            if fleet.now() + retry_s > deadline:
                break
            await fleet.sleep(retry_s)
        err = self.session.command_error(last)
        raise CommandError(self.name, last.command_name, last.result,
                           f"not armed after {timeout_s:g} s; {err}")

    async def disarm(self, *, force: bool = False) -> None:
        """Disarm (``force`` stops the motors even in flight)."""
        await self.command(lambda now: self.session.disarm(now, force=force))

    async def takeoff(self, alt_m: float, *, mode: str | None = None) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home (needs GUIDED on ArduPilot, armed).

        With ``mode``, first make sure HEARTBEAT shows it (see :meth:`ensure_mode`).
        """
        if mode is not None:
            await self.ensure_mode(mode)
        await self.command(lambda now: self.session.takeoff(alt_m, now))

    async def land(self) -> None:
        """MAV_CMD_NAV_LAND where it is."""
        await self.command(self.session.land)

    async def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        await self.command(self.session.return_to_launch)

    async def read_param(self, name: str) -> float:
        """PARAM_REQUEST_READ ``name``, retried; its value. Raises :class:`ParamError`."""
        fin = await self._param(self.session.read_param(name, self.fleet.now()))
        if not fin.ok or fin.value is None:
            raise ParamError(self.name, name, None, fin.result, detail=f"after {fin.attempts} attempt(s)")
        return fin.value

    async def set_param(self, name: str, value: float) -> float:
        """PARAM_SET ``name`` = ``value``, confirmed by the vehicle's echo of that value
        (read first if its type is not known yet); returns it. Raises :class:`ParamError`
        when the vehicle keeps another value or does not answer."""
        if name not in self.session.params.values:
            await self.read_param(name)
        try:
            op = self.session.set_param(name, value, self.fleet.now())
        except ValueError as exc:
            raise ParamError(self.name, name, value, "BAD_VALUE", detail=str(exc)) from None
        fin = await self._param(op)
        if not fin.ok or fin.value is None:
            raise ParamError(self.name, name, value, fin.result, fin.value,
                             detail=f"after {fin.attempts} attempt(s)")
        return fin.value

    async def upload_mission(self, items: list[MissionItem], mission_type: int) -> None:
        """Send ``items`` as the vehicle's list of ``mission_type`` (MAV_MISSION_TYPE_FENCE...)
        through the mission protocol (:mod:`.mission_transfer`). Raises :class:`CommandError`
        with the vehicle's MISSION_ACK result or ``TIMEOUT``."""
        op = await self._transfer(lambda now: self.session.missions.upload(items, mission_type=mission_type,
                                                                            now_s=now))
        if not op.ok:
            raise CommandError(self.name, "MISSION_COUNT", op.result or "?", f"upload of {len(items)} item(s) "
                               f"of mission type {mission_type}")

    async def download_mission(self, mission_type: int) -> list[MissionItem]:
        """The vehicle's list of ``mission_type``, read through the mission protocol."""
        op = await self._transfer(lambda now: self.session.missions.download(mission_type=mission_type, now_s=now))
        if not op.ok:
            raise CommandError(self.name, "MISSION_REQUEST_LIST", op.result or "?",
                               f"download of mission type {mission_type}")
        return op.items

    async def _transfer(self, start: Callable[[float], tuple[MissionOp, list[bytes]]]) -> MissionOp:
        while self.session.missions.busy:  # one transfer at a time per vehicle
            await self.fleet.sleep(_MODE_POLL_S)
        op, frames = start(self.fleet.now())
        self.session.queue_frames(frames)
        send = getattr(self.fleet, "send_queued", None)
        if send is not None:
            send(self.session)
        try:
            while not op.done:
                await self.fleet.sleep(0.02)
        except asyncio.CancelledError:
            op.result = "CANCELLED"
            raise
        return op

    async def _await(self, op: PendingCommand | ParamOp) -> Any:
        """The end of ``op``; if the awaiting task is cancelled, ``op`` is withdrawn (not
        resent: an ARM retried after the start-up failed would arm a landed vehicle)."""
        fut = self.fleet.register_command(self, op)
        try:
            return await fut
        except asyncio.CancelledError:
            self.fleet.withdraw_command(self, op)
            raise

    async def _param(self, op: ParamOp) -> ParamFinished:
        fin = await self._await(op)
        assert isinstance(fin, ParamFinished)
        return fin

"""A start-up that survives a lossy link: streams proven by their arrival, take-offs by the climb.

On a link losing 30 % of its datagrams, a COMMAND_ACK is lost about every other round trip, so
a fleet of ten vehicles sending a dozen commands each meets a command whose every ACK was lost
in most flights. Most of those commands did take; the vehicle says so in other ways:

* **SET_MESSAGE_INTERVAL**: the stream arrives. A request whose ACK never came is accepted when
  its message arrives after it (LOCAL_POSITION_NED, GLOBAL_POSITION_INT), and sent again (with
  a growing wait) when it does not; a refusal, or no stream after every try, stops the flight,
  naming the vehicle and the message. Streams whose arrival is not tracked (SYSTEM_TIME: the
  clock is fed by TIMESYNC and every stamped message too) are retried, then only noted.
* **MAV_CMD_NAV_TAKEOFF**: the vehicle climbs. A take-off whose ACK was lost is refused when
  sent again (the vehicle is no longer on the ground): it is accepted if the vehicle climbs,
  else sent again (after arming again if the autopilot disarmed meanwhile, as ArduCopter does
  after DISARM_DELAY on the ground).

Modes and arming are confirmed by HEARTBEAT already (:meth:`FleetVehicle.set_mode`,
:meth:`FleetVehicle.arm`).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import CommandError
from ..link import FleetLink, FleetVehicle
from ..link.codec import CodecStats, mavlink2
from ..link.commands import PendingCommand
from ..link.together import all_or_cancel

__all__ = ["delivered_fraction", "link_round_trip_s", "request_telemetry", "stream_arrived", "take_off"]

_LPN = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_GPI = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_NAMES = {k: v.msgname for k, v in mavlink2.mavlink_map.items()}


def delivered_fraction(stats: CodecStats, messages_before: int, lost_before: int) -> float:
    """The fraction of a peer's frames that arrived since the counters read ``messages_before``
    and ``lost_before``, by the senders' MAVLink sequence numbers (1.0 with nothing heard)."""
    got = stats.messages - messages_before
    lost = stats.lost - lost_before
    return got / (got + lost) if got + lost > 0 else 1.0


def link_round_trip_s(round_trips_s: Sequence[Sequence[float]], clock_rate: ArrayLike) -> float:
    """The fleet's link round trip [s, vehicle time] for the cap: per vehicle the 75th
    percentile of its latest (up to 8) TIMESYNC round trips [s, ground-station time] (of 8, the
    third slowest), times its clock's rate (a simulator at speed-up K lives K times faster than
    the ground station waits), and the largest of those (the cap is the fleet's). NaN when no
    vehicle answered.

    Not the median: over a link whose datagrams each take their own delay (issue 11's 0-0.2 s
    per datagram, both ways) the loop acts on its slow ones too. Planned for the median
    (0.24 s) quick_demo flew, but one vehicle oscillated at 6 m/s at the end of a stage and
    missed its deadline by 2.7 m in two runs of four; planned for the 75th percentile (0.28 s)
    the mission is refused before take-off, naming the round trip. The two slowest of 8 do not
    count: one late reply (the ground station busy for a moment) does not decide. A fixed
    latency gives the same figure either way."""
    rate = np.broadcast_to(np.asarray(clock_rate, dtype=np.float64), (len(round_trips_s),))
    per = [float(np.quantile(list(r)[-8:], 0.75, method="lower")) * rate[i]
           for i, r in enumerate(round_trips_s) if len(r)]
    return max(per) if per else math.nan


def stream_arrived(v: FleetVehicle, msg_id: int, since_s: float) -> bool | None:
    """Whether ``msg_id`` arrived from ``v`` at or after ``since_s`` [s, ground-station time];
    None for a message whose arrival the session does not record."""
    s = v.session
    if msg_id == _LPN:
        lp = s.local_position
        return lp is not None and lp.rx_time_s >= since_s
    if msg_id == _GPI:
        gp = s.global_position
        return gp is not None and gp.rx_time_s >= since_s
    return None


async def request_telemetry(fleet: FleetLink, rate_hz: float, *, tries: int = 4, wait_s: float = 2.0,
                            backoff: float = 1.5, message: Callable[[str], None] = print) -> None:
    """:meth:`FleetLink.request_telemetry` at ``rate_hz`` whose lost ACKs do not end the flight
    (see the module docstring); ``wait_s`` [s, ground-station time] is the first wait for a
    stream, growing by ``backoff`` per try.

    Raises
    ------
    CommandError
        A vehicle refused a stream, or the controller's streams did not arrive after ``tries``.
    """
    since = fleet.now()
    failed = await fleet.request_telemetry(rate_hz=rate_hz, check=False)
    rates = {_LPN: rate_hz, _GPI: min(rate_hz, 5.0), mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: 2.0}

    async def settle(v: FleetVehicle, msg_id: int, result: str) -> None:
        name = _NAMES.get(msg_id, str(msg_id))
        wait = wait_s
        for _ in range(tries):
            if result != "TIMEOUT":  # the vehicle answered, and refused
                break
            deadline = fleet.now() + wait
            while True:
                arrived = stream_arrived(v, msg_id, since)
                if arrived:
                    message(f"gcs-swarm: {v.name}: the ACK of {name} at {rates.get(msg_id, rate_hz):g} Hz was lost, "
                            "but the stream arrives")
                    return
                if arrived is None or fleet.now() >= deadline:
                    break
                await asyncio.sleep(0.05)
            rate = rates.get(msg_id, rate_hz)

            def again(t: float, rate: float = rate) -> PendingCommand:
                return v.session.set_message_interval(msg_id, rate, t)
            fin = await v.command(again, check=False)
            if fin.ok:
                return
            result = fin.result
            wait *= backoff
        if stream_arrived(v, msg_id, since) is None and result == "TIMEOUT":
            message(f"gcs-swarm: {v.name}: {name} was never acknowledged (not needed to fly)")
            return
        raise CommandError(v.name, "MAV_CMD_SET_MESSAGE_INTERVAL", result,
                           f"{name} at {rates.get(msg_id, rate_hz):g} Hz: no ACK and no stream after {tries} more tries"
                           if result == "TIMEOUT" else f"{name} refused")

    await all_or_cancel(*(settle(v, msg_id, fin.result) for v, msg_id, fin in failed))


async def take_off(v: FleetVehicle, alt_m: float, *, mode: str, climbing: Callable[[], bool],
                   tries: int = 4, climb_wait_s: float = 3.0, arm_timeout_s: float = 60.0) -> None:
    """MAV_CMD_NAV_TAKEOFF to ``alt_m`` [m above home] in ``mode`` until ``climbing()`` says the
    vehicle climbs (see the module docstring); ``climb_wait_s`` [s, ground-station time].

    Raises
    ------
    CommandError
        The last refusal, after ``tries``.
    """
    last: CommandError | None = None
    for _ in range(tries):
        hb = v.heartbeat
        if hb is not None and not hb.armed:
            await v.arm(mode=mode, timeout_s=arm_timeout_s)  # the autopilot disarmed on the ground
        try:
            await v.takeoff(alt_m, mode=mode)
            return
        except CommandError as exc:
            if exc.result not in ("TIMEOUT", "MAV_RESULT_FAILED"):
                raise
            last = exc
        # an earlier try may have taken (its ACK lost): then the vehicle climbs
        fleet = v.fleet
        deadline = fleet.now() + climb_wait_s
        while fleet.now() < deadline:
            if climbing():
                return
            await asyncio.sleep(0.1)
    assert last is not None
    raise last

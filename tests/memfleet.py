"""The ground station against ``vehicle_sim``'s :class:`FleetEngine` in memory, in simulated time.

No sockets and no wall clock: every vehicle is a :class:`MemoryLink` whose bytes go straight to
its autopilot (``FleetEngine.receive``) and whose telemetry comes from ``FleetEngine.advance``;
the event loop runs on a :class:`~gcs_swarm.clock.ManualClock` that jumps to the next timer
whenever nothing is ready (:class:`SimulatedTimeLoop`), so a minute of flight takes about as
long as the CPU needs to compute it, and the same seed flies the same flight. Work the loop
hands to a thread (``asyncio.to_thread``: the runner's prediction) takes no simulated time: the
clock stands until it is done. The runner, the
fleet link and the simulator get that one clock.

    with SimulatedTimeLoop() as loop:
        summary = loop.run_until_complete(fly(mission, options, script=...))
"""

from __future__ import annotations

import asyncio
import contextlib
import selectors
from collections.abc import Awaitable, Callable, Hashable
from typing import Any

import numpy as np

from gcs_swarm.clock import ManualClock
from gcs_swarm.link import Link
from gcs_swarm.live import FlyOptions, MissionRunner, launch_homes
from gcs_swarm.mission import Mission
from vehicle_sim.engine import FleetEngine
from vehicle_sim.fleet import SimFleet

#: A small mission for the in-memory stories: three multirotors (a leader and two co-leaders): form up, then squeeze and restore
TRIO = {
    "name": "trio", "altitude_m": 15, "duration_s": 30,
    "fleet": {"groups": 2, "followers_per_group": 0, "spacing_m": 6, "safety_radius_m": 2,
              "limits": {"max_accel_mps2": 3.5, "max_speed_mps": 8, "accel_lag_s": 0.15}},
    "route": {"heading_deg": 0, "speed_mps": 2, "accel_mps2": 0.5},
    "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 14},
               {"name": "squeeze", "kind": "reshape", "t_start_s": 14, "duration_s": 8,
                "stretch": [1.3, 0.75], "group_scale": 1.0},
               {"name": "restore", "kind": "restore", "t_start_s": 22, "duration_s": 8}],
    "control": {"rate_hz": 20, "nominal_omega_rad_s": 0.08},
}

GCS_PEER = ("gcs", 0)
_PASS_S = 1e-6  # simulated time one pass of the event loop takes [s]


class _JumpingSelector(selectors.DefaultSelector):
    """Polls the real selector (the loop's self-pipe) without blocking; when nothing is ready,
    moves the clock on by the time the loop would have slept, instead of sleeping."""

    def __init__(self, clock: ManualClock) -> None:
        super().__init__()
        self._clock = clock
        #: jobs the loop handed to a thread and still waits for (SimulatedTimeLoop.run_in_executor)
        self.in_threads = 0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        if self.in_threads and timeout != 0:
            # a thread computes (the runner's prediction, a re-plan): its work takes no
            # simulated time, so the clock stands until it is done (its result wakes the
            # loop through the self-pipe) instead of jumping on and flying the fleet meanwhile
            ready = super().select(0.05 if timeout is None else min(timeout, 0.05))
            if ready and self.in_threads:
                self._clock.advance(_PASS_S)  # a pass of the loop, as below
            return ready
        ready = super().select(0)
        if timeout is None and not ready:
            raise RuntimeError("simulated time: nothing is scheduled and nothing can arrive (deadlock)")
        # Every pass of the loop takes a little time, as it does on a real machine: a loop
        # that waits for the clock to move by polling (a timeout below the clock's float
        # resolution) still gets there.
        self._clock.advance(max(timeout or 0.0, _PASS_S))
        return ready


class SimulatedTimeLoop(asyncio.SelectorEventLoop):
    """An asyncio loop whose ``time()`` is :attr:`clock` (simulated seconds).

    Raises RuntimeError from ``run_until_complete`` if simulated time passes ``limit_s``
    (a flight that never ends)."""

    def __init__(self, clock: ManualClock | None = None, *, limit_s: float = 3600.0) -> None:
        self.clock = clock if clock is not None else ManualClock(1000.0)
        self._jumping = _JumpingSelector(self.clock)
        super().__init__(selector=self._jumping)
        self._limit_s = self.clock.now() + limit_s

    def run_in_executor(self, executor: Any, func: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        """As asyncio's, and the clock stands while the job runs (see :class:`_JumpingSelector`)."""
        fut = super().run_in_executor(executor, func, *args)
        self._jumping.in_threads += 1

        def done(_: asyncio.Future[Any]) -> None:
            self._jumping.in_threads -= 1

        fut.add_done_callback(done)
        return fut

    def time(self) -> float:
        now = self.clock.now()
        if now > self._limit_s:
            raise RuntimeError(f"simulated time passed its limit ({self._limit_s:g} s)")
        return now

    def __enter__(self) -> SimulatedTimeLoop:
        asyncio.set_event_loop(self)
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(Exception):
            pending = [t for t in asyncio.all_tasks(self) if not t.done()]
            for t in pending:
                t.cancel()
            if pending:
                self.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        asyncio.set_event_loop(None)
        self.close()


class MemoryLink(Link):
    """One vehicle of a :class:`FleetEngine` reached in memory (the ground station's side).

    ``silent`` cuts the vehicle off both ways (a radio out of range), as ``vehicle-sim --silent``
    does on UDP."""

    def __init__(self, engine: FleetEngine, index: int) -> None:
        super().__init__(f"mem://vehicle{index}")
        self.engine = engine
        self.index = index
        self.silent = False
        #: each datagram's delay [s] (either way), drawn per datagram; None: none
        self.delay_s: Callable[[], float] | None = None

    @property
    def peers(self) -> list[Hashable]:
        return [GCS_PEER]

    def send(self, data: bytes, peer: Hashable | None = None) -> None:
        if self._closed or self.silent:
            self.dropped_tx += 0 if self._closed else 1
            return
        self.bytes_tx += len(data)
        delay = self.delay_s() if self.delay_s is not None else 0.0
        if delay > 0:
            asyncio.get_running_loop().call_later(delay, self._to_vehicle, data)
        else:
            self._to_vehicle(data)

    def _to_vehicle(self, data: bytes) -> None:
        reply = self.engine.receive(self.index, data, GCS_PEER)
        if reply:  # after the caller's send returns, as a socket would deliver it
            delay = self.delay_s() if self.delay_s is not None else 0.0
            asyncio.get_running_loop().call_later(delay, self.deliver, reply)

    def deliver(self, data: bytes) -> None:
        """Bytes from the vehicle to the ground station."""
        if not (self._closed or self.silent):
            self._received(data, GCS_PEER)


class MemoryFleet:
    """``count`` simulated vehicles (``SimFleet``'s engine, never its sockets), stepped in
    simulated time by a task of the running loop.

    Parameters are ``SimFleet``'s (``homes``, ``autopilot``, ``seed``...); ``physics_rate_hz``
    defaults to 50 Hz (the paper missions' UDP tests fly 50 Hz too). ``link_latency_s`` (one
    figure, or one per vehicle) and ``link_jitter_s`` delay every datagram, both ways, by the
    vehicle's latency plus a uniform draw in
    [0, jitter) of a generator seeded with ``link_seed``: datagrams closer together than the
    jitter overtake each other, as ``SimFleet.set_latency`` does on UDP."""

    def __init__(self, count: int, *, link_latency_s: float | list[float] = 0.0, link_jitter_s: float = 0.0,
                 link_seed: int = 0, **sim_kwargs: Any) -> None:
        sim_kwargs.setdefault("physics_rate_hz", 50.0)
        self.sim = SimFleet(count, **sim_kwargs)
        self.engine = self.sim.engine
        self.links = [MemoryLink(self.engine, i) for i in range(count)]
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0
        lat = np.broadcast_to(np.asarray(link_latency_s, dtype=np.float64), (count,))
        self._delays: list[Callable[[], float]] | None = None
        if (lat > 0).any() or link_jitter_s > 0:
            rng = np.random.default_rng(link_seed)

            def delay(latency_s: float) -> Callable[[], float]:
                return lambda: latency_s + link_jitter_s * float(rng.random())

            self._delays = [delay(float(x)) for x in lat]
            for link, d in zip(self.links, self._delays, strict=True):
                link.delay_s = d

    async def __aenter__(self) -> MemoryFleet:
        self._task = asyncio.create_task(self._run(), name="memory fleet physics")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def _emit(self, i: int, data: bytes, t: float) -> None:
        if self._delays is None:
            self.links[i].deliver(data)
        else:  # sent at sim time t (a catch-up after a stalled loop sends from the past)
            asyncio.get_running_loop().call_at(self._t0 + t + self._delays[i](), self.links[i].deliver, data)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        eng = self.engine
        t0 = self._t0 = loop.time() - eng.t_s
        eng.service(self._emit)
        while True:
            await asyncio.sleep(eng.dt_s)
            eng.advance(loop.time() - t0, self._emit)

    def silence(self, uav_links: list[int], silent: bool = True) -> None:
        """Cut these vehicles' links (both ways), or restore them."""
        for i in uav_links:
            self.links[i].silent = silent

    def armed(self) -> np.ndarray:
        return np.array(self.engine.state.armed, dtype=bool)

    def altitude_m(self) -> np.ndarray:
        """Height of every vehicle above its ground [m] (the simulator's truth)."""
        m = self.engine.state.model
        return np.asarray(m.ground_down_m - m.pos_ned_m[:, 2])


Script = Callable[[MissionRunner, MemoryFleet], Awaitable[None]]


async def fly(mission: Mission, options: FlyOptions, *, script: Script | None = None, seed: int = 1,
              **sim_kwargs: Any) -> tuple[MissionRunner, MemoryFleet]:
    """Fly ``mission`` with a :class:`MemoryFleet` on its launch grid; ``script(runner, fleet)``
    runs beside the flight (the operator, faults). Returns the runner (after landing) and the fleet."""
    loop = asyncio.get_running_loop()
    clock = getattr(loop, "clock", None)
    if clock is None:
        raise RuntimeError("fly: run it on a SimulatedTimeLoop")
    sim_kwargs.setdefault("homes", launch_homes(mission))
    async with MemoryFleet(mission.layout.size, seed=seed, **sim_kwargs) as fleet:
        runner = MissionRunner(mission, fleet.links, options, clock=clock)
        side = asyncio.create_task(script(runner, fleet), name="test script") if script is not None else None
        try:
            await runner.run()
        finally:
            if side is not None:
                if not side.done():
                    side.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await side  # a failed check in the script fails the test
    return runner, fleet


async def until(runner: MissionRunner, what: str, cond: Callable[[], bool], *, timeout_s: float = 300.0,
                poll_s: float = 0.05) -> None:
    """Wait (simulated time) until ``cond()``; AssertionError naming ``what`` after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not cond():
        if runner.phase in ("done", "failed"):
            raise AssertionError(f"the flight ended ({runner.phase}) before {what}")
        if loop.time() > deadline:
            raise AssertionError(f"not {what} after {timeout_s:g} s (phase {runner.phase})")
        await asyncio.sleep(poll_s)


def memory_options(log: Any, **kw: Any) -> FlyOptions:
    """The options of an in-memory story: no plots, no status line, and no pre-flight
    prediction (it has its own story; a mission it refuses is not flown), unless given."""
    kw.setdefault("plots", False)
    kw.setdefault("predict", False)
    kw.setdefault("status", False)
    return FlyOptions(log_dir=log, **kw)


def run_simulated(coro: Awaitable[Any]) -> Any:
    """Run ``coro`` to its end on a :class:`SimulatedTimeLoop`."""
    with SimulatedTimeLoop() as loop:
        return loop.run_until_complete(coro)

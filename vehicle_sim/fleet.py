"""A fleet of simulated vehicles in one process: UDP sockets, clock and the physics loop.

This is the only part that does I/O. Each vehicle has its own non-blocking UDP socket (its own
link, like one SITL instance); like ArduPilot's UDP input, it answers whoever last sent it a
packet and, with ``gcs=(host, port)``, also pushes its stream there. One asyncio task steps the
vectorised physics at the physics rate in sim time and calls only the autopilots whose
``wake_s`` is due; there is no task per vehicle.

Use it as ``async with SimFleet(count=5, speedup=10) as fleet:`` in an event loop, with
:class:`SimFleetThread` from synchronous code, or as the ``vehicle-sim`` command.

Over 500 lines because the sockets, the sim clock and the physics loop share the fleet's
schedule; :class:`SimFleetThread` is a thin wrapper around it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import select
import socket
import sys
import threading
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, TextIO

import numpy as np
from numpy.typing import ArrayLike

from gcs_swarm.wire.keyfile import KeyRing

from .autopilot import Autopilot, AutopilotConfig
from .clock import SimClock, loop_s
from .codec import BadInputCounters
from .dynamics import Disturbance, VehicleLimits
from .engine import FleetEngine
from .errors import SimConfigError
from .faults import DelayChannel, FaultChain, FunctionChannel
from .homes import DEFAULT_HOME, grid_homes
from .modes import PX4, flavour_named
from .poscontrol import ArduCopterParams, PX4Params
from .state import FleetState

__all__ = ["FleetStats", "SimFleet", "SimFleetThread", "VehicleEndpoint", "VehicleStatus"]

Addr = tuple[str, int]
_RECV_BATCH = 64


class VehicleEndpoint(NamedTuple):
    """Where a vehicle listens and who it is: UDP host and port, MAVLink system id."""

    host: str
    port: int
    sysid: int


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What a vehicle's autopilot currently reports."""

    index: int
    sysid: int
    mode: str
    custom_mode: int
    armed: bool
    ekf_ready: bool
    booted: bool
    silent: bool


@dataclass(slots=True)
class FleetStats:
    """Counters of the fleet (totals and per vehicle)."""

    total: BadInputCounters
    per_vehicle: list[BadInputCounters]
    datagrams_in: int
    datagrams_out: int
    send_errors: int
    dropped_by_faults: int
    behind_s: float
    sim_time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        """One status line (the CLI prints it to stderr)."""
        t = self.total
        bad = {k: v for k, v in t.as_dict().items() if k != "packets" and v}
        return (f"vehicle-sim: t={self.sim_time_s:.1f}s vehicles={len(self.per_vehicle)} "
                f"msgs_in={t.packets} dgrams_out={self.datagrams_out} bad={bad or 0} "
                f"fault_drops={self.dropped_by_faults} behind={self.behind_s:.2f}s")


class SimFleet:
    """``count`` simulated MAVLink vehicles on loopback UDP.

    Parameters
    ----------
    count : int
        Number of vehicles.
    autopilot : {"ardupilot", "px4"}
        Flavour of every vehicle.
    host : str
        Address the sockets bind.
    base_port : int
        Vehicle ``i`` binds ``base_port + i``; 0 gives each a free port.
    sysid_base : int
        System id of vehicle 0; ids wrap after 255 (each vehicle keeps its own endpoint).
    homes : array_like (count, 3), optional
        Home lat [deg], lon [deg], alt [m AMSL] per vehicle; default: a grid around ``home``.
    home : tuple, optional
        Grid origin; ArduPilot SITL's default location if omitted.
    spacing_m : float
        Grid spacing [m].
    speedup : float
        Sim seconds per wall second.
    physics_rate_hz : float
        Fixed physics rate [Hz, sim time].
    limits, disturbance : optional
        Airframe limits and wind for :class:`~vehicle_sim.dynamics.PointMassModel` (default
        limits: the flavour's fitted airframe, :data:`vehicle_sim.poscontrol.AIRFRAMES`).
    vel_bias_mps, vel_bias_tau_s : float, optional
        The reported velocity's wandering bias (std, correlation time); default the flavour's
        (:data:`vehicle_sim.poscontrol.VELOCITY_BIAS`: PX4 SIH's 0.2 m/s, 5 s).
    controller_params : ArduCopterParams or PX4Params, optional
        The flavour's position-controller parameters (default: the autopilot's defaults).
    pos_noise_m, vel_noise_mps : float
        Noise on reported telemetry (truth stays clean).
    ekf_delay_s, boot_s, boot_text :
        See :class:`~vehicle_sim.autopilot.AutopilotConfig`.
    gcs : (host, port), optional
        Also push every vehicle's stream to this address.
    loss, latency_s : float
        Fleet-wide packet loss probability and added latency [sim s], both directions.
    seed : int, optional
        Seed of noise, loss and the stream phases.
    status_interval_s : float, optional
        Print a status line to ``status_stream`` this often [wall s].
    signing_keys : KeyRing, optional
        Start every vehicle with MAVLink 2 signing on, with its key from this key ring (by
        system id; a vehicle without one starts unsigned): :mod:`vehicle_sim.signing`.
    """

    def __init__(self, count: int = 1, *, autopilot: str = "ardupilot", host: str = "127.0.0.1",
                 base_port: int = 0, sysid_base: int = 1, homes: ArrayLike | None = None,
                 home: tuple[float, float, float] | None = None, spacing_m: float = 5.0,
                 speedup: float = 1.0, physics_rate_hz: float = 100.0,
                 limits: VehicleLimits | None = None, disturbance: Disturbance | None = None,
                 pos_noise_m: float = 0.0, vel_noise_mps: float = 0.0, ekf_delay_s: float = 3.0,
                 boot_s: float = 1.0, boot_text: bool = False, gcs: Addr | None = None,
                 loss: float = 0.0, latency_s: float = 0.0, seed: int | None = None,
                 status_interval_s: float | None = None, status_stream: TextIO | None = None,
                 controller_params: ArduCopterParams | PX4Params | None = None,
                 vel_bias_mps: float | None = None, vel_bias_tau_s: float | None = None,
                 signing_keys: KeyRing | None = None) -> None:
        if not isinstance(count, int) or count < 1:
            raise SimConfigError(f"must be a positive integer, got {count!r}", field="count", value=count)
        if not 1 <= sysid_base <= 255:
            raise SimConfigError(f"must be 1..255, got {sysid_base!r}", field="sysid_base", value=sysid_base)
        if not 0 <= base_port <= 65535 or (base_port and base_port + count - 1 > 65535):
            raise SimConfigError(f"ports {base_port}..{base_port + count - 1} are not all valid",
                                 field="base_port", value=base_port)
        if not (physics_rate_hz > 0 and math.isfinite(physics_rate_hz)):
            raise SimConfigError(f"must be > 0, got {physics_rate_hz!r}", field="physics_rate_hz",
                                 value=physics_rate_hz)
        for name, v in (("ekf_delay_s", ekf_delay_s), ("boot_s", boot_s), ("spacing_m", spacing_m)):
            if not (math.isfinite(v) and v >= 0):
                raise SimConfigError(f"must be >= 0, got {v!r}", field=name, value=v)
        self.flavour = flavour_named(autopilot)
        #: "ardupilot" or "px4": whose position controller and airframe the fleet flies
        self.flavour_key = "px4" if self.flavour is PX4 else "ardupilot"
        self.count = count
        self.host = host
        self.base_port = base_port
        self.gcs = gcs
        self.clock = SimClock(speedup)  # validates speedup
        self.dt_s = 1.0 / physics_rate_hz
        self.status_interval_s = status_interval_s
        self.status_stream = status_stream or sys.stderr
        rng = np.random.default_rng(seed)
        self._rng = rng
        if homes is None:
            h = grid_homes(count, home or DEFAULT_HOME, spacing_m)
        else:
            h = np.asarray(homes, dtype=np.float64)
            if h.shape != (count, 3):
                raise SimConfigError(f"must have shape ({count}, 3), got {h.shape}", field="homes")
        self.state = FleetState(h, limits, disturbance=disturbance, pos_noise_m=pos_noise_m,
                                vel_noise_mps=vel_noise_mps, autopilot=self.flavour_key,
                                controller_params=controller_params, vel_bias_mps=vel_bias_mps,
                                vel_bias_tau_s=vel_bias_tau_s,
                                seed=None if seed is None else seed + 1)
        cfg = AutopilotConfig(ekf_delay_s=ekf_delay_s, boot_s=boot_s, boot_text=boot_text)
        salt = int.from_bytes(os.urandom(4) if seed is None else rng.bytes(4), "little")
        phases = rng.uniform(0.0, 1.0, count)
        self.autopilots = [
            Autopilot(i, (sysid_base - 1 + i) % 255 + 1, self.flavour, self.state,
                      uid=(salt << 32) | (i + 1), config=cfg,
                      unix_at_boot_s=self.clock.unix_at_boot_s, phase_s=float(phases[i]),
                      signing_key=None if signing_keys is None
                      else signing_keys.key_for((sysid_base - 1 + i) % 255 + 1))
            for i in range(count)
        ]
        self._socks: list[socket.socket] = []
        # Every vehicle socket behind one epoll: one event-loop callback per wake-up drains all
        # that are ready, instead of one callback per datagram (1,000 vehicles at 20 Hz).
        self._epoll: Any = None
        self._fd_index: dict[int, int] = {}
        self._last_peer: list[Addr | None] = [None] * count
        self._pending_delays: set[DelayChannel] = set()
        self.uplinks = [FaultChain(FunctionChannel(self._make_deliver(i)), rng=rng,
                                   on_pending=self._pending_delays.add) for i in range(count)]
        self.downlinks = [FaultChain(FunctionChannel(self._make_sender(i)), rng=rng,
                                     on_pending=self._pending_delays.add) for i in range(count)]
        self.set_loss(loss)
        self.set_latency(latency_s)
        self.engine = FleetEngine(self.state, self.autopilots, self.dt_s)
        self.engine.after_step = self._after_step
        self._task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping = False
        self._dgrams_in = 0
        self._dgrams_out = 0
        self._send_errors = 0
        self._behind_s = 0.0
        self.endpoints: list[VehicleEndpoint] = []

    # ---- lifecycle --------------------------------------------------------------------------

    async def __aenter__(self) -> SimFleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind every socket and start the physics loop."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        if hasattr(select, "epoll"):
            self._epoll = select.epoll()
            loop.add_reader(self._epoll.fileno(), self._on_epoll)
        try:
            for i in range(self.count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks.append(s)
                s.setblocking(False)
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
                port = self.base_port + i if self.base_port else 0
                try:
                    s.bind((self.host, port))
                except OSError as e:
                    raise SimConfigError(f"cannot bind UDP {self.host}:{port} for vehicle {i}: {e.strerror}",
                                         field="base_port", value=port) from None
                self.endpoints.append(VehicleEndpoint(self.host, s.getsockname()[1], self.autopilots[i].sysid))
                if self._epoll is not None:
                    self._epoll.register(s.fileno(), select.EPOLLIN)
                    self._fd_index[s.fileno()] = i
                else:  # pragma: no cover - not Linux
                    loop.add_reader(s.fileno(), self._on_readable, i)
        except BaseException:
            self._close_sockets()
            raise
        self.clock.rebase(0.0)
        self._task = loop.create_task(self._run(), name="vehicle-sim physics")

    async def stop(self) -> None:
        """Stop the loop and close every socket (idempotent)."""
        self._stopping = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._close_sockets()

    def _close_sockets(self) -> None:
        loop = self._loop
        if self._epoll is not None:
            if loop is not None:
                with contextlib.suppress(Exception):
                    loop.remove_reader(self._epoll.fileno())
            self._epoll.close()
            self._epoll = None
            self._fd_index.clear()
        for s in self._socks:
            if loop is not None and s.fileno() >= 0:
                with contextlib.suppress(Exception):
                    loop.remove_reader(s.fileno())
            s.close()
        self._socks.clear()

    # ---- the loop ----------------------------------------------------------------------------

    async def _run(self) -> None:
        eng = self.engine
        dt = eng.dt_s
        tick_wall = max(self.clock.wall_delay(dt), 0.002)
        # The most simulated time caught up in one go without reading the sockets. A larger
        # backlog is dropped (the sim clock slows down, as a lockstep SITL does): catching up
        # seconds of sim time in a burst would fly the vehicles open loop on their last
        # setpoint for that long, which no ground station can correct. 20 ms of sim time is
        # under half a 50 Hz control period; at high speed-ups one loop iteration (tick_wall)
        # already spans more, and two of them are allowed.
        max_lag_sim = max(0.02, 2 * dt, 2 * tick_wall * self.clock.speedup)
        next_wall = loop_s()
        next_status = loop_s() + (self.status_interval_s or 0.0)
        eng.service(self._broadcast)
        while not self._stopping:
            target = self.clock.now()
            if target - eng.t_s > max_lag_sim:
                # cannot keep up: do not simulate the lost time (a lockstep SITL slows down)
                self._behind_s += target - eng.t_s - max_lag_sim
                self.clock.rebase(eng.t_s + max_lag_sim)
                target = eng.t_s + max_lag_sim
            eng.advance(target, self._broadcast)
            if self._pending_delays:
                self._poll_delays(eng.t_s)
            now = loop_s()
            if self.status_interval_s and now >= next_status:
                next_status = now + self.status_interval_s
                print(self.stats.line(), file=self.status_stream, flush=True)
            next_wall += tick_wall
            delay = next_wall - now
            if delay < 0:
                next_wall = now
                delay = 0
            await asyncio.sleep(delay)

    def _after_step(self, t: float) -> None:
        if self._pending_delays:
            self._poll_delays(t)

    def _poll_delays(self, t: float) -> None:
        for link in list(self._pending_delays):
            link.poll(t)
            if not link.pending:
                self._pending_delays.discard(link)

    def _broadcast(self, i: int, data: bytes, t: float) -> None:
        peer = self._last_peer[i]
        chain = self.downlinks[i]  # with no fault active, chain.send is the socket sender itself
        if peer is not None:
            chain.send(data, peer, t)
        if self.gcs is not None and self.gcs != peer:
            chain.send(data, self.gcs, t)

    # ---- I/O ----------------------------------------------------------------------------------

    def _on_epoll(self) -> None:
        ep = self._epoll
        if ep is None:
            return
        index = self._fd_index
        # One datagram per ready socket: at 20 Hz a vehicle rarely has two waiting, and a
        # second recvfrom that fails costs more than a read. Epoll is level-triggered, so a
        # socket with more waiting is ready again on the next pass.
        for fd, _ in ep.poll(0, len(index) or 1):
            i = index.get(fd)
            if i is not None:
                self._on_readable(i, 1)

    def _on_readable(self, i: int, batch: int = _RECV_BATCH) -> None:
        s = self._socks[i]
        up = self.uplinks[i]  # with no fault active, its send is the autopilot's delivery itself
        for _ in range(batch):
            try:
                data, addr = s.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # e.g. ICMP port unreachable of an earlier send: not fatal
            self._dgrams_in += 1
            up.send(data, addr, self.engine.t_s)

    def _make_deliver(self, i: int) -> Any:
        def deliver(data: bytes, addr: Hashable, now_s: float) -> None:
            self._last_peer[i] = addr  # type: ignore[call-overload]
            reply = self.autopilots[i].receive(data, now_s, addr)
            if reply:
                self.downlinks[i].send(reply, addr, now_s)
        return deliver

    def _make_sender(self, i: int) -> Any:
        def send(data: bytes, addr: Hashable, now_s: float) -> None:
            if not self._socks:
                return
            try:
                self._socks[i].sendto(data, addr)  # type: ignore[call-overload]
                self._dgrams_out += 1
            except OSError:
                self._send_errors += 1
        return send

    # ---- inspection -----------------------------------------------------------------------------

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds since boot."""
        return self.engine.t_s

    def truth(self) -> dict[str, np.ndarray]:
        """True state (copies): ``pos_ned_m``, ``vel_ned_mps``, ``accel_ned_mps2`` (N, 3) in each
        vehicle's own local NED frame, ``home_lla`` (N, 3) [deg, deg, m AMSL], ``armed`` (N,)."""
        m = self.state.model
        return {"pos_ned_m": m.pos_ned_m.copy(), "vel_ned_mps": m.vel_ned_mps.copy(),
                "accel_ned_mps2": m.accel_ned_mps2.copy(), "home_lla": self.state.home_lla.copy(),
                "armed": self.state.armed.copy(), "sim_time_s": np.array(self.engine.t_s)}

    def vehicle(self, i: int) -> VehicleStatus:
        """Status of vehicle ``i``."""
        ap = self.autopilots[i]
        return VehicleStatus(i, ap.sysid, ap.mode.name, ap.mode.custom_mode, ap.armed, ap.ekf_ready,
                             ap.booted, self.downlinks[i].silence.is_silent(self.engine.t_s))

    @property
    def stats(self) -> FleetStats:
        """Bad-input and traffic counters."""
        total = BadInputCounters()
        per = [ap.counters for ap in self.autopilots]
        for c in per:
            total.add(c)
        drops = sum(c.dropped for c in self.uplinks) + sum(c.dropped for c in self.downlinks)
        return FleetStats(total, list(per), self._dgrams_in, self._dgrams_out, self._send_errors,
                          drops, self._behind_s, self.engine.t_s)

    # ---- faults -------------------------------------------------------------------------------

    def _select(self, vehicles: int | Iterable[int] | None) -> Sequence[int]:
        if vehicles is None:
            return range(self.count)
        idx = [vehicles] if isinstance(vehicles, int) else list(vehicles)
        for i in idx:
            if not 0 <= i < self.count:
                raise SimConfigError(f"no vehicle {i} in a fleet of {self.count}", field="vehicle", value=i)
        return idx

    def set_loss(self, p: float, vehicles: int | Iterable[int] | None = None) -> None:
        """Drop each datagram (both directions) with probability ``p`` on ``vehicles`` (default all)."""
        if not 0.0 <= p <= 1.0:
            raise SimConfigError(f"must be within 0..1, got {p!r}", field="loss", value=p)
        for i in self._select(vehicles):
            self.uplinks[i].loss.p = p
            self.downlinks[i].loss.p = p

    def set_latency(self, latency_s: float, vehicles: int | Iterable[int] | None = None, *,
                    jitter_s: float = 0.0) -> None:
        """Delay every datagram (both directions) by ``latency_s`` sim seconds, plus a random
        extra delay in [0, ``jitter_s``) drawn per datagram from the fleet's seeded generator:
        datagrams closer together than the jitter arrive out of order."""
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise SimConfigError(f"must be >= 0 s, got {latency_s!r}", field="latency", value=latency_s)
        if not (math.isfinite(jitter_s) and jitter_s >= 0):
            raise SimConfigError(f"must be >= 0 s, got {jitter_s!r}", field="jitter", value=jitter_s)
        for i in self._select(vehicles):
            for chain in (self.uplinks[i], self.downlinks[i]):
                chain.delay.latency_s = latency_s
                chain.delay.jitter_s = jitter_s

    def silence(self, vehicles: int | Iterable[int] | None = None, *, at_s: float | None = None,
                duration_s: float = math.inf) -> None:
        """Make ``vehicles`` go silent (neither send nor hear) from sim time ``at_s`` (default now)
        for ``duration_s`` sim seconds (default: until :meth:`resume`)."""
        start = self.engine.t_s if at_s is None else at_s
        for i in self._select(vehicles):
            for chain in (self.uplinks[i], self.downlinks[i]):
                chain.silence.add_window(start, start + duration_s)

    def delay_ekf(self, vehicles: int | Iterable[int] | None = None, *, until_s: float = math.inf) -> None:
        """Keep the EKF of ``vehicles`` without a position until sim time ``until_s`` (default:
        for good), as a vehicle without GPS: no LOCAL_POSITION_NED, no origin, no home, the
        pre-arm bit unhealthy, "PreArm: Need Position Estimate", arming refused."""
        if not (until_s >= 0):
            raise SimConfigError(f"must be >= 0 s, got {until_s!r}", field="until_s", value=until_s)
        for i in self._select(vehicles):
            ap = self.autopilots[i]
            if not ap.ekf_ready:
                ap.ekf_at_s = until_s

    def set_battery_voltage(self, volts: float, vehicles: int | Iterable[int] | None = None, *,
                            at_s: float | None = None) -> None:
        """Force the pack voltage [V] of ``vehicles`` from sim time ``at_s`` (default now), as
        SITL's SIM_BATT_VOLTAGE does (:mod:`vehicle_sim.battery`)."""
        start = self.engine.t_s if at_s is None else at_s
        for i in self._select(vehicles):
            self.autopilots[i].battery.force_voltage_at(start, volts)

    def resume(self, vehicles: int | Iterable[int] | None = None) -> None:
        """End every silence of ``vehicles``."""
        for i in self._select(vehicles):
            for chain in (self.uplinks[i], self.downlinks[i]):
                chain.silence.windows = ()
                chain.silence.silent = False

    async def wait_until(self, sim_s: float, *, timeout_s: float = 60.0) -> None:
        """Wait (asynchronously) until the sim time reaches ``sim_s``."""
        deadline = loop_s() + timeout_s
        while self.engine.t_s < sim_s:
            if loop_s() > deadline:
                raise TimeoutError(f"sim time {self.engine.t_s:.2f} s did not reach {sim_s:.2f} s in {timeout_s} s")
            await asyncio.sleep(min(0.005, max(0.001, self.clock.wall_delay(sim_s - self.engine.t_s))))


class SimFleetThread:
    """A :class:`SimFleet` running its own event loop in a background thread.

    ``with SimFleetThread(count=3, speedup=5) as fleet: ...`` gives the started fleet; reads
    (``truth()``, ``vehicle()``, ``stats``) are safe snapshots; fault methods are applied
    between physics steps.
    """

    def __init__(self, **kwargs: Any) -> None:
        self._kwargs = kwargs
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="vehicle-sim", daemon=True)
        self.fleet: SimFleet | None = None

    def __enter__(self) -> SimFleet:
        self._thread.start()

        async def make() -> SimFleet:
            f = SimFleet(**self._kwargs)
            await f.start()
            return f
        try:
            self.fleet = asyncio.run_coroutine_threadsafe(make(), self._loop).result(timeout=60)
        except BaseException:
            self._shutdown()
            raise
        return self.fleet

    def __exit__(self, *exc: object) -> None:
        if self.fleet is not None:
            asyncio.run_coroutine_threadsafe(self.fleet.stop(), self._loop).result(timeout=30)
        self._shutdown()

    def _shutdown(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=30)
        self._loop.close()

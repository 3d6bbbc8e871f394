"""``gcs-swarm demo``: a simulated fleet of the mission's size as a child process, flown live.

The fleet (``vehicle-sim``) is spawned at the mission's launch grid: one home per vehicle
(the sim's ``--homes-file``), each the launch position of its uav on the ground around
``home`` (the mission's ``origin`` when it has one on the Earth, else ArduPilot SITL's CMAC), so the mission starts from its planned state once the vehicles have climbed to the
mission altitude. Every vehicle gets its own UDP port (the per-vehicle link model); the ground
station learns the ports from the ``ready`` line the simulator prints.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import shlex
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from ..errors import FlightError
from ..link.signing import default_key_path
from ..mission import Mission, load_mission
from ..mission.geo import fixed_origin
from .options import FlyOptions
from .runner import MissionRunner
from .shards import local_links, report_lost_shards

__all__ = ["DEMO_HOME", "SimProcess", "fly_demo", "fly_sitl", "launch_homes", "start_homes",
           "write_homes_file"]

#: Where the demo fleet stands: ArduPilot SITL's default location (CMAC) [deg, deg, m AMSL].
DEMO_HOME = (-35.363261, 149.165230, 584.0)


def launch_homes(mission: Mission, home: tuple[float, float, float] | None = None) -> np.ndarray:
    """Home of every uav (N, 3) [lat deg, lon deg, alt m AMSL]: its launch position on the ground,
    the leader (uav 0) at ``home``; a mission with an ``origin`` on the Earth is laid at it (its
    launch slots, where ``fly`` expects the vehicles), whatever ``home`` says."""
    origin = fixed_origin(mission)
    if origin is not None:
        home, ne = origin, mission.start_ned_m[:, :2]
    else:
        home = DEMO_HOME if home is None else home
        ne = mission.start_ned_m[:, :2] - mission.start_ned_m[0, :2]
    lat, lon, alt = pymap3d.ned2geodetic(ne[:, 0], ne[:, 1], np.zeros(len(ne)), *home)
    return np.column_stack([lat, lon, alt])


def start_homes(mission: Mission, start: str = "grid",
                home: tuple[float, float, float] | None = None) -> np.ndarray:
    """Homes (N, 3) [lat deg, lon deg, alt m AMSL] of a fleet started ``start`` (around ``home``,
    default the mission's origin, else :data:`DEMO_HOME`):

    * ``"grid"``: the mission's launch grid (:func:`launch_homes`);
    * ``"line"`` or ``"line:SPACING"``: in a line due east, SPACING m apart (default 15);
    * ``"scatter"`` or ``"scatter:SEED"``: at random in a square around ``home``, no two closer
      than twice the safety radius.

    The ground station starts from wherever the vehicles are: it lays the launch grid over the
    fleet, gives each vehicle its nearest launch point and forms up there."""
    kind, _, arg = start.partition(":")
    n = mission.layout.size
    if kind == "grid" and not arg:
        return launch_homes(mission, home)
    home = (fixed_origin(mission) or DEMO_HOME) if home is None else home
    if kind == "line":
        spacing = float(arg) if arg else 15.0
        if not spacing > 0:
            raise ValueError(f"start {start!r}: the spacing must be > 0")
        ne = np.column_stack([np.zeros(n), spacing * np.arange(n)])
    elif kind == "scatter":
        rng = np.random.default_rng(int(arg) if arg else 0)
        side = 2.0 * mission.spacing_m * np.sqrt(n)
        pts: list[np.ndarray] = []
        while len(pts) < n:
            p = rng.uniform(-side / 2, side / 2, 2)
            if all(np.hypot(*(p - q)) >= 2.0 * mission.safety_radius_m + 1.0 for q in pts):
                pts.append(p)
        ne = np.array(pts)
    else:
        raise ValueError(f"start {start!r}: expected grid, line[:SPACING_M] or scatter[:SEED]")
    lat, lon, alt = pymap3d.ned2geodetic(ne[:, 0], ne[:, 1], np.zeros(n), *home)
    return np.column_stack([lat, lon, alt])


def write_homes_file(path: str | os.PathLike[str], homes: np.ndarray) -> Path:
    """Write ``homes`` as the JSON list ``vehicle-sim --homes-file`` reads."""
    p = Path(path)
    p.write_text(json.dumps([[round(float(a), 9), round(float(b), 9), round(float(c), 3)]
                             for a, b, c in homes]) + "\n")
    return p


class SimProcess:
    """``vehicle-sim`` as a child process; ``async with`` starts it and stops it (SIGTERM, then kill).

    Parameters
    ----------
    count : int
        Number of vehicles.
    homes_file : path
        One home per vehicle.
    autopilot : {"ardupilot", "px4"}
    speedup : float
    extra_args : sequence of str or str
        More ``vehicle-sim`` options (``--loss 0.1``, ``--silent 3@60``), verbatim.
    gcs : str, optional
        ``HOST:PORT`` the vehicles also push to (the shared-port link model).
    """

    def __init__(self, count: int, homes_file: str | os.PathLike[str], *, autopilot: str = "ardupilot",
                 speedup: float = 1.0, extra_args: Sequence[str] | str = (), gcs: str | None = None,
                 seed: int | None = None, ready_timeout_s: float = 60.0) -> None:
        extra = shlex.split(extra_args) if isinstance(extra_args, str) else list(extra_args)
        self.argv = [sys.executable, "-m", "vehicle_sim.cli", "--count", str(count), "--autopilot", autopilot,
                     "--base-port", "0", "--homes-file", str(homes_file), "--speedup", repr(float(speedup)),
                     "--status-interval", "0", *(["--gcs", gcs] if gcs else []),
                     *(["--seed", str(seed)] if seed is not None else []), *extra]
        self.ready_timeout_s = ready_timeout_s
        self.proc: asyncio.subprocess.Process | None = None
        self.ready: dict[str, Any] = {}
        self._stderr_tail: list[str] = []
        self._stderr_task: asyncio.Task[None] | None = None

    @property
    def endpoints(self) -> list[str]:
        """``udp://HOST:PORT`` of every vehicle, in vehicle order."""
        return [f"udp://{e['host']}:{e['port']}" for e in self.ready.get("endpoints", [])]

    async def __aenter__(self) -> SimProcess:
        self.proc = await asyncio.create_subprocess_exec(
            *self.argv, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE)
        self._stderr_task = asyncio.create_task(self._drain_stderr(), name="vehicle-sim stderr")
        try:
            assert self.proc.stdout is not None
            line = await asyncio.wait_for(self.proc.stdout.readline(), self.ready_timeout_s)
            if not line:
                await self.proc.wait()
                raise FlightError(f"vehicle-sim exited with status {self.proc.returncode} before it was "
                                  f"ready: {self._tail()}")
            try:
                self.ready = json.loads(line)
            except json.JSONDecodeError:
                raise FlightError(f"vehicle-sim printed {line[:200]!r} instead of its ready line") from None
        except TimeoutError:
            await self._stop()
            raise FlightError(f"vehicle-sim not ready after {self.ready_timeout_s:g} s: {self._tail()}") from None
        except BaseException:
            await self._stop()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._stop()

    async def _drain_stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        async for raw in self.proc.stderr:
            self._stderr_tail = ([*self._stderr_tail, raw.decode(errors="replace").rstrip()])[-20:]

    @property
    def last_stats(self) -> str:
        """The simulator's last status line (its counters, ``behind=`` when it could not keep up)."""
        lines = [ln for ln in self._stderr_tail if ln.startswith("vehicle-sim:")]
        return lines[-1] if lines else ""

    def _tail(self) -> str:
        return " | ".join(self._stderr_tail[-5:]) or "(no output)"

    async def _stop(self) -> None:
        proc = self.proc
        if proc is not None and proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        if self._stderr_task is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.wait_for(self._stderr_task, 2.0)


async def fly_demo(mission: Mission | str | os.PathLike[str], options: FlyOptions, *,
                   autopilot: str = "ardupilot", speedup: float = 1.0, sim_args: Sequence[str] | str = (),
                   home: tuple[float, float, float] | None = None, seed: int | None = None,
                   runner_hook: Any = None, status_stream: Any = None,
                   start: str = "grid", shards: int = 0) -> MissionRunner:
    """Start a ``vehicle-sim`` fleet (at the mission's launch grid, or as ``start`` says, see
    :func:`start_homes`), fly the mission, land, stop it.

    Returns the finished :class:`MissionRunner` (its ``summary``, ``stats``, ``events``).
    ``runner_hook(runner)`` is called once the runner exists (to wire a bridge to it).
    With ``options.signing`` on, the simulated fleet starts provisioned from the same key file
    (``vehicle-sim --signing-key``). With ``shards`` K > 0 the links are K local shard processes'
    (:mod:`gcs_swarm.shard`; ``runner.shards`` is their :class:`~gcs_swarm.shard.LocalShards`).
    """
    m = mission if isinstance(mission, Mission) else load_mission(Path(mission))
    if options.signing != "off":
        keys = options.keys_file if options.keys_file is not None else default_key_path()
        extra = shlex.split(sim_args) if isinstance(sim_args, str) else list(sim_args)
        sim_args = [*extra, "--signing-key", str(keys)]
    if options.gcs_loss in ("land", "rtl") and speedup > 1:
        # the GCS-loss timeout in wall seconds: at speed-up K a stall of the ground station of
        # 1/K of it (a busy host) would otherwise land the fleet (ArduCopter takes at most 120 s)
        options = dataclasses.replace(options, gcs_loss_timeout_s=float(
            min(120, math.ceil(options.gcs_loss_timeout_s * speedup))))
    if options.log_dir is not None:
        Path(options.log_dir).mkdir(parents=True, exist_ok=True)
        homes_dir: Any = contextlib.nullcontext(str(options.log_dir))
    else:
        homes_dir = tempfile.TemporaryDirectory(prefix="gcs-swarm-demo-")
    with homes_dir as d:
        homes = write_homes_file(Path(d) / "homes.json", start_homes(m, start, home))
        async with SimProcess(m.layout.size, homes, autopilot=autopilot, speedup=speedup,
                              extra_args=sim_args, seed=seed) as sim:
            # command timeouts are wall time: at speed-up K an ACK lost for 1 s is K sim seconds,
            # long enough for an armed vehicle waiting on the ground to disarm itself
            fleet_kwargs = {"command_timeout_s": max(0.15, 1.0 / speedup), "command_attempts": 6}
            async with local_links(sim.endpoints, shards) as (connect, local):
                runner = MissionRunner(m, connect, options, status_stream=status_stream,
                                       fleet_kwargs=fleet_kwargs)
                report_lost_shards(runner, local)
                if runner_hook is not None:
                    runner_hook(runner)
                runner.sim = sim  # type: ignore[attr-defined]
                try:
                    await runner.run()
                finally:
                    await sim._stop()
                    if sim.last_stats:
                        runner.printer.message(sim.last_stats)
    return runner


async def fly_sitl(mission: Mission | str | os.PathLike[str], options: FlyOptions, *,
                   kind: str, binary: str | os.PathLike[str], speedup: float = 1.0,
                   start: str = "line", home: tuple[float, float, float] | None = None,
                   port: int | None = None, status_stream: Any = None,
                   params: dict[str, float] | None = None) -> MissionRunner:
    """Fly ``mission`` on real SITL instances (``kind`` "arducopter" or "px4", see
    :class:`vehicle_sim.sitl.SitlFleet`) started ``start`` (:func:`start_homes`), all pushing
    to one UDP port of the ground station (``udpin``); ``params``: ArduCopter parameters every
    instance boots with (``{"SIM_WIND_SPD": 5, "SIM_WIND_TURB": 2}``). Returns the finished runner."""
    from vehicle_sim.sitl import PX4_GCS_PORT, SitlFleet

    m = mission if isinstance(mission, Mission) else load_mission(Path(mission))
    homes = start_homes(m, start, home)
    if port is None:
        port = PX4_GCS_PORT if kind == "px4" else 14650
    with SitlFleet(kind, binary, homes, port=port, speedup=speedup, params=params) as sitl:  # type: ignore[arg-type]
        fleet_kwargs = {"command_timeout_s": max(0.3, 1.5 / speedup), "command_attempts": 8}
        runner = MissionRunner(m, [f"udpin://127.0.0.1:{port}"], options, status_stream=status_stream,
                               fleet_kwargs=fleet_kwargs)
        runner.sitl = sitl  # type: ignore[attr-defined]
        await runner.run()
    return runner

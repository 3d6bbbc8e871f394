"""Real autopilots as a fleet: K ArduCopter SITL or PX4 SITL (SIH) instances on this machine.

The judge of the simulator is the real autopilot. :class:`SitlFleet` starts K instances of a
binary built from the autopilot's own source (how to build them here: ``docs/real_autopilots.md``),
each in its own working directory with its own home, all pushing MAVLink to one UDP port of
the ground station, and stops them all on exit::

    with SitlFleet("arducopter", "/path/to/arducopter", homes, port=14650, speedup=4) as sitl:
        ...  # gcs-swarm fly MISSION --connect udpin://127.0.0.1:14650 --sysids 1-7

* ArduCopter: ``arducopter --model quad --speedup S --defaults copter.parm -I i --sysid i+1
  --serial0 udpclient:127.0.0.1:PORT --home LAT,LON,ALT,0``. SITL exits when the process that
  started it is gone, so each runs under its own session leader that stays.
* PX4: ``bin/px4 -i i -d`` from the build directory with ``PX4_SYS_AUTOSTART=10040
  PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim PX4_HOME_LAT/LON/ALT`` and
  ``PX4_SIM_SPEED_FACTOR``; every instance sends its GCS link to 127.0.0.1:14550 (``port`` must
  be 14550) with system id ``i + 1``.

Traffic stays on 127.0.0.1. Nothing here is needed to use vehicle-sim; it is how the tests and
benchmarks put the real thing beside it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .clock import monotonic_s

__all__ = ["SitlFleet", "line_homes"]

PX4_GCS_PORT = 14550


def line_homes(count: int, spacing_m: float = 15.0,
               origin: tuple[float, float, float] = (-35.363261, 149.165230, 584.0)) -> np.ndarray:
    """``count`` homes in a line due east, ``spacing_m`` apart: (count, 3) lat [deg], lon [deg],
    alt [m AMSL] (the start the real-autopilot runs use)."""
    lat, lon, alt = origin
    m_per_deg_lon = 111319.49 * np.cos(np.radians(lat))
    return np.array([[lat, lon + i * spacing_m / m_per_deg_lon, alt] for i in range(count)])


class SitlFleet:
    """K real SITL instances (see the module docstring); a context manager.

    Parameters
    ----------
    kind : "arducopter" or "px4"
    binary : path
        ArduCopter: the ``arducopter`` binary (its source tree's
        ``Tools/autotest/default_params/copter.parm`` is found from it, or give ``defaults``).
        PX4: the ``bin/px4`` binary inside ``build/px4_sitl_default``.
    homes : array_like, shape (K, 3)
        lat [deg], lon [deg], alt [m AMSL] per instance.
    port : int
        The ground station's UDP port every instance pushes to (PX4: 14550).
    speedup : float
        Simulation speed factor (ArduCopter ``--speedup``, PX4 ``PX4_SIM_SPEED_FACTOR``).
    extra_args : sequence of str
        More arguments for every ArduCopter instance (``--serial1 udpclient:HOST:PORT``).
    params : mapping of str to float, optional
        ArduCopter parameters every instance boots with, after ``copter.parm`` (a second
        defaults file): e.g. ``{"SIM_WIND_SPD": 5, "SIM_WIND_DIR": 270, "SIM_WIND_TURB": 2}``.
    workdir : path, optional
        Where the instances' working directories go (default: a temporary directory).
    """

    def __init__(self, kind: Literal["arducopter", "px4"], binary: str | os.PathLike[str],
                 homes: ArrayLike, *, port: int = 14650, speedup: float = 1.0,
                 extra_args: Sequence[str] = (),
                 params: dict[str, float] | None = None,
                 defaults: str | os.PathLike[str] | None = None,
                 workdir: str | os.PathLike[str] | None = None) -> None:
        if kind not in ("arducopter", "px4"):
            raise ValueError(f"SitlFleet: kind must be 'arducopter' or 'px4', got {kind!r}")
        self.kind = kind
        self.binary = Path(binary).resolve()
        if not self.binary.is_file() or not os.access(self.binary, os.X_OK):
            raise FileNotFoundError(f"SitlFleet: {self.binary} is not an executable file")
        self.homes = np.asarray(homes, dtype=np.float64).reshape(-1, 3)
        self.count = len(self.homes)
        if kind == "px4" and port != PX4_GCS_PORT:
            raise ValueError(f"SitlFleet: PX4 instances send to port {PX4_GCS_PORT}, got port={port}")
        self.port = int(port)
        self.speedup = float(speedup)
        self.extra_args = list(extra_args)
        self.params = dict(params or {})
        if self.params and kind != "arducopter":
            raise ValueError("SitlFleet: params= sets ArduCopter parameters (PX4 SIH takes its own through its rcS)")
        for name, value in self.params.items():
            if not (name.replace("_", "").isalnum() and name.isupper() and isinstance(value, int | float)):
                raise ValueError(f"SitlFleet: bad parameter {name!r} = {value!r}")
        if kind == "arducopter":
            parm = Path(defaults) if defaults else self._find_parm()
            if not parm.is_file():
                raise FileNotFoundError(f"SitlFleet: no copter.parm at {parm} (give defaults=)")
            self.defaults = parm
        self._own_dir = workdir is None
        self.workdir = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix=f"sitl-{kind}-"))
        self._procs: list[subprocess.Popen[bytes]] = []

    def _find_parm(self) -> Path:
        # build/sitl/bin/arducopter -> <source>/Tools/autotest/default_params/copter.parm
        return self.binary.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"

    @property
    def sysids(self) -> list[int]:
        """System ids of the instances (``i + 1``)."""
        return list(range(1, self.count + 1))

    def __enter__(self) -> SitlFleet:
        try:
            for i in range(self.count):
                self._procs.append(self._start(i))
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def _start(self, i: int) -> subprocess.Popen[bytes]:
        lat, lon, alt = self.homes[i]
        log = self.workdir / f"instance-{i}.log"
        env = dict(os.environ)
        if self.kind == "arducopter":
            cwd = self.workdir / str(i)
            cwd.mkdir(parents=True, exist_ok=True)
            defaults = str(self.defaults)
            if self.params:
                extra = cwd / "extra.parm"
                extra.write_text("".join(f"{k} {v:g}\n" for k, v in self.params.items()))
                defaults += f",{extra}"
            args = [str(self.binary), "--model", "quad", "--speedup", f"{self.speedup:g}",
                    "--defaults", defaults, "-I", str(i), "--sysid", str(i + 1),
                    "--serial0", f"udpclient:127.0.0.1:{self.port}",
                    "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},0", *self.extra_args]
        else:
            cwd = self.binary.parents[1]  # build/px4_sitl_default; px4 -i i uses rootfs/i
            env.update(PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx",
                       PX4_SIMULATOR="sihsim", PX4_HOME_LAT=f"{lat:.7f}", PX4_HOME_LON=f"{lon:.7f}",
                       PX4_HOME_ALT=f"{alt:.2f}", PX4_SIM_SPEED_FACTOR=f"{self.speedup:g}")
            args = [str(self.binary), "-i", str(i), "-d"]
        with open(log, "wb") as out:
            # its own session: Ctrl-C of the caller does not reach it, stop() does
            return subprocess.Popen(args, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)

    def alive(self) -> list[bool]:
        """Which instances still run."""
        return [p.poll() is None for p in self._procs]

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every instance (SIGTERM, then SIGKILL) and remove a temporary working directory."""
        for p in self._procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = monotonic_s() + timeout_s
        for p in self._procs:
            try:
                p.wait(max(0.1, deadline - monotonic_s()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self._procs.clear()
        if self._own_dir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def log_tail(self, i: int, lines: int = 20) -> str:
        """The last lines an instance printed (for error messages)."""
        path = self.workdir / f"instance-{i}.log"
        try:
            return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

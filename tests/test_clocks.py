"""One clock per side (issue 21): the ground station reads the host's time only in
``gcs_swarm/clock.py``, the simulator only in ``vehicle_sim/clock.py``; the vehicles' clocks as
the ground station sees them (``link/clock.py``, ``flight/timing.py``) read none at all."""

from __future__ import annotations

import ast
import asyncio
import time
from pathlib import Path

from gcs_swarm import clock

ROOT = Path(__file__).resolve().parents[1]

#: what reading the host's time looks like: the module, or the event loop asked for its time
_TIME_MODULES = {"time"}


def _time_reads(path: Path) -> list[str]:
    """Where ``path`` imports :mod:`time` or calls ``<something>.time()`` (``loop.time()``)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if (isinstance(node, ast.Import) and any(a.name.split(".")[0] in _TIME_MODULES for a in node.names)) or (isinstance(node, ast.ImportFrom) and not node.level and node.module in _TIME_MODULES) or (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "time"
              and not node.args):
            found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    return found


def _reads_in(package: str) -> dict[str, list[str]]:
    return {str(p.relative_to(ROOT)): r for p in sorted((ROOT / package).rglob("*.py")) if (r := _time_reads(p))}


def test_only_the_ground_stations_clock_module_reads_the_hosts_time():
    reads = _reads_in("gcs_swarm")
    assert set(reads) == {"gcs_swarm/clock.py"}, (
        "read time through gcs_swarm.clock (monotonic_s, wall_s, cpu_cost_s, loop_s, a Clock): "
        + "; ".join(r for f, rs in reads.items() if f != "gcs_swarm/clock.py" for r in rs))


def test_only_the_simulators_clock_module_reads_the_hosts_time():
    reads = _reads_in("vehicle_sim")
    assert set(reads) == {"vehicle_sim/clock.py"}, "; ".join(
        r for f, rs in reads.items() if f != "vehicle_sim/clock.py" for r in rs)


def test_the_clock_module_is_a_leaf():
    """Every layer may use it (the wire's signing timestamps too): it imports nothing of ours."""
    tree = ast.parse((ROOT / "gcs_swarm" / "clock.py").read_text(encoding="utf-8"))
    ours = [ast.unparse(n) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
            and (n.level or (n.module or "").startswith(("gcs_swarm", "vehicle_sim")))]
    assert ours == []


def test_the_clocks_read_what_they_name():
    t0, w0 = time.monotonic(), time.time()
    assert t0 <= clock.monotonic_s() <= time.monotonic()
    assert w0 <= clock.wall_s() <= time.time()
    a = clock.cpu_cost_s()
    assert clock.cpu_cost_s() >= a

    async def on_the_loop() -> tuple[float, float, float]:
        loop = asyncio.get_running_loop()
        before = loop.time()
        return before, clock.loop_s(), clock.LoopClock().now()

    before, via_fn, via_clock = asyncio.run(on_the_loop())
    assert before <= via_fn <= via_clock

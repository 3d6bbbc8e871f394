"""The ground station's imports run one way (issue 10): read from the source with ``ast``.

``live -> flight, control, mission, link``; ``flight -> control, mission, link``;
``mission -> control``; ``control`` imports neither; ``gcs_swarm.autopilots`` is a leaf the
others read; only the plants of the in-memory flight, the
offline flight and the demo (which run the simulator) import ``vehicle_sim``; no cycle among the
modules' top-level imports, and no circle between two modules of ``gcs_swarm`` or
``vehicle_sim`` even through imports made for types only or inside a function (issue 21).
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "gcs_swarm"
SIM = PKG.parent / "vehicle_sim"

#: Circles still to be removed, each with who removes it; delete the entry when it is gone
#: (test_no_import_circle_even_for_types fails on one that no longer exists).
KNOWN_CIRCLES: set[frozenset[str]] = set()

#: may import vehicle_sim: they run the simulator
SIMULATOR_USERS = {"gcs_swarm.offline", "gcs_swarm.live.demo", "gcs_swarm.flight.plants"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, *, top_level_only: bool, types: bool = False) -> set[str]:
    """Absolute names of the modules ``path`` imports (``TYPE_CHECKING`` blocks left out
    unless ``types``)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                if types:
                    visit(node.body)
                continue
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                out.add(mod)
                for a in node.names:  # ``from . import x`` may name a submodule
                    if (PKG.parent / (mod + "." + a.name).replace(".", "/")).with_suffix(".py").exists():
                        out.add(mod + "." + a.name)
            elif not top_level_only or isinstance(node, (ast.If, ast.Try, ast.With)):
                for field in ("body", "orelse", "finalbody", "handlers"):
                    sub = getattr(node, field, None)
                    if isinstance(sub, list):
                        visit([s for s in sub if isinstance(s, ast.stmt)]
                              + [s for h in sub if isinstance(h, ast.ExceptHandler) for s in h.body])

    visit(tree.body)
    return out


def _modules(*, with_sim: bool = False) -> dict[str, Path]:
    roots = (PKG, SIM) if with_sim else (PKG,)
    return {_module_name(p): p for root in roots for p in sorted(root.rglob("*.py"))}


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_control_imports_neither_mission_nor_the_io_layers():
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.control"):
            continue
        for imp in _imports(path, top_level_only=False):
            for other in ("mission", "live", "link", "mqtt", "flightlog", "offline", "cli", "autopilots"):
                assert not _within(imp, f"gcs_swarm.{other}"), f"{name} imports {imp}"


def test_the_autopilot_profiles_are_a_leaf_link_flight_and_live_read():
    """``gcs_swarm.autopilots`` (one profile per autopilot) imports nothing of gcs_swarm but
    its errors, so that the link, the flight kernel and the live loop can all read it; the
    controller knows no autopilot (it is given the loop delay, the drag)."""
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.autopilots"):
            continue
        for imp in _imports(path, top_level_only=False, types=True):
            if _within(imp, "gcs_swarm") or _within(imp, "vehicle_sim"):
                assert _within(imp, "gcs_swarm.autopilots") or imp == "gcs_swarm.errors", f"{name} imports {imp}"


def test_mission_imports_control_but_not_the_io_layers():
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.mission"):
            continue
        for imp in _imports(path, top_level_only=False):
            for other in ("live", "link", "mqtt", "flightlog", "offline", "cli"):
                assert not _within(imp, f"gcs_swarm.{other}"), f"{name} imports {imp}"


def test_the_flight_kernel_imports_neither_the_live_loop_nor_the_io_layers():
    """The kernel every flight steps (live, simulate, check) is pure: it may read a mission and
    the telemetry table's type, never the runner, the sockets' pump, MQTT or the web view."""
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.flight"):
            continue
        for imp in _imports(path, top_level_only=False):
            for other in ("live", "mqtt", "web", "flightlog", "offline", "cli", "link.fleet", "link.transports"):
                assert not _within(imp, f"gcs_swarm.{other}"), f"{name} imports {imp}"


def test_mission_does_not_import_the_flight():
    for name, path in _modules().items():
        if _within(name, "gcs_swarm.mission"):
            for imp in _imports(path, top_level_only=False):
                assert not _within(imp, "gcs_swarm.flight"), f"{name} imports {imp}"


def test_link_imports_wire_but_nothing_that_flies():
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.link"):
            continue
        for imp in _imports(path, top_level_only=False, types=True):
            for other in ("live", "mission", "control", "mqtt", "web", "flightlog", "offline", "cli"):
                assert not _within(imp, f"gcs_swarm.{other}"), f"{name} imports {imp}"


def test_wire_is_a_leaf_both_ends_build_on():
    """``gcs_swarm.wire`` is what the ground station and the simulator share: it imports
    nothing of gcs_swarm but its errors and the ground station's clock, both leaves (and never
    vehicle_sim)."""
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.wire"):
            continue
        for imp in _imports(path, top_level_only=False, types=True):
            if _within(imp, "gcs_swarm") or _within(imp, "vehicle_sim"):
                assert _within(imp, "gcs_swarm.wire") or imp in ("gcs_swarm.errors", "gcs_swarm.clock"), \
                    f"{name} imports {imp}"


def test_only_the_offline_flight_and_the_demo_import_the_simulator():
    users = {name for name, path in _modules().items()
             if any(_within(imp, "vehicle_sim") for imp in _imports(path, top_level_only=False))}
    assert users <= SIMULATOR_USERS, sorted(users - SIMULATOR_USERS)


def _graph(*, top_level_only: bool, types: bool) -> dict[str, set[str]]:
    """Module -> the modules of ``gcs_swarm`` and ``vehicle_sim`` it imports."""
    mods = _modules(with_sim=True)

    def with_parents(imp: str) -> set[str]:  # importing ``pkg.sub`` runs ``pkg/__init__`` first
        parts = imp.split(".")
        return {".".join(parts[:k]) for k in range(1, len(parts) + 1)}

    return {name: {i for imp in _imports(path, top_level_only=top_level_only, types=types)
                   for i in with_parents(imp)
                   if i in mods and not _within(name, i)}  # a module's own packages are already running
            for name, path in mods.items()}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of two modules or
    more, each as one circle through them (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(_circle_through(graph, sorted(comp)))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def _circle_through(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """One circle from ``comp[0]`` back to it inside the component (a shortest one), for the message."""
    start, members = comp[0], set(comp)
    paths = {start: [start]}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(graph[v] & members):
            if w == start:
                return [*paths[v], start]
            if w not in paths:
                paths[w] = [*paths[v], w]
                todo.append(w)
    return comp


def test_no_import_circle_even_for_types():
    """Two modules that import each other are one module in two files, whatever the import
    is for: a circle through an import under ``TYPE_CHECKING`` or inside a function counts
    (issue 21 named three such: link/fleet <-> link/vehicle, wire/framing <-> wire/signing,
    mission/feasibility <-> mission/mission)."""
    circles = _circles(_graph(top_level_only=False, types=True))
    found = {frozenset(c) for c in circles}
    new = [" -> ".join(c) for c in circles if frozenset(c) not in KNOWN_CIRCLES]
    assert not new, "import circle(s): " + "; ".join(new)
    gone = [sorted(k) for k in KNOWN_CIRCLES if k not in found]
    assert not gone, f"no longer a circle, delete it from KNOWN_CIRCLES: {gone}"


def test_the_circle_finder_finds_a_circle_and_names_it():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    assert _circles(graph) == [["a", "b", "c", "a"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    """No cycle among the modules' top-level imports (what Python runs when it imports them),
    in ``gcs_swarm`` and ``vehicle_sim``."""
    circles = _circles(_graph(top_level_only=True, types=False))
    assert not circles, "import cycle(s): " + "; ".join(" -> ".join(c) for c in circles)

"""The ground station's imports run one way (issue 10): read from the source with ``ast``.

``live -> flight, control, mission, link``; ``flight -> control, mission, link``;
``mission -> control``; ``control`` imports neither; only the plants of the in-memory flight, the
offline flight and the demo (which run the simulator) import ``vehicle_sim``; no cycle among the
modules' top-level imports.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "gcs_swarm"

#: may import vehicle_sim: they run the simulator
SIMULATOR_USERS = {"gcs_swarm.offline", "gcs_swarm.live.demo", "gcs_swarm.flight.plants"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, *, top_level_only: bool) -> set[str]:
    """Absolute names of the modules ``path`` imports (``TYPE_CHECKING`` blocks left out)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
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


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_control_imports_neither_mission_nor_the_io_layers():
    for name, path in _modules().items():
        if not _within(name, "gcs_swarm.control"):
            continue
        for imp in _imports(path, top_level_only=False):
            for other in ("mission", "live", "link", "mqtt", "flightlog", "offline", "cli"):
                assert not _within(imp, f"gcs_swarm.{other}"), f"{name} imports {imp}"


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


def test_only_the_offline_flight_and_the_demo_import_the_simulator():
    users = {name for name, path in _modules().items()
             if any(_within(imp, "vehicle_sim") for imp in _imports(path, top_level_only=False))}
    assert users <= SIMULATOR_USERS, sorted(users - SIMULATOR_USERS)


def test_no_import_cycle():
    mods = _modules()
    def with_parents(imp: str) -> set[str]:  # importing ``pkg.sub`` runs ``pkg/__init__`` first
        parts = imp.split(".")
        return {".".join(parts[:k]) for k in range(2, len(parts) + 1)}

    graph = {name: {i for imp in _imports(path, top_level_only=True) for i in with_parents(imp)
                    if i in mods and not _within(name, i)}  # a module's own packages are already running
             for name, path in mods.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt):], nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                walk(nxt)
        stack.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            walk(name)

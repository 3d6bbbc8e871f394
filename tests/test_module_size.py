"""No module of ``gcs_swarm`` or ``vehicle_sim`` over 600 lines (issue 21; CONTRIBUTING.md:
past ~400 a module holds more than one job, and a reason at its top does not change that)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMIT = 600

#: Modules still to be split, each with who splits it; delete the entry when it is done (the
#: test fails on an entry that is within the limit).
KNOWN_OVERSIZE: set[str] = set()


def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def test_no_module_over_600_lines():
    sizes = {p.relative_to(ROOT).as_posix(): _lines(p)
             for pkg in ("gcs_swarm", "vehicle_sim") for p in sorted((ROOT / pkg).rglob("*.py"))}
    over = {name: n for name, n in sizes.items() if n > LIMIT and name not in KNOWN_OVERSIZE}
    assert not over, f"over {LIMIT} lines, split by what happens: {over}"
    done = sorted(name for name in KNOWN_OVERSIZE if sizes.get(name, 0) <= LIMIT)
    assert not done, f"within {LIMIT} lines now, delete from KNOWN_OVERSIZE: {done}"

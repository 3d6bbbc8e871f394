"""Every ``gcs-swarm`` / ``vehicle-sim`` command line in the Markdown files parses with the real
argument parsers (issue 21: README's ``simulate ... --latency 0.1`` did not run).

Two kinds of line are read, and held to what each promises:

* a line of a ``sh`` block that starts with the command is an example to type: it must parse
  as it stands (shell comments dropped; ``cmd1 ; cmd2`` and ``&&`` are two lines);
* inline code that starts with the command is a synopsis in prose: it may use ``[optional]``
  parts (left out), ``a|b`` alternatives (each must parse), ``...`` for what it leaves out,
  METAVARS for values, name an option without its value, and leave out required arguments
  (filled in with a value of their kind); but every subcommand, option and value it does show
  must be real.

A mention of the bare program name (no argument) is not a command line.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import re
import shlex
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from gcs_swarm.cli import build_parser as gcs_parser
from vehicle_sim.cli import build_parser as sim_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "missions" / "README.md",
        ROOT / "benchmarks" / "README.md", ROOT / "CONTRIBUTING.md"]
PARSERS: dict[str, Callable[[], argparse.ArgumentParser]] = {"gcs-swarm": gcs_parser, "vehicle-sim": sim_parser}
_COMMAND = re.compile(r"^(?:\.venv/bin/)?(gcs-swarm|vehicle-sim)(?=\s|$)")
_SHELL_FENCES = {"sh", "bash", "shell", "console"}
_METAVAR = re.compile(r"^[A-Z][A-Z0-9_]*(?:[:,@][A-Z0-9_]+)*$")  # MISSION, DIR, N, HOST:PORT


def command_lines(path: Path) -> Iterator[tuple[int, str, bool]]:
    """(line number, command line, is a synopsis) for every command line of ``path``."""
    fence: str | None = None
    lines = path.read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines, 1):
        text = line.strip()
        if text.startswith("```"):
            fence = text[3:].strip() if fence is None else None
            continue
        if fence is not None:
            if fence in _SHELL_FENCES:
                for part in re.split(r"\s(?:;|&&)\s", text):
                    if _COMMAND.match(part.strip()):
                        yield n, part.strip(), False
            continue
        for code in re.findall(r"`([^`]+)`", line):
            if _COMMAND.match(code.strip()):
                yield n, code.strip(), True


def _subparser(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    """The (sub)parser that ``argv``'s subcommand words lead to."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for word in argv:
                if word in action.choices:
                    return _subparser(action.choices[word], argv[argv.index(word) + 1:])
    return parser


def _sample(action: argparse.Action) -> str | None:
    """A value ``action`` takes: its first choice, else the first of a few that its type
    accepts (None: none of them, the option's own kind of value)."""
    if action.choices:
        return str(next(iter(action.choices)))
    for value in ("1", "0.5", "127.0.0.1:14550", "udp://127.0.0.1:14540", "missions/quick_demo.yaml"):
        if action.type is None:
            return value if action.option_strings else "missions/quick_demo.yaml"
        try:
            action.type(value)  # type: ignore[operator]
        except (ValueError, TypeError, argparse.ArgumentTypeError):
            continue
        return value
    return None


def _action(parser: argparse.ArgumentParser, name: str) -> argparse.Action | None:
    for action in parser._actions:
        if name in action.option_strings or name in (action.dest, action.metavar):
            return action
    return None  # not an argument of this parser: the parser will say so


def _error(prog: str, argv: list[str]) -> str | None:
    """What the real parser says about ``argv`` (None: it parses)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            PARSERS[prog]().parse_args(argv)
        except SystemExit as exc:
            if exc.code:
                return err.getvalue().strip().splitlines()[-1]
    return None


def _synopsis_forms(tokens: list[str], parser: argparse.ArgumentParser) -> Iterator[list[str]]:
    """The command lines a synopsis stands for: optional ``[...]`` parts left out, each
    alternative of ``a|b``, ``...`` left out (or, as an option's value, a value of its kind),
    a METAVAR as an option's value made a value of its kind."""
    kept: list[str] = []
    depth = 0
    for tok in tokens:
        if depth or tok.startswith("["):
            depth += tok.count("[") - tok.count("]")
            continue
        kept.append(tok)
    choices = [tok.split("|") if "|" in tok and not tok.startswith("-") else [tok] for tok in kept]
    for form in itertools.product(*choices):
        out: list[str] = []
        for tok in form:
            option = out[-1] if out and out[-1].startswith("-") else None
            if tok == "..." or _METAVAR.match(tok):
                action = None if option is None else _action(_subparser(parser, out), option)
                if action is not None and action.nargs != 0:
                    value = _sample(action)
                    if value is None:
                        out.pop()  # a real option whose values none of the samples are: it is shown
                    else:
                        out.append(value)
                elif tok != "...":
                    out.append(tok)  # an operand (MISSION, DIR): any string parses
                continue
            out.append(tok)
        yield out


def parse_problem(line: str, *, synopsis: bool) -> str | None:
    """Why ``line`` does not parse with its program's real parser (None: it does)."""
    tokens = shlex.split(line, comments=True)
    prog = _COMMAND.match(tokens[0]).group(1)  # type: ignore[union-attr]
    argv = tokens[1:]
    if not synopsis:
        return _error(prog, argv)
    for form in _synopsis_forms(argv, PARSERS[prog]()):
        for _ in range(8):  # required arguments it leaves out, filled in one error at a time
            err = _error(prog, form)
            bare = err and re.search(r"argument (\S+?)(?:/\S+)?: expected (?:one|at least one) argument", err)
            if bare and bare.group(1) in form:  # an option named without its value: it is real
                i = len(form) - 1 - form[::-1].index(bare.group(1))
                form = form[:i] + form[i + 1:]
                continue
            missing = err and re.search(r"the following arguments are required: (.*)$|"
                                        r"one of the arguments (\S+)", err)
            if not missing:
                break
            sub = _subparser(PARSERS[prog](), form)
            for name in (missing.group(1) or missing.group(2)).split(", "):
                action = _action(sub, name.split("/")[0])
                assert action is not None, f"{sub.prog}: the parser requires {name!r}, which it does not have"
                value = _sample(action) if action.nargs != 0 else None
                assert action.nargs == 0 or value is not None, f"{sub.prog}: no sample value for {name!r}"
                form = form + ([action.option_strings[0]] if action.option_strings else []) + (
                    [value] if value is not None else [])
        if err:
            return f"{' '.join(form)!r}: {err}"
    return None


CASES = [(path, n, line, synopsis) for path in DOCS if path.exists()
         for n, line, synopsis in command_lines(path) if len(shlex.split(line, comments=True)) > 1]


@pytest.mark.parametrize(("path", "n", "line", "synopsis"), CASES,
                         ids=[f"{p.relative_to(ROOT)}:{n}" for p, n, _, _ in CASES])
def test_every_documented_command_line_parses(path: Path, n: int, line: str, synopsis: bool) -> None:
    problem = parse_problem(line, synopsis=synopsis)
    assert problem is None, f"{path.relative_to(ROOT)}:{n}: {line}\n  {problem}"


def test_the_docs_have_command_lines_of_both_programs_and_both_kinds() -> None:
    progs = {(_COMMAND.match(line).group(1), synopsis) for _, _, line, synopsis in CASES}  # type: ignore[union-attr]
    assert progs == {(p, s) for p in PARSERS for s in (False, True)}, progs


@pytest.mark.parametrize(("line", "synopsis", "why"), [
    ("gcs-swarm simulate missions/seven_real.yaml --log logs/s7 --no-such-option 0.1", False, "unrecognized arguments"),
    ("gcs-swarm simulate missions/seven_real.yaml", False, "required"),
    ("gcs-swarm simulate --setpoints ... --no-such-option", True, "unrecognized arguments"),
    ("gcs-swarm fly|simulat ...", True, "invalid choice"),
    ("vehicle-sim --count N --autopilot apm", True, "invalid choice"),
    ("vehicle-sim --count N", False, "--count"),  # an example to type has values, not METAVARS
    ("vehicle-sim --count", False, "expected one argument"),
    ("vehicle-sim --no-such-option", True, "unrecognized arguments"),
])
def test_a_stale_line_is_named_with_what_the_parser_says(line: str, synopsis: bool, why: str) -> None:
    problem = parse_problem(line, synopsis=synopsis)
    assert problem is not None and why in problem, problem


def test_a_synopsis_and_a_shell_line_are_read_as_they_are_meant(tmp_path: Path) -> None:
    assert parse_problem("gcs-swarm fly MISSION --connect ... --resume LOGDIR [--then continue|home]",
                         synopsis=True) is None
    assert parse_problem("vehicle-sim --count", synopsis=True) is None  # the option, named in prose
    doc = tmp_path / "doc.md"
    doc.write_text("Run `gcs-swarm plot DIR` or `vehicle-sim`.\n\n```sh\n"
                   "gcs-swarm check m.yaml && vehicle-sim --count 2   # two\nls\n```\n\n```yaml\n"
                   "gcs-swarm: not a command\n```\n", encoding="utf-8")
    assert list(command_lines(doc)) == [(1, "gcs-swarm plot DIR", True), (1, "vehicle-sim", True),
                                        (4, "gcs-swarm check m.yaml", False),
                                        (4, "vehicle-sim --count 2   # two", False)]


def _sim_base_ports() -> set[int]:
    """Where a documented vehicle-sim fleet starts: the parser's default --base-port and every
    --base-port a documented vehicle-sim line gives."""
    default = next(a.default for a in sim_parser()._actions if "--base-port" in a.option_strings)
    bases = {int(default)}
    for _, _, line, _ in CASES:
        tokens = shlex.split(line, comments=True)
        if tokens[0].endswith("vehicle-sim") and "--base-port" in tokens:
            bases.add(int(tokens[tokens.index("--base-port") + 1]))
    return bases


def test_every_documented_port_range_starts_where_a_simulated_fleet_binds() -> None:
    """Issue 25: README and docs/signing.md said udp://127.0.0.1:14561-14570 for vehicle-sim's
    14560-14569, so the commands as documented found 9 of 10 vehicles."""
    bases = _sim_base_ports()
    wrong = []
    for path in DOCS:
        for n, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for lo, hi in re.findall(r"udp://127\.0\.0\.1:(\d+)-(\d+)", text):
                if int(lo) not in bases:
                    wrong.append(f"{path.relative_to(ROOT)}:{n}: {lo}-{hi} (vehicle-sim binds from {sorted(bases)})")
    assert not wrong, "\n".join(wrong)


def test_every_documented_scripts_demo_line_is_a_demo_that_parses() -> None:
    """``scripts/demo ARGS`` runs ``gcs-swarm demo missions/quick_demo.yaml ARGS`` (issue 25: the
    README's first lines now say how to shorten it, ``--speedup``): those arguments parse."""
    demo = (ROOT / "scripts" / "demo").read_text(encoding="utf-8")
    assert 'gcs-swarm" demo missions/quick_demo.yaml "$@"' in demo, "scripts/demo no longer passes its arguments on"
    seen = 0
    for path in DOCS:
        for n, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for line in re.findall(r"(?:^|`)(scripts/demo(?: [^`#]*)?)", text.strip()):
                seen += 1
                argv = ["demo", "missions/quick_demo.yaml", *shlex.split(line, comments=True)[1:]]
                problem = _error("gcs-swarm", argv)
                assert problem is None, f"{path.relative_to(ROOT)}:{n}: {line}\n  {problem}"
    assert seen >= 2

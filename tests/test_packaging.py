"""The install a new user runs first (scripts/demo, scripts/test: pip install -e .[dev]) prints
no deprecation of ours (issue 25: setuptools said "`project.license` as a TOML table is
deprecated" twice, and will refuse it from 2027-02-18)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_the_license_is_an_spdx_expression_and_the_build_needs_a_setuptools_that_reads_it():
    data = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))
    license_ = data["project"]["license"]
    assert isinstance(license_, str) and re.fullmatch(r"[A-Za-z0-9.\-+ ()]+", license_), (
        f"pyproject.toml: project.license = {license_!r}: give an SPDX expression (\"MIT\"), not a table")
    need = next(r for r in data["build-system"]["requires"] if r.startswith("setuptools"))
    major = int(re.search(r">=\s*(\d+)", need).group(1))  # type: ignore[union-attr]
    assert major >= 77, f"pyproject.toml: build-system.requires {need!r}: SPDX licenses need setuptools>=77"
    assert not any(c.startswith("License ::") for c in data["project"].get("classifiers", [])), \
        "a License classifier beside an SPDX license is refused by setuptools>=77"

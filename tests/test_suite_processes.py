"""The suite's split over processes (conftest.py): a test file that uses the session's quick study or
starts a local Ray shares a process with the others that do, so the study runs once and no two Rays
start side by side. A new such file that is not listed would silently run the study a second time."""
from __future__ import annotations

import re
from pathlib import Path

from conftest import SHARED_PROCESS, shared_process

TESTS = Path(__file__).resolve().parent
RAY = re.compile(r"\bray_cluster\b|\binit_local_ray\b|\bimport ray\b|\"--engine\", \"ray\"|engine=\"ray\"")


def _files(pattern: re.Pattern) -> set[str]:
    return {p.name for p in TESTS.glob("test_*.py") if p.name != Path(__file__).name and pattern.search(p.read_text())}


def test_every_file_of_the_quick_study_shares_its_process():
    users = _files(re.compile(r"\bquick_study\b"))
    assert users, "no test file uses the quick study: the grouping is stale"
    assert {shared_process(f"tests/{f}::t") for f in users} == {"quick-study"}, sorted(users)


def test_every_file_that_starts_a_ray_shares_one_process():
    users = _files(RAY)
    assert users, "no test file starts a Ray: the grouping is stale"
    assert {shared_process(f"tests/{f}::t") for f in users} == {"ray"}, sorted(users)


def test_other_files_are_their_own_unit_and_every_listed_file_exists():
    assert shared_process("tests/test_io.py::test_x[1]") == "test_io.py"
    assert shared_process("tests/test_engine.py::TestPool::test_y") == "ray"
    assert all((TESTS / name).is_file() for name in SHARED_PROCESS)

"""The suite's own scheduling (tests/conftest.py): on a slow host the real-time tests
that judge no timing leave the timing tests' group, and the processes they start stay
at normal priority; on a quick host the groups are by module, as before."""

from __future__ import annotations

import os

import pytest

from tests import conftest


class _Item:
    def __init__(self, nodeid: str, *marks: str) -> None:
        self.nodeid = nodeid
        self.keywords = dict.fromkeys(marks, True)
        self.stash = pytest.Stash()
        self.groups: list[str] = []

    def add_marker(self, mark) -> None:  # noqa: ANN001
        if mark.name == "xdist_group":
            self.groups.append(mark.args[0])


class _Config:
    class option:  # noqa: N801
        markexpr = ""

    @staticmethod
    def getoption(name: str) -> bool:
        return True  # --slow and --soak: nothing is skipped


def _groups(monkeypatch: pytest.MonkeyPatch, rt_groups: str) -> list[list[str]]:
    monkeypatch.setenv("HIL_RT_GROUPS", rt_groups)
    items = [_Item("tests/test_master.py::a", "realtime"),
             _Item("tests/test_master.py::b", "realtime", "untimed"),
             _Item("tests/test_conform_master.py::c", "realtime"),
             _Item("tests/test_sim.py::d")]
    conftest.pytest_collection_modifyitems(_Config(), items)  # type: ignore[arg-type]
    return [i.groups for i in items]


def test_a_slow_host_groups_timing_and_untimed_real_time_tests_apart(monkeypatch):
    assert _groups(monkeypatch, "1") == [["realtime-a"], ["realtime-b"], ["realtime-a"], []]
    # a quick host: two groups by module (REALTIME_B), untimed or not
    assert _groups(monkeypatch, "2") == [["realtime-a"], ["realtime-a"], ["realtime-b"], []]


def test_an_untimed_test_on_a_slow_host_starts_its_processes_at_normal_priority(monkeypatch):
    monkeypatch.delenv("HIL_NO_RT", raising=False)
    monkeypatch.setenv("HIL_RT_GROUPS", "1")
    untimed, timed = _Item("x::u", "realtime", "untimed"), _Item("x::t", "realtime")
    conftest.pytest_runtest_setup(untimed)  # type: ignore[arg-type]
    assert os.environ.get("HIL_NO_RT") == "1"
    conftest.pytest_runtest_teardown(untimed)  # type: ignore[arg-type]
    assert "HIL_NO_RT" not in os.environ
    conftest.pytest_runtest_setup(timed)  # type: ignore[arg-type]
    assert "HIL_NO_RT" not in os.environ
    # one the user set stays as it was
    monkeypatch.setenv("HIL_NO_RT", "yes")
    conftest.pytest_runtest_setup(untimed)  # type: ignore[arg-type]
    conftest.pytest_runtest_teardown(untimed)  # type: ignore[arg-type]
    assert os.environ["HIL_NO_RT"] == "yes"
    # a quick host: nothing set
    monkeypatch.delenv("HIL_NO_RT")
    monkeypatch.setenv("HIL_RT_GROUPS", "2")
    conftest.pytest_runtest_setup(untimed)  # type: ignore[arg-type]
    assert "HIL_NO_RT" not in os.environ

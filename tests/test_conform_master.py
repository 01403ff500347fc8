"""hil conform --master: our master passes every clause; masters broken on purpose
(tests/broken_master.py) each fail exactly their clauses; a master that never connects,
or dies at once, gets one clear line per clause and no stall; usage errors exit 2."""

from __future__ import annotations

import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from tests.broken_master import EXPECTED
from tools.conform.master import CLAUSES
from tools.harness.masterproc import our_master_cmd

from .processes import ROOT

ALL = {c.id for c in CLAUSES}
BROKEN = f"{sys.executable} {ROOT / 'tests' / 'broken_master.py'}"
GOAL = ("--goal", "1,0.3")


def conform(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", "conform", "--master", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def outcome_lines(out: str) -> dict[str, str]:
    """clause id -> PASS/FAIL/SKIP, from the report's lines."""
    res = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) > 1 and parts[0] in ("PASS", "FAIL", "SKIP"):
            res[parts[1]] = parts[0]
    return res


def failed_of(cmd: str, expect: set[str]) -> tuple[set[str], str]:
    """The suite against ``cmd``; once more if the failures were not ``expect`` (the
    period is measured on a noisy shared host)."""
    for _attempt in range(2):
        p = conform("--master-cmd", cmd)
        res = outcome_lines(p.stdout)
        assert set(res) == ALL, p.stdout + p.stderr
        failed = {k for k, v in res.items() if v == "FAIL"}
        if failed == expect:
            break
    return failed, p.stdout


@pytest.mark.realtime
def test_our_master_passes_every_clause_with_junit(tmp_path):
    junit = tmp_path / "m.xml"
    for _attempt in range(2):
        p = conform("--master-cmd", our_master_cmd(*GOAL), "--junit", str(junit))
        if p.returncode == 0:
            break
    assert p.returncode == 0, p.stdout + p.stderr
    res = outcome_lines(p.stdout)
    assert res == {c: "PASS" for c in ALL}
    assert {"ICD4.period", "ICD4.concurrency"} <= set(res)
    assert all(c.split(".")[0] in ("ICD1", "ICD2", "ICD3", "ICD4") for c in res)
    root = ET.parse(junit).getroot()
    names = [tc.get("name") for tc in root.iter("testcase")]
    assert sorted(names) == sorted(ALL) and root.get("failures") == "0"
    assert f"{len(ALL)} passed, 0 failed" in p.stdout


#: the broken master the default suite runs (about 19 s each): the period; the other four
#: are soak tests (``--soak``), to keep the default suite well under 10 minutes on CI's
#: two cores (542 s in session 7 with two of them)
IN_DEFAULT = {"sequential"}


@pytest.mark.realtime
@pytest.mark.parametrize("defect", [
    d if d in IN_DEFAULT else pytest.param(d, marks=pytest.mark.soak) for d in sorted(EXPECTED)])
def test_a_broken_master_fails_exactly_its_clauses(defect):
    cmd = f"{BROKEN} {defect} --com1 {{com1}} --com2 {{com2}} {' '.join(GOAL)}"
    failed, out = failed_of(cmd, EXPECTED[defect])
    assert failed == EXPECTED[defect], out


@pytest.mark.untimed
@pytest.mark.realtime
def test_a_master_that_never_connects_gets_one_line_per_clause_quickly():
    t0 = time.monotonic()
    p = conform("--master-cmd", "sh -c 'sleep 30' {com1} {com2}", "--connect-s", "2")
    took = time.monotonic() - t0
    assert p.returncode == 1, p.stdout + p.stderr
    assert took < 20
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("FAIL")]
    assert len(lines) == len(ALL)
    assert all("not one byte on COM1 or COM2 in 2 s" in ln for ln in lines), lines


@pytest.mark.untimed
@pytest.mark.realtime
def test_a_master_that_dies_at_once_is_named_with_its_words():
    p = conform("--master-cmd", "sh -c 'echo cannot open the ports >&2; exit 3' {com1} {com2}")
    assert p.returncode == 1
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("FAIL")]
    assert len(lines) == len(ALL)
    assert all("exited (status 3) without a byte" in ln and "cannot open the ports" in ln
               for ln in lines), lines


@pytest.mark.parametrize("args,words", [
    (("--master-cmd", "hil master --goal 1,0"), "{com1} and {com2}"),
    (("--master-cmd", "no-such-master-here {com1} {com2}"), "cannot start the master"),
    (("--board1-port", "/dev/null"), "both --board1-port and --board2-port"),
    (("--com1", "/dev/null", "--com2", "/dev/null"), "plays the boards itself"),
])
def test_usage_errors_exit_2_with_one_line(args, words):
    p = conform(*args, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert words in p.stderr and "Traceback" not in p.stderr


def test_the_master_options_need_master():
    p = subprocess.run([sys.executable, "-m", "tools.cli", "conform", "--master-cmd",
                        "x {com1} {com2}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "go with --master" in p.stderr


def test_clause_ids_follow_the_board_suites_form():
    from tools.conform.serial import CLAUSES as BOARD
    for c in CLAUSES:
        section, _, name = c.id.partition(".")
        assert section in ("ICD1", "ICD2", "ICD3", "ICD4") and name
        assert name == name.lower() and " " not in name
    assert not ALL & {c.id for c in BOARD}, "a master clause reuses a board clause's id"


def test_our_master_answers_wdt_with_one_stop_frame_then_drives():
    """The WDT reaction in virtual time, through the same scripted fault as the suite's."""
    from sim import load_scenario
    from tools.harness.closedloop import run_virtual
    from tools.harness.schedule import fault
    from tools.harness.traffic import drives, is_stop

    sc = load_scenario("default").replace(**{"scenario.duration_s": 5.0})
    run = run_virtual(sc, plan=[fault("com1", at=3.0, flags="wdt")])
    t = next(e["t"] for e in run.faults if e["fault"] == "flags")
    after = run.com1.commands(t)
    assert drives(run.com1.commands(t - 0.1, t)[-1].command)
    assert is_stop(after[0].command), [a.describe(t) for a in after[:3]]
    assert all(drives(a.command) for a in after[1:10]), [a.describe(t) for a in after[:10]]


@pytest.mark.realtime
def test_boards_on_real_ports_certify_a_master_on_the_far_end():
    """--board1-port/--board2-port over two null-modem cables (pty pairs joined by a
    thread): the master opens the far ends, as a PC104 across real serial lines would;
    a board that dies there goes quiet, and the master gives up on its own."""
    from .nullmodem import NullModem
    with NullModem() as c1, NullModem() as c2:
        cmd = our_master_cmd(*GOAL).replace("{com1}", c1.ends[1]).replace("{com2}", c2.ends[1])
        for _attempt in range(2):
            p = conform("--board1-port", c1.ends[0], "--board2-port", c2.ends[0],
                        "--master-cmd", cmd)
            if p.returncode == 0:
                break
    assert p.returncode == 0, p.stdout + p.stderr
    res = outcome_lines(p.stdout)
    # a real line carries no setting to read: that one clause is skipped, with the reason
    assert res == {c: "SKIP" if c == "ICD1.line-settings" else "PASS" for c in ALL}
    dies = next(ln for ln in p.stdout.splitlines() if "ICD4.board-dies" in ln)
    assert "giving up" in dies and "within 10 s" in dies


@pytest.mark.untimed
@pytest.mark.realtime
@pytest.mark.parametrize("baud", [19200, 9600])
def test_a_master_at_the_wrong_baud_rate_fails_the_line_settings_clause(baud):
    """Judged as the master connects: the session ends there (a few seconds, not the
    main session's twenty), and the right rate passes."""
    t = time.monotonic()
    p = conform("--only", "ICD1", "--master-cmd", our_master_cmd(*GOAL, "--baud", str(baud)))
    took = time.monotonic() - t
    assert p.returncode == (1 if baud != 9600 else 0), p.stdout + p.stderr
    line = next(ln for ln in p.stdout.splitlines() if "ICD1.line-settings" in ln)
    assert line.startswith("FAIL" if baud != 9600 else "PASS")
    assert f"COM1 at {baud} baud, COM2 at {baud} baud" in line
    assert took < 20, took  # the main session's script alone is 20 s, after its start

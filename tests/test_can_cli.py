"""The CAN platform from the command line: hil run --can, and rig and master in separate
processes over python-can-remote on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys

import can
import pytest

from .processes import ROOT, hil

pytestmark = pytest.mark.realtime


@pytest.mark.untimed
def test_run_can_summary_keys_and_bus_log(tmp_path):
    p = hil("run", "--can", "--json", "--time-limit", "4", "--out", str(tmp_path / "r"))
    assert p.returncode == 3, p.stderr  # 4 s is not enough to reach (0.5, 9) m
    s = json.loads(p.stdout)
    for key in ("goal_reached", "collisions", "time_s", "path_length_m",
                "final_error_odometry_m", "final_error_ekf_m", "exchange_ms_p50",
                "exchange_ms_p99", "missed_periods", "wrong_dlc", "unknown_id", "timeouts",
                "run_dir"):
        assert key in s
    assert s["reason"] == "time limit" and s["collisions"] == 0 and s["path_length_m"] > 0.3
    frames = list(can.LogReader(str(tmp_path / "r" / "bus.log")))
    assert len({m.arbitration_id for m in frames} & {0x101, 0x181, 0x201, 0x301, 0x701}) == 5
    assert (tmp_path / "r" / "trajectory.png").stat().st_size > 1000


def test_rig_and_master_in_separate_processes_over_remote():
    rig = subprocess.Popen([sys.executable, "-m", "tools.cli", "rig", "--can", "--remote",
                            "54733", "--scenario", "adaptive-obstacles"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(rig.stdout.readline())
        assert info["can"]["channel"] == "ws://127.0.0.1:54733/"  # loopback only
        p = hil("master", "--can", "--interface", "remote", "--channel",
                info["can"]["channel"], "--goal", "0.5,9", "--time-limit", "2", "--json")
        r = json.loads(p.stdout)
        assert p.returncode == 3 and r["commands"] > 80 and r["lost_nodes"] == []
    finally:
        rig.terminate()
        assert rig.wait(10) == 0
        rig.stdout.close()
        rig.stderr.close()


def test_can_usage_errors():
    p = hil("run", "--can", "--can-log", "/tmp/bus.txt")
    assert p.returncode == 2 and ".log (candump)" in p.stderr
    p = hil("master", "--can", "--interface", "nonesuch", "--goal", "1,1")
    assert p.returncode == 2 and "cannot open CAN nonesuch" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1

"""The run folder's summary, however the run ended: every key always there."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

from tools.harness.runfolder import summarise, summary_text


def _result(**kw):  # noqa: ANN003, ANN202 - a MasterResult's fields the summary reads
    stats = {"frames": 3, "checksum_errors": 0, "timeouts": 21, "stale": 0, "implausible": 0}
    base = dict(goal_reached=False, reason="error: no reply", cycles=0, time_s=0.4,
                missed_periods=0, skipped_periods=0, odometry=(math.nan,) * 3,
                ekf=(math.nan,) * 3, t_end=5.0, com1=stats, com2=stats,
                ekf_gated={"position": 0, "heading": 0, "reopened": 0}, sensors={},
                max_odometry_step_m=0.0, stop_sent=True)
    base.update(kw)
    return SimpleNamespace(**base)


def test_a_run_that_never_started_still_has_every_key(tmp_path):
    full, _ = summarise(tmp_path, "default", (3.0, 1.0), _result(), "boom")
    none, tracks = summarise(tmp_path, "default", (3.0, 1.0), None, "the rig did not start")
    assert set(none) == set(full)
    assert none["reason"] == "error: the rig did not start" and not none["goal_reached"]
    assert none["final_error_ekf_m"] is None and none["gated"]["position"] == 0
    assert not tracks.truth and not tracks.odometry
    json.dumps(none, allow_nan=False)  # valid JSON: no NaN
    assert "EKF -" in "\n".join(summary_text(none))


def test_a_master_that_failed_before_its_ekf_started(tmp_path):
    (tmp_path / "telemetry.csv").write_text("t_monotonic,k\n")
    (tmp_path / "truth.csv").write_text("t_monotonic,x_m,y_m,theta_rad,event\n"
                                        "4.9,0.0,0.0,0.0,\n5.0,0.0,0.0,0.0,\n6.0,0.0")
    s, tracks = summarise(tmp_path, "default", (3.0, 0.0), _result(), None)
    json.dumps(s, allow_nan=False)
    assert s["final_error_ekf_m"] is None and s["final_goal_distance_m"] == 3.0
    assert s["exchange_ms_p50"] is None and s["timeouts"] == 42
    assert len(tracks.truth) == 2  # the truncated last line is left out
    summary_text(s)


def test_the_cpu_line_says_each_process_share_where_it_was_measured(tmp_path):
    cpu = {"rig_pct": 29.5, "master_pct": 11.0, "over_s": 19.8}
    s, _ = summarise(tmp_path, "default", (3.0, 1.0), _result(), None, cpu=cpu)
    lines = summary_text(s)
    assert "CPU: rig 29.5 % of a core, master 11.0 % (this process), over the 19.8 s" \
        in "\n".join(lines)
    s, _ = summarise(tmp_path, "default", (3.0, 1.0), _result(), None)
    assert s["cpu"] is None and not any(line.startswith("CPU") for line in summary_text(s))

"""Avoidance that keeps what it saw (docs/controllers.md): the issue's own test from a
folder outside the repository, every shipped scenario clear, the bench's layouts and its
worst ones kept, and a collision that explains itself."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim import load_scenario, scenario_names
from tools.harness.builder import ScenarioBuilder
from tools.harness.closedloop import run_virtual

DATA = Path(__file__).with_name("data") / "avoidance"

HEAD_ON = '''
def test_virtual_head_on_box(hil_scenario, hil_virtual):
    hil_scenario.no_obstacles().goal(2.5, 0.0).box(1.2, -0.3, 1.4, 0.3)
    run = hil_virtual(hil_scenario)
    assert run.result.goal_reached, run.result.reason
    assert not run.collisions
'''


def test_a_user_s_head_on_box_passes_from_a_folder_of_their_own(tmp_path):
    (tmp_path / "test_box.py").write_text(HEAD_ON)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        str(tmp_path)], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "1 passed" in p.stdout


@pytest.mark.parametrize("name", [n for n in scenario_names()
                                  if load_scenario(n).data.get("goal")
                                  and load_scenario(n).data["obstacles"]])
def test_every_shipped_scenario_reaches_its_goal_without_a_contact(name):
    r = run_virtual(load_scenario(name))
    assert r.result.goal_reached, r.result.reason
    assert not r.collisions


@pytest.mark.parametrize("path", sorted(DATA.glob("*.toml")), ids=lambda p: p.stem)
def test_the_bench_s_worst_layouts_stay_clear(path):
    """Layouts hil bench avoidance drew and found hardest, kept as they were written."""
    r = run_virtual(load_scenario(str(path)))
    assert r.result.goal_reached, r.result.reason
    assert not r.collisions


@pytest.mark.parametrize("path", sorted((DATA / "touched").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_the_one_bench_layout_of_a_thousand_that_touched(path):
    """The one layout in the bench's 1,000 (seed 1) where the body touched: a side it
    passed the camera never saw and the box completion did not reach.  Kept for what
    does hold there: the goal reached, the touch brief, nothing pushed in, and the
    contact explained."""
    r = run_virtual(load_scenario(str(path)))
    assert r.result.goal_reached, r.result.reason
    assert len(r.collisions) <= 1
    for c in r.collisions:
        assert c.push_m <= 1e-9 and c.end_s is not None and c.end_s - c.t_s < 1.0
        assert "in the second before" in c.note


def test_the_paper_s_readings_stay_selectable_and_the_tangent_one_hits_the_box():
    """``tangent`` and ``literal`` still run; on the user's box the tangent reading clips
    its corner (what the memory fixes), and the contact says what the master saw."""
    sc = ScenarioBuilder("default").no_obstacles().goal(2.5, 0.0).box(
        1.2, -0.3, 1.4, 0.3, "box").build()
    tangent = run_virtual(sc, avoidance="tangent")
    assert tangent.collisions and tangent.collisions[0].obstacle == "box"
    note = tangent.collisions[0].note
    assert "in the second before" in note and "steered" in note
    assert "contact with box" in repr(tangent.collisions[0])
    literal = run_virtual(sc.replace(**{"scenario.duration_s": 10.0}), avoidance="literal")
    assert literal.result.cycles > 100


def test_the_layout_bench_draws_the_same_layouts_and_keeps_its_gaps():
    from tools.bench.avoidance import _extent, layouts
    a, b = layouts("three", 20, 7), layouts("three", 20, 7)
    assert a == b and layouts("three", 20, 8) != a
    import numpy as np
    for obs in a:
        ext = [_extent(o) for o in obs]
        for i in range(3):
            for j in range(i + 1, 3):
                gap = float(np.hypot(*(ext[i][0] - ext[j][0]))) - ext[i][1] - ext[j][1]
                assert gap >= 0.8
    for obs in layouts("single", 50, 1):
        (o,) = obs
        c, _ = _extent(o)
        assert 1.0 <= c[0] <= 3.0 and abs(c[1]) <= 0.3


def test_hil_bench_avoidance_reports_rates_and_keeps_worst_layouts(tmp_path):
    from .processes import hil_here
    p = hil_here("bench", "avoidance", "--layouts", "2", "--kinds", "single",
                 "--controllers", "memory,tangent", "--workers", "1", "--worst", "1",
                 "--out", str(tmp_path / "b"), "--json")
    assert p.returncode == 0, p.stderr
    import json
    s = json.loads(p.stdout)
    assert set(s["by"]["single"]) == {"memory", "tangent"}
    m = s["by"]["single"]["memory"]
    assert m["runs"] == 2 and 0 <= m["collision_free"] <= 1 and m["worst"]
    assert Path(m["worst"][0]["file"]).exists()
    assert (tmp_path / "b" / "avoidance.png").exists()
    assert (tmp_path / "b" / "report.md").read_text().startswith("# Avoidance")
    bad = hil_here("bench", "avoidance", "--controllers", "nope", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "unknown controller 'nope'" in bad.stderr


@pytest.mark.realtime
@pytest.mark.untimed
def test_a_layout_over_ptys_ends_as_in_virtual_time(tmp_path):
    """Real time agrees: one of the bench's layouts, over ptys on the real clock, reaches
    its goal without a contact as in virtual time."""
    from tools.bench.avoidance import _toml, layouts
    from tools.experiments.runner import Case, run_case
    f = tmp_path / "layout.toml"
    f.write_text(_toml("layout", layouts("single", 1, 3)[0], 3).replace(
        "duration_s = 90.0", "duration_s = 40.0"))
    virt = run_case(Case("v", str(f), 3))
    real = run_case(Case("r", str(f), 3, real_time=True))
    assert virt["error"] == "" and real["error"] == ""
    assert (virt["goal_reached"], virt["collisions"]) == (real["goal_reached"],
                                                          real["collisions"]) == (True, 0)

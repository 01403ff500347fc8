"""Verdicts with three outcomes (issue 19, item 4), and every experiment's controls flip."""

from __future__ import annotations

import functools

import pytest

from tools.experiments.papers import EXPERIMENTS, judge_controls, main_results
from tools.experiments.runner import run_cases
from tools.experiments.verdict import (
    DIRECTION_ONLY,
    NOT_CHECKED,
    NOT_SUPPORTED,
    SUPPORTED,
    combined,
    every_run,
    exceeds,
    paired,
)

ODO = [1.0, 1.2, 0.9, 1.1, 1.05, 0.95, 1.15, 0.85, 1.0, 1.1]


def test_paired_has_three_outcomes_and_needs_the_direction_significant():
    half = [v * r for v, r in zip(ODO, (0.5, 0.55, 0.45, 0.6, 0.5, 0.52, 0.48, 0.57, 0.5, 0.53),
                                  strict=True)]
    assert paired("x", ODO, half, paper=0.54).outcome == SUPPORTED
    v = paired("x", ODO, half, paper=0.2)
    assert v.outcome == DIRECTION_ONLY and v.paper == 0.2 and v.figure == pytest.approx(
        sum(half) / sum(ODO))
    assert paired("x", ODO, [v * 1.1 for v in ODO], paper=0.54).outcome == NOT_SUPPORTED
    # one lucky mean is not a direction: mixed signs, p well above 0.05
    mixed = [v * r for v, r in zip(ODO, (0.5, 1.3, 0.7, 1.2, 0.9, 1.1, 0.6, 1.4, 1.0, 0.95),
                                   strict=True)]
    assert sum(mixed) < sum(ODO) and paired("x", ODO, mixed).outcome == NOT_SUPPORTED
    # four pairs can never reach p < 0.05 one-sided (1/16): not a direction, however clear
    assert paired("x", ODO[:4], [v / 2 for v in ODO[:4]]).outcome == NOT_SUPPORTED
    assert paired("x", ODO[:5], [v / 2 for v in ODO[:5]]).outcome == SUPPORTED
    assert paired("x", [1.0], [0.5]).outcome == NOT_CHECKED
    # higher is better, as a difference
    assert paired("x", ODO, [v + 1 for v in ODO], lower_is_better=False,
                  as_ratio=False).figure == pytest.approx(1.0)


def test_thresholds_every_run_and_the_weakest_outcome():
    assert exceeds("x", [0.1, 0.2, 0.3, 0.15, 0.4], 0.05).outcome == SUPPORTED
    assert exceeds("x", [0.01, 0.02, 0.3, 0.01, 0.04], 0.05).outcome == NOT_SUPPORTED
    assert every_run("x", [True, True]).outcome == SUPPORTED
    assert every_run("x", [True, False]).figure == 0.5
    assert every_run("x", []).outcome == NOT_CHECKED
    a, b, c = (paired("x", ODO, [v / 2 for v in ODO], paper=0.5),
               paired("x", ODO, [v / 2 for v in ODO], paper=0.1),
               paired("x", ODO, ODO))
    assert combined([a]) == SUPPORTED and combined([a, b]) == DIRECTION_ONLY
    assert combined([a, b, c]) == NOT_SUPPORTED and combined([]) == NOT_CHECKED


@functools.cache
def _runs(name: str) -> tuple[list, list]:
    """Five seeds (the least the direction's test can use): the experiment's cases and
    its controls' (shared by the tests below)."""
    exp = EXPERIMENTS[name]
    cases = exp.all_cases(list(range(7301, 7306)), False)
    if name == "it2-vs-t1":  # the free run alone, footprint 0.2: the sweep adds 25 s here
        cases = [c for c in cases if c.group.endswith("it2-free")
                 and c.label.rsplit("/ ", 1)[1] in ("it2-t1", "it2-it2")]
    results = run_cases(cases, workers=2)
    assert all(r["error"] == "" for r in results), [r["error"] for r in results]
    return results, judge_controls(exp, results)


@pytest.mark.parametrize("name", [
    n if n != "it2-vs-t1" else pytest.param(n, marks=pytest.mark.soak)  # 15 s, a trivial control
    for n in sorted(EXPERIMENTS)])
def test_every_experiment_has_a_control_and_it_flips_the_verdict(name):
    """Each control comes out as it must, and changes the outcome of at least one of the
    experiment's claims: a verdict is a measurement that could have gone the other way."""
    exp = EXPERIMENTS[name]
    assert exp.controls
    results, ctl = _runs(name)
    assert len(ctl) == len(exp.controls)
    main = {v.claim: v.outcome for v in exp.judge(main_results(results))}
    for c in ctl:
        assert c.ok, c.line()
    flipped = {v.claim for c in ctl for v in c.verdicts if v.outcome != main[v.claim]}
    if name != "adaptive-line":
        assert flipped, (main, [c.line() for c in ctl])
        return
    # The one experiment no control flips, for a reason the report states: delta never
    # reaches the master's own z (the encoders count rotation; the paper's f-term vanishes
    # along the line), and 5 cm of z is half a millimetre of distance, which even a
    # perfect robot's discrete-time tracking exceeds.  Should that change, this fails.
    assert not flipped
    perfect = next(c for c in ctl if c.control.name == "perfect-robot")
    z_claim = next(v for v in perfect.verdicts if "in z" in v.claim)
    assert z_claim.outcome == SUPPORTED and z_claim.band[0] > 0.05


def test_table5_as_built_is_judged_and_its_controls_go_both_ways():
    """The headline: with the position sensor as built (2 % scale error, a 14 in/s tracking
    limit, turned by a compass with a degree of residual) the EKF does not halve odometry's
    X error; with ideal sensors it does; without the position sensor it cannot."""
    exp = EXPERIMENTS["choomuang-table5"]
    results, ctl = _runs("choomuang-table5")
    by = {c.control.name: c for c in ctl}
    assert by["no-position"].outcome == NOT_SUPPORTED
    assert by["no-position"].verdicts[0].figure > 1.1
    # ideal sensors: the direction holds, and the EKF does better than the paper's 0.54
    assert by["ideal-sensors"].outcome in (SUPPORTED, DIRECTION_ONLY)
    assert by["ideal-sensors"].verdicts[0].figure < 0.5
    (v,) = exp.judge(main_results(results))
    # 0.94 over 30 seeds (1.00 with the tuned R of session 7)
    assert v.outcome == NOT_SUPPORTED and v.figure > 0.85

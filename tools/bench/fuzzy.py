"""Evaluations per second of the Choomuang controller: our engine against scikit-fuzzy.

Both motors, on the same inputs, with the largest output difference."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from master.fuzzy import (
    DIST_MF,
    SPEED_MF,
    SPEED_UNIVERSE,
    TABLE3_RIGHT,
    TABLE4_LEFT,
    THETA_MF,
    THETA_SETS,
    Mamdani,
    Rule,
)
from tools.bench import emit_bench
from tools.report import table

OUT_MF, U = SPEED_MF, SPEED_UNIVERSE


def ours():
    rules = lambda t: [Rule((d, th), o) for d, row in t.items()  # noqa: E731
                       for th, o in zip(THETA_SETS, row, strict=True)]
    return (Mamdani("right", [DIST_MF, THETA_MF], OUT_MF, rules(TABLE3_RIGHT), U),
            Mamdani("left", [DIST_MF, THETA_MF], OUT_MF, rules(TABLE4_LEFT), U))


def skfuzzy_system():
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    def trap(m):  # noqa: ANN001, ANN202
        a, b, c, d = m.trapezoid()
        return [max(a, -1e6), max(b, -1e6), min(c, 1e6), min(d, 1e6)]

    th = ctrl.Antecedent(np.linspace(-90, 90, 181), "theta")
    d = ctrl.Antecedent(np.linspace(0, 5, 501), "d")
    outs = {n: ctrl.Consequent(U, n) for n in ("right", "left")}
    for k, m in THETA_MF.items():
        th[k] = fuzz.trapmf(th.universe, trap(m))
    for k, m in DIST_MF.items():
        d[k] = fuzz.trapmf(d.universe, trap(m))
    for c in outs.values():
        for k, m in OUT_MF.items():
            c[k] = m(U)
        c.defuzzify_method = "centroid"
    rules = []
    for name, tab in (("right", TABLE3_RIGHT), ("left", TABLE4_LEFT)):
        for ds, row in tab.items():
            for ts, o in zip(THETA_SETS, row, strict=True):
                rules.append(ctrl.Rule(d[ds] & th[ts], outs[name][o]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--evals", type=int, default=2000, help="our evaluations (default 2000)")
    p.add_argument("--skfuzzy-evals", type=int, default=30, help="scikit-fuzzy's (default 30)")


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    th = rng.uniform(-85, 85, args.evals)
    d = rng.uniform(0.05, 4.5, args.evals)
    r_sys, l_sys = ours()
    w = time.perf_counter()
    got = [(float(r_sys(di, ti)), float(l_sys(di, ti))) for di, ti in zip(d, th, strict=True)]
    ours_rate = args.evals / (time.perf_counter() - w)
    w = time.perf_counter()
    r_sys(d, th), l_sys(d, th)
    batch_rate = args.evals / (time.perf_counter() - w)
    try:
        sim = skfuzzy_system()
    except ImportError:
        print("scikit-fuzzy is not installed (pip install -e '.[test]'); ours only",
              file=sys.stderr)
        sim = None
    sk_rate, diff = None, None
    if sim is not None:
        n = min(args.skfuzzy_evals, args.evals)
        w = time.perf_counter()
        ref = []
        for i in range(n):
            sim.input["theta"], sim.input["d"] = th[i], d[i]
            sim.compute()
            ref.append((sim.output["right"], sim.output["left"]))
        sk_rate = n / (time.perf_counter() - w)
        diff = float(np.max(np.abs(np.array(got[:n]) - np.array(ref))))
    if args.json:
        emit_bench({"ours_evals_per_s": round(ours_rate, 1),
                   "ours_batch_evals_per_s": round(batch_rate, 1),
                   "skfuzzy_evals_per_s": round(sk_rate, 2) if sk_rate else None,
                   "max_abs_difference": diff})
        return 0
    print("Choomuang controller, both motors, Mamdani min/max with centroid, same inputs")
    rows = [["ours, one evaluation per call", f"{ours_rate:.0f} evals/s", ""],
            ["ours, vectorised batch", f"{batch_rate:.0f} evals/s", ""]]
    if sk_rate:
        rows.append(["scikit-fuzzy control", f"{sk_rate:.1f} evals/s",
                     f"ours {ours_rate / sk_rate:.0f}x faster (target >= 200x)"])
        rows.append(["largest output difference", f"{diff:.2e} %",
                     "ours: the aggregate sampled on the 1 % output grid; scikit-fuzzy's control "
                     "API adds the exact intersection points"])
    table(["engine", "speed", "note"], rows)
    return 0

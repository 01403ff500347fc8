"""The papers' experiments: what to run, and the report (Markdown plus PNG) of the results.

Each :class:`Experiment` makes its cases for N seeds, and turns the results into a
report that states the paper's claim, our measured numbers and whether they
support it.  ``hil experiment NAME`` runs one (``tools/cli/experiment.py``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tools.experiments.runner import Case, fmt, stats
from tools.experiments.sensitivity import Chosen
from tools.experiments.verdict import (
    DIRECTION_ONLY,
    INCONCLUSIVE,
    NOT_CHECKED,
    NOT_SUPPORTED,
    SUPPORTED,
    Verdict,
    combined,
    every_run,
    exceeds,
    paired,
)

#: Choomuang Table 5: map -> [(t, action, true X, true Y, FLC X, FLC Y, EKF X, EKF Y)],
#: positions in the paper's map units (our reading: cm)
TABLE5 = {
    1: [(0.5, "straight", 67.06, 200.00, 68.93, 200.17, 68.05, 200.13),
        (0.7, "ccw", 81.08, 200.00, 81.28, 199.90, 81.19, 199.91),
        (0.8, "cw", 87.78, 202.07, 87.34, 201.79, 87.56, 201.87),
        (1.2, "cw", 114.73, 209.81, 114.27, 209.84, 114.47, 209.87),
        (2.0, "straight", 170.52, 209.16, 171.54, 209.21, 171.07, 209.23)],
    2: [(0.5, "straight", 62.94, 202.34, 63.68, 201.97, 63.34, 201.99),
        (1.0, "straight", 75.59, 203.12, 76.60, 204.72, 76.09, 204.47),
        (1.8, "ccw", 81.91, 203.51, 83.30, 204.63, 82.63, 204.44),
        (1.9, "cw", 107.20, 205.07, 106.73, 204.02, 106.97, 204.19),
        (2.0, "cw", 157.04, 206.33, 157.04, 207.81, 157.11, 207.59)],
    3: [(0.5, "straight", 58.42, 205.49, 58.06, 207.66, 58.12, 207.32),
        (0.6, "cw", 69.58, 205.63, 70.06, 206.05, 69.85, 206.01),
        (0.7, "ccw", 75.18, 204.90, 73.84, 206.30, 74.51, 206.00),
        (1.6, "ccw", 97.61, 202.32, 97.19, 201.54, 97.36, 201.67),
        (1.7, "cw", 142.20, 203.99, 142.00, 204.21, 142.08, 204.19)],
}


def pct(est: float, true: float) -> float:
    return abs(est - true) / abs(true) * 100.0


@dataclass
class Report:
    markdown: str
    outcome: str  # verdict.SUPPORTED, DIRECTION_ONLY, NOT_SUPPORTED, INCONCLUSIVE, NOT_CHECKED
    figures: list[str]
    numbers: dict[str, Any]
    verdicts: list[Verdict] = field(default_factory=list)

    @property
    def supported(self) -> bool | None:
        return None if self.outcome == NOT_CHECKED else self.outcome == SUPPORTED


@dataclass(frozen=True)
class Control:
    """A run of the experiment changed so that its verdict must come out ``expect``
    (one of those outcomes): proof that the verdict is a measurement that can flip."""

    name: str
    what: str
    expect: tuple[str, ...]
    scenario_set: tuple[tuple[str, Any], ...] = ()
    options: tuple[tuple[str, Any], ...] = ()
    only: str = ""  # only the cases of this group (all when empty)
    #: (old, new) pairs: the cases run by controller ``old`` run ``new`` instead (serial)
    swap: tuple[tuple[str, str], ...] = ()
    #: only the cases of this controller get ``scenario_set`` and ``options`` (one side)
    side: str = ""

    @property
    def kind(self) -> str:
        """positive: built to come out supported (or at least the direction); negative:
        built to come out not supported."""
        return "negative" if self.expect == (NOT_SUPPORTED,) else "positive"

    def covers(self, group: str) -> bool:
        return not self.only or group == self.only

    def controller(self, case: Case) -> str:
        return dict(self.swap).get(case.controller, case.controller)

    def sets(self, case: Case) -> bool:
        """Whether ``scenario_set`` and ``options`` apply to ``case``."""
        return bool(self.scenario_set or self.options) and (
            not self.side or case.controller == self.side)

    def changes(self, case: Case) -> bool:
        """Whether this control runs ``case`` differently (the others it takes from the
        experiment's own results: the same runs, bit for bit)."""
        if not self.covers(case.group):
            return False
        return self.sets(case) or self.controller(case) != case.controller


@dataclass
class Experiment:
    name: str
    title: str
    claim: str
    cases: Callable[[Sequence[int], bool], list[Case]]
    report: Callable[[list[dict[str, Any]], Path], Report]
    #: the verdicts from results alone (the report's, and each control's)
    judge: Callable[[list[dict[str, Any]]], list[Verdict]]
    controls: tuple[Control, ...] = ()
    default_seeds: int = 5  # the direction's test needs at least 5
    #: the numbers it runs with that no paper gives, each with a range to sweep
    chosen: tuple[Chosen, ...] = ()

    def all_cases(self, seeds: Sequence[int], real_time: bool,
                  controls: bool = True) -> list[Case]:
        """The experiment's cases, then each control's (group ``control:NAME:GROUP``)."""
        main = self.cases(seeds, real_time)
        out = list(main)
        for c in self.controls if controls else ():
            out += [replace(k, label=f"{c.name}: {k.label}", group=f"control:{c.name}:{k.group}",
                            scenario_set=k.scenario_set + (c.scenario_set if c.sets(k) else ()),
                            options=k.options + (c.options if c.sets(k) else ()),
                            controller=c.controller(k))
                    for k in main if c.changes(k)]
        return out


CONTROL, SWEEP = "control:", "sweep:"


def main_results(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The experiment's own runs: not a control's, not a sweep's."""
    return [r for r in results if not r.get("group", "").startswith((CONTROL, SWEEP))]


def control_results(results: list[dict[str, Any]], control: Control) -> list[dict[str, Any]]:
    """A control's results, with their groups and labels as the experiment's own: its
    own runs, and the experiment's runs of the cases it does not change."""
    pre, lab = f"{CONTROL}{control.name}:", f"{control.name}: "
    own = [{**r, "group": r["group"][len(pre):], "label": r["label"][len(lab):]}
           for r in results if r.get("group", "").startswith(pre)]
    if not own:
        return []
    redone = {(r["label"], r["seed"]) for r in own}
    same = [r for r in main_results(results) if control.covers(r.get("group", ""))
            and (r["label"], r["seed"]) not in redone]
    return same + own


@dataclass(frozen=True)
class ControlResult:
    control: Control
    outcome: str
    verdicts: tuple[Verdict, ...]

    @property
    def ok(self) -> bool:
        return self.outcome in self.control.expect

    @property
    def inconclusive(self) -> bool:
        """Too few seeds to tell: neither as expected nor against it."""
        return self.outcome == INCONCLUSIVE and not self.ok

    def line(self) -> str:
        want = " or ".join(self.control.expect)
        how = ("as expected" if self.ok else "**cannot tell with these seeds**"
               if self.inconclusive else "**NOT as expected**")
        return (f"- **{self.control.name}** ({self.control.what}): {self.outcome}; expected "
                f"{want}: {how}. " + " ".join(v.line() for v in self.verdicts))


def judge_controls(exp: Experiment, results: list[dict[str, Any]]) -> list[ControlResult]:
    out = []
    for c in exp.controls:
        rs = control_results(results, c)
        if not rs:
            continue
        vs = exp.judge(rs)
        out.append(ControlResult(c, combined(vs), tuple(vs)))
    return out


def _ok(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in results if not r.get("error")]


def _failures(results: list[dict[str, Any]]) -> str:
    bad = [r for r in results if r.get("error")]
    if not bad:
        return ""
    lines = [f"- {r['label']} seed {r['seed']}: {r['error']}" for r in bad]
    return "\n## Runs that failed\n\n" + "\n".join(lines) + "\n"


def _plot():  # noqa: ANN202
    """tools.experiments.plot (matplotlib, Agg), imported only when a report draws: the command line
    imports this module to list the experiments."""
    from tools.experiments import plot
    return plot


def _paths_png(path: Path, scenario: str, runs: list[dict[str, Any]], title: str,
               key: Callable[[dict[str, Any]], str]) -> None:
    from sim import load_scenario
    P = _plot()
    fig, ax = P.plt.subplots(figsize=(7, 5.5), dpi=110)
    P.draw_world(ax, load_scenario(scenario))
    colours: dict[str, str] = {}
    for r in runs:
        k = key(r)
        first = k not in colours
        c = colours.setdefault(k, f"C{len(colours)}")
        ax.plot(r["truth"]["x"], r["truth"]["y"], color=c, lw=1.2, alpha=0.8,
                label=k if first else None)
    P.style(ax, title, "x (m)", "y (m)", equal=True)
    P.save(fig, path)


def _verdict_lines(verdicts: list[Verdict]) -> list[str]:
    return [f"- {v.line()}" for v in verdicts] + [
        "", f"Verdict: **{combined(verdicts)}** (supported: the direction holds and the "
        "paper's figure lies in the band of our per-seed figures; direction only: the "
        "direction holds, the magnitude differs; inconclusive: too few seeds for the "
        "paired test to reach its level; tools/experiments/verdict.py)."]


# -- Choomuang Table 5 ---------------------------------------------------------------
#: the paper's EKF/FLC ratio of the mean X errors over Table 5's fifteen rows
TABLE5_PAPER_RATIO = float(np.mean([pct(r[6], r[2]) for m in TABLE5 for r in TABLE5[m]])
                           / np.mean([pct(r[4], r[2]) for m in TABLE5 for r in TABLE5[m]]))
#: the same for Y (Table 5's Y columns)
TABLE5_PAPER_Y_RATIO = float(np.mean([pct(r[7], r[3]) for m in TABLE5 for r in TABLE5[m]])
                             / np.mean([pct(r[5], r[3]) for m in TABLE5 for r in TABLE5[m]]))
#: |turn rate| below this (rad/s, the truth's) reads as "straight"
STRAIGHT_RAD_S = 0.1


def table5_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    return [Case(f"map{m}", f"choomuang-map{m}", s, sample_times=tuple(r[0] for r in TABLE5[m]),
                 real_time=real_time, group=f"map{m}") for m in (1, 2, 3) for s in seeds]


def _map_of(r: dict[str, Any]) -> int:
    return int(r["group"].rsplit("map", 1)[1])


def _x_errors(r: dict[str, Any], key: str) -> list[float]:
    return [pct(s[f"{key}_x"], s["true_x"]) for s in r["samples"]]


def _y_errors(r: dict[str, Any], key: str) -> list[float]:
    return [pct(s[f"{key}_y"], s["true_y"]) for s in r["samples"]]


def _heading_errors(r: dict[str, Any], key: str) -> list[float]:
    return [math.degrees(s[f"{key}_theta_error"]) for s in r["samples"]]


def table5_judge(results: list[dict[str, Any]]) -> list[Verdict]:
    """One pair per map and seed: the mean X error % over that map's sampled times, for
    odometry (the paper's FLC) and the EKF (the headline, with Table 5's ratio); the same
    for Y; and the heading error (Figs. 15d-17d and the conclusion's "improves the
    accuracies of the position and the orientation"; no figure to compare)."""
    ok = _ok(results)
    seeds = len({r["seed"] for r in ok})  # a seed's three maps share its noise
    out = []
    for what, fn, paper in (("X", _x_errors, TABLE5_PAPER_RATIO),
                            ("Y", _y_errors, TABLE5_PAPER_Y_RATIO)):
        odo = [float(np.mean(fn(r, "odo"))) for r in ok]
        ekf = [float(np.mean(fn(r, "ekf"))) for r in ok]
        out.append(paired(f"the EKF's {what} error against odometry's (ratio of the means)",
                          odo, ekf, paper=paper, seeds=seeds))
    odo = [float(np.mean(_heading_errors(r, "odo"))) for r in ok]
    ekf = [float(np.mean(_heading_errors(r, "ekf"))) for r in ok]
    out.append(paired("the EKF's heading error below odometry's (ratio of the means)", odo,
                      ekf, seeds=seeds))
    return out


def _action(omega: float) -> str:
    if not math.isfinite(omega) or abs(omega) < STRAIGHT_RAD_S:
        return "straight"
    return "ccw" if omega > 0 else "cw"


def _signed_ratios(pairs: list[tuple[float, float]]) -> list[float]:
    """(EKF - true) / (odometry - true) per sample, where odometry is off by 1 mm or more."""
    return [e / o for o, e in pairs if abs(o) >= 0.001]


#: Table 5's own signed ratios in X (its rows in cm: 1 mm is 0.1)
TABLE5_BLEND = [(r[6] - r[2]) / (r[4] - r[2]) for m in TABLE5 for r in TABLE5[m]
                if abs(r[4] - r[2]) >= 0.1]


def _blend(ok: list[dict[str, Any]]) -> dict[str, float]:
    """The paper's pattern: in 13 of its 14 rows where odometry is off the EKF's X error is
    0.49-0.60 of odometry's (to two places), with the same sign, as a filter's is when it
    pulls odometry toward an unbiased measurement at a steady gain.  Ours, per sample."""
    v = np.array(_signed_ratios([(s["odo_x"] - s["true_x"], s["ekf_x"] - s["true_x"])
                                 for r in ok for s in r["samples"]]))
    if not len(v):
        return {"median": math.nan, "q1": math.nan, "q3": math.nan, "same_sign": math.nan,
                "n": 0}
    return {"median": float(np.median(v)), "q1": float(np.percentile(v, 25)),
            "q3": float(np.percentile(v, 75)), "same_sign": float(np.mean(v > 0)),
            "n": len(v)}


def _blend_line(b: dict[str, float]) -> str:
    p = np.round(np.array(TABLE5_BLEND), 2)  # the paper's figures have two places
    if not b["n"]:
        return ""
    return (f"The EKF's X error as a share of odometry's, signed, per sample: median "
            f"{b['median']:.2f} (quartiles {b['q1']:.2f} to {b['q3']:.2f}), the same sign in "
            f"{b['same_sign']:.0%} of {b['n']} samples; the paper's rows: median "
            f"{np.median(p):.2f}, {int(np.sum((p >= 0.49) & (p <= 0.60)))} of {len(p)} "
            f"within 0.49-0.60, the same sign in {np.mean(p > 0):.0%}. A filter that pulls "
            "odometry toward an unbiased position at a steady gain gives the paper's "
            "pattern; a sensor with a scale error of its own does not.")


def table5_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(main_results(results))
    lines = ["| map | t (s) | action (paper) | ours straight/ccw/cw | paper FLC X% | "
             "paper EKF X% | paper FLC Y% | paper EKF Y% | ours odometry X% | ours EKF X% | "
             "ours odometry Y% | ours EKF Y% | ours odometry mm | ours EKF mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    agg: dict[str, list[float]] = {k: [] for k in ("ox", "ex", "oy", "ey", "om", "em")}
    paper: dict[str, list[float]] = {"fx": [], "ex": []}
    matched = total = 0
    for m in (1, 2, 3):
        runs = [r for r in ok if _map_of(r) == m]
        for j, (t, act, tx, ty, fx, fy, ex, ey) in enumerate(TABLE5[m]):
            paper["fx"].append(pct(fx, tx))
            paper["ex"].append(pct(ex, tx))
            vals: dict[str, list[float]] = {k: [] for k in agg}
            acts = {"straight": 0, "ccw": 0, "cw": 0}
            for r in runs:
                s = r["samples"][j]
                vals["ox"].append(pct(s["odo_x"], s["true_x"]))
                vals["ex"].append(pct(s["ekf_x"], s["true_x"]))
                vals["oy"].append(pct(s["odo_y"], s["true_y"]))
                vals["ey"].append(pct(s["ekf_y"], s["true_y"]))
                vals["om"].append(1000 * math.hypot(s["odo_x"] - s["true_x"],
                                                    s["odo_y"] - s["true_y"]))
                vals["em"].append(1000 * math.hypot(s["ekf_x"] - s["true_x"],
                                                    s["ekf_y"] - s["true_y"]))
                a = _action(s.get("true_omega", math.nan))
                acts[a] += 1
                matched += a == act
                total += 1
            for k in agg:
                agg[k].extend(vals[k])
            lines.append(f"| {m} | {t} | {act} | {acts['straight']}/{acts['ccw']}/{acts['cw']} "
                         f"| {pct(fx, tx):.2f} | {pct(ex, tx):.2f} | "
                         f"{pct(fy, ty):.2f} | {pct(ey, ty):.2f} | "
                         + " | ".join(fmt(stats(vals[k]), 2 if k[1] != "m" else 1)
                                      for k in ("ox", "ex", "oy", "ey", "om", "em")) + " |")
    mo, me = stats(agg["ox"])[0], stats(agg["ex"])[0]
    blend = _blend(ok)
    hd_odo = stats([e for r in ok for e in _heading_errors(r, "odo")])[0]
    hd_ekf = stats([e for r in ok for e in _heading_errors(r, "ekf")])[0]
    verdicts = table5_judge(ok)
    ratio = me / mo if mo else float("nan")
    final = [(r["final_error_odometry_m"], r["final_error_ekf_m"]) for r in ok]
    fig = out / "table5_errors.png"
    P = _plot()
    f, axes = P.plt.subplots(1, 3, figsize=(12, 3.8), dpi=110, sharey=True)
    for m, ax in zip((1, 2, 3), axes, strict=True):
        runs = [r for r in ok if _map_of(r) == m]
        ts = [row[0] for row in TABLE5[m]]
        for key, lab, c in (("odo", "odometry (FLC alone)", "C3"), ("ekf", "FLC with EKF", "C0")):
            e = [[1000 * math.hypot(r["samples"][j][f"{key}_x"] - r["samples"][j]["true_x"],
                                    r["samples"][j][f"{key}_y"] - r["samples"][j]["true_y"])
                  for r in runs] for j in range(len(ts))]
            ax.errorbar(ts, [np.mean(v) if v else np.nan for v in e],
                        yerr=[np.std(v) if v else 0 for v in e], fmt="o-", color=c, label=lab,
                        capsize=3)
        ax.set_title(f"map {m}")
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("position error (mm)")
    axes[0].legend(fontsize=8)
    P.save(f, fig)
    figs = [fig.name]
    for m in (1, 2, 3):
        runs = [r for r in ok if _map_of(r) == m]
        if runs:
            p = out / f"map{m}_paths.png"
            _paths_png(p, f"choomuang-map{m}", runs, f"Choomuang map {m}: truth, every seed",
                       lambda r: "truth")
            figs.append(p.name)
    n_seeds = len({r["seed"] for r in ok})
    md = [f"Measured over {n_seeds} seeds per map (mean ± standard deviation). Percent errors "
          "are the paper's: |estimate - true| / true x 100, per axis, in our map coordinates "
          "(the maps read in cm, so metres here; docs/controllers.md, 'Map units'). "
          "'Odometry' is the estimate without the EKF, the paper's 'FLC'. The robot is the "
          "one the paper built: a body-frame position sensor turned into X and Y by board "
          "II's own compass, odometry errors calibrated to the paper's scale "
          "(docs/controllers.md, 'The Table 5 robot').", "", *lines, "",
          f"Mean X error: odometry {mo:.3f} %, EKF {me:.3f} % (ratio {ratio:.2f}; the paper's "
          f"rows: {np.mean(paper['fx']):.2f} % and {np.mean(paper['ex']):.2f} %, ratio "
          f"{TABLE5_PAPER_RATIO:.2f}).",
          f"Mean Y error: odometry {stats(agg['oy'])[0]:.3f} %, EKF {stats(agg['ey'])[0]:.3f} % "
          f"(the paper's ratio {TABLE5_PAPER_Y_RATIO:.2f}).",
          _blend_line(blend),
          f"Mean heading error at the sampled times: odometry {hd_odo:.2f} deg, EKF "
          f"{hd_ekf:.2f} deg (the paper plots the heading, Figs. 15d-17d, and gives no "
          "figure).",
          "",
          f"The paper's action (straight, ccw, cw; ours from the true turn rate, straight "
          f"below {STRAIGHT_RAD_S} rad/s) matches ours at {matched} of {total} sampled "
          "times.", "",
          "At the end of the runs (the goal or the time limit) the position error is "
          f"{fmt(stats([a for a, _ in final]), 3)} m for odometry and "
          f"{fmt(stats([b for _, b in final]), 3)} m for the EKF.", "",
          *_verdict_lines(verdicts)]
    return Report("\n".join(md) + _failures(results), combined(verdicts), figs,
                  {"odometry_x_pct": mo, "ekf_x_pct": me, "ratio": ratio,
                   "paper_odometry_x_pct": float(np.mean(paper["fx"])),
                   "paper_ekf_x_pct": float(np.mean(paper["ex"])),
                   "paper_ratio": TABLE5_PAPER_RATIO,
                   "odometry_y_pct": stats(agg["oy"])[0], "ekf_y_pct": stats(agg["ey"])[0],
                   "paper_y_ratio": TABLE5_PAPER_Y_RATIO,
                   "x_blend_median": blend["median"], "x_blend_same_sign": blend["same_sign"],
                   "odometry_heading_error_deg": hd_odo, "ekf_heading_error_deg": hd_ekf,
                   "odometry_final_error_m": stats([a for a, _ in final])[0],
                   "ekf_final_error_m": stats([b for _, b in final])[0],
                   "actions_matched": matched, "actions_sampled": total}, verdicts)


# -- IT2 against type-1 --------------------------------------------------------------
IT2_RUNS = ("it2-free", "it2-obstacles")
#: the footprints swept; 0.2 (``it2-it2``) is the one the verdicts judge
IT2_FOUS = (0.1, 0.2, 0.3, 0.4)
IT2_CONTROLLERS = ("it2-t1", "it2-it2", *(f"it2-it2-fou{f}" for f in IT2_FOUS if f != 0.2))


def _fou_of(controller: str) -> float:
    return 0.0 if controller == "it2-t1" else (
        0.2 if controller == "it2-it2" else float(controller.rsplit("fou", 1)[1]))


@functools.cache
def robot_as_built() -> tuple[tuple[str, Any], ...]:
    """The Table 5 robot's odometry errors and sensors as built, as dotted scenario keys
    (sim/scenarios/parts/choomuang-robot.toml): the uncertainty IT2 is compared under."""
    import tomllib

    from sim.scenario import SCENARIO_DIR

    raw = tomllib.loads((SCENARIO_DIR / "parts" / "choomuang-robot.toml").read_text())

    def flat(d: dict[str, Any], pre: str) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        for k, v in d.items():
            out += flat(v, f"{pre}{k}.") if isinstance(v, dict) else [(f"{pre}{k}", v)]
        return out
    return tuple(flat(raw, ""))


#: IT2's runs on the robot as built (wheel errors, slip, sensor errors): the group suffix
AS_BUILT = " as built"
IT2_GROUPS = (*IT2_RUNS, *(f"{sc}{AS_BUILT}" for sc in IT2_RUNS))
#: a difference under 2 % of type-1's figure counts as none (tools/experiments/verdict.py)
IT2_MIN_EFFECT = 0.02  # not ICD: a 2 % minimum effect


def it2_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    """Every footprint on the ideal robot; type-1 against IT2 (0.2) on the robot as built."""
    out = [Case(f"{sc} / {c}", sc, s, controller=c, real_time=real_time, group=sc)
           for sc in IT2_RUNS for c in IT2_CONTROLLERS for s in seeds]
    out += [Case(f"{sc}{AS_BUILT} / {c}", sc, s, controller=c, real_time=real_time,
                 group=f"{sc}{AS_BUILT}", scenario_set=robot_as_built())
            for sc in IT2_RUNS for c in IT2_CONTROLLERS[:2] for s in seeds]
    return out


IT2_METRICS = (("time_s", "time to target"), ("path_length_m", "path length"),
               ("smoothness_rad_s", "sum of abs(delta omega)"))


def _by_seed(runs: list[dict[str, Any]], key: str) -> dict[int, float]:
    return {r["seed"]: float(r[key]) for r in runs}


def it2_judge(results: list[dict[str, Any]]) -> list[Verdict]:
    """Per run and metric, type-1 against IT2 paired by seed (lower is better; the
    paper gives no figures, only the direction)."""
    ok = _ok(results)
    out = []
    for sc in IT2_GROUPS:
        # the side each run stands for is its case's (a control may run another controller)
        t1 = [r for r in ok if r["group"] == sc and r["label"].endswith("/ it2-t1")]
        t2 = [r for r in ok if r["group"] == sc and r["label"].endswith("/ it2-it2")]
        for key, what in IT2_METRICS:
            a, b = _by_seed(t1, key), _by_seed(t2, key)
            seeds = sorted(set(a) & set(b))
            out.append(paired(f"{sc}: IT2's {what} below type-1's (ratio)",
                              [a[k] for k in seeds], [b[k] for k in seeds],
                              min_effect=IT2_MIN_EFFECT))
    return out


def it2_sweep(ok: list[dict[str, Any]]) -> dict[tuple[str, str, float], Verdict]:
    """Every footprint against type-1, per run and metric (the same paired test)."""
    out = {}
    for sc in IT2_RUNS:
        t1 = [r for r in ok if r["group"] == sc and r["controller"] == "it2-t1"]
        for c in IT2_CONTROLLERS[1:]:
            runs = [r for r in ok if r["group"] == sc and r["controller"] == c]
            for key, what in IT2_METRICS:
                a, b = _by_seed(t1, key), _by_seed(runs, key)
                seeds = sorted(set(a) & set(b))
                out[(sc, key, _fou_of(c))] = paired(f"{sc} fou {_fou_of(c)}: {what}",
                                                    [a[k] for k in seeds], [b[k] for k in seeds],
                                                    min_effect=IT2_MIN_EFFECT)
    return out


def it2_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(main_results(results))
    metrics = (("time_s", "time to target (s)", 2), ("path_length_m", "path length (m)", 3),
               ("smoothness_rad_s", "smoothness, sum of abs(delta omega) (rad/s)", 3),
               ("collisions", "collisions", 1))
    lines = ["| run | controller | reached | " + " | ".join(m[1] for m in metrics) + " |",
             "|---|---|---|" + "---|" * len(metrics)]
    numbers: dict[str, Any] = {}
    figs = []
    for sc in IT2_GROUPS:
        for c in IT2_CONTROLLERS[:2]:
            runs = [r for r in ok if r["group"] == sc and r["controller"] == c]
            reached = sum(r["goal_reached"] for r in runs)
            lines.append(f"| {sc} | {c} | {reached}/{len(runs)} | " + " | ".join(
                fmt(stats([r[k] for r in runs]), d) for k, _, d in metrics) + " |")
            for k, _, _ in metrics:
                numbers[f"{sc}.{c}.{k}"] = stats([r[k] for r in runs])[0]
        runs = [r for r in ok if r["group"] == sc]
        if runs and sc in IT2_RUNS:
            p = out / f"{sc}_paths.png"
            _paths_png(p, sc, runs, f"{sc}: type-1 against interval type-2",
                       lambda r: r["controller"])
            figs.append(p.name)
    if ok:
        P = _plot()
        f, axes = P.plt.subplots(1, len(IT2_RUNS), figsize=(11, 3.6), dpi=110)
        for sc, ax in zip(IT2_RUNS, axes, strict=True):
            for c, col in zip(IT2_CONTROLLERS[:2], ("C0", "C1"), strict=True):
                r = next((r for r in ok if r["group"] == sc and r["controller"] == c), None)
                if r:
                    ax.plot(r["trace"]["t"], r["trace"]["omega"], color=col, lw=0.9, label=c)
            P.style(ax, f"{sc}: commanded omega (seed {ok[0]['seed']})", "t (s)",
                  "omega (rad/s)")
        p = out / "omega.png"
        P.save(f, p)
        figs.append(p.name)
    verdicts = it2_judge(ok)
    sweep = it2_sweep(ok)
    sw = ["| run | footprint | " + " | ".join(f"{w}: IT2/type-1 (95 % CI), p"
                                             for _, w in IT2_METRICS) + " |",
          "|---|---|" + "---|" * len(IT2_METRICS)]
    for sc in IT2_RUNS:
        for f_ in IT2_FOUS:
            cells = []
            for key, _ in IT2_METRICS:
                v = sweep.get((sc, key, f_))
                cells.append("-" if v is None or v.outcome == NOT_CHECKED else
                             f"{v.figure:.4f} ({v.ci[0]:.4f} to {v.ci[1]:.4f}), {v.p_value:.2g}")
            sw.append(f"| {sc} | {f_} | " + " | ".join(cells) + " |")
    if sweep:
        P = _plot()
        f, axes = P.plt.subplots(1, len(IT2_METRICS), figsize=(12, 3.6), dpi=110)
        for (key, what), ax in zip(IT2_METRICS, axes, strict=True):
            for sc, col in zip(IT2_RUNS, ("C0", "C1"), strict=True):
                vs = [sweep[(sc, key, f_)] for f_ in IT2_FOUS if (sc, key, f_) in sweep]
                if not vs:
                    continue
                fs = [f_ for f_ in IT2_FOUS if (sc, key, f_) in sweep]
                y = np.array([v.figure for v in vs])
                err = np.array([[v.figure - v.ci[0] for v in vs], [v.ci[1] - v.figure for v in vs]])
                ax.errorbar(fs, y, yerr=np.nan_to_num(err), fmt="o-", color=col, capsize=3,
                            label=sc)
            ax.axhline(1.0, color="0.4", ls=":")
            P.style(ax, what, "footprint (fou)", "IT2 / type-1")
        axes[0].legend(fontsize=8)
        p = out / "fou_sweep.png"
        P.save(f, p)
        figs.append(p.name)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds (mean ± standard deviation), "
          "paired by seed (the same sensor noise and slip on both sides). "
          "Both controllers use the same tables I and II and the same switch (the avoidance "
          "table while a camera obstacle is within 1 m and 70 degrees of the heading, held "
          "1 s). Type-1 defuzzifies by the weighted average of the output sets' centroids; "
          "IT2 has interval sets everywhere, outputs included (each enters by its centroid "
          "interval), and Karnik-Mendel type reduction (docs/controllers.md). The verdicts "
          "judge the footprint 0.2; the sweep below shows the others. Each run twice: on a "
          "robot that does what it is told (the it2 scenarios: only the compass's noise and "
          "a position sensor's counting), and 'as built', with the wheel errors, slip and "
          "sensor errors of the Table 5 robot (sim/scenarios/parts/choomuang-robot.toml): "
          "the uncertainty that is IT2's rationale. A difference under "
          f"{100 * IT2_MIN_EFFECT:g} % of type-1's figure counts as none, however significant: "
          "the paper gives no figure, only paths, on which a 2 % shorter path or time "
          "cannot be seen, so a smaller effect is not the one it claims.", "", *lines, "",
          "The footprint swept (IT2 against type-1, ratio of the means, the bootstrap 95 % "
          "confidence interval over the seeds, and the one-sided Wilcoxon p):", "", *sw, "",
          *_verdict_lines(verdicts)]
    return Report("\n".join(md) + _failures(results), combined(verdicts), figs, numbers,
                  verdicts)


# -- adaptive line tracking ----------------------------------------------------------
def adaptive_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    out = []
    for adaptive in (False, True):
        lab = "adaptive" if adaptive else "non-adaptive"
        out += [Case(f"line / {lab}", "adaptive-line", s, platform="can",
                     options=(("adaptive", adaptive), ("avoid", False)), real_time=real_time,
                     group="line") for s in seeds]
    out += [Case("obstacles / adaptive", "adaptive-obstacles", s, platform="can",
                 options=(("adaptive", True), ("avoid", True)), real_time=real_time,
                 group="obstacles") for s in seeds]
    return out


#: "departs from the line by more than 5 cm": the paper's plot is in z, its own unit
PAPER_Z_LIMIT = 0.05


def adaptive_judge(results: list[dict[str, Any]]) -> list[Verdict]:
    ok = _ok(results)
    na = {r["seed"]: r for r in ok if r["group"] == "line" and r["controller"] == "non-adaptive"}
    ad = {r["seed"]: r for r in ok if r["group"] == "line" and r["controller"] == "adaptive"}
    seeds = sorted(set(na) & set(ad))
    out = []
    if na:
        out.append(exceeds("the non-adaptive law departs by more than 5 cm in z after "
                           "10 s (max |z|)", [r["max_z_after_10s"] for r in na.values()],
                           PAPER_Z_LIMIT))
        out.append(exceeds("read in metres: the non-adaptive law departs by more than 5 cm "
                           "of distance after 10 s", [r["max_deviation_after_10s_m"]
                                                      for r in na.values()], 0.05))
    if na:
        out.append(exceeds("the non-adaptive law does not converge: its mean |z| over the "
                           "last 5 s still exceeds 5 cm in z", [r["late_mean_z"]
                                                               for r in na.values()],
                           PAPER_Z_LIMIT))
        out.append(exceeds("read in metres: the non-adaptive law does not converge: its mean "
                           "distance over the last 5 s still exceeds 5 cm",
                           [r["late_mean_deviation_m"] for r in na.values()], 0.05))
    if seeds:
        out.append(paired("the adaptive law's |z| over the last 5 s below the non-adaptive's "
                          "(ratio)", [na[k]["late_mean_z"] for k in seeds],
                          [ad[k]["late_mean_z"] for k in seeds]))
    ob = [r for r in ok if r["group"] == "obstacles"]
    if ob:
        out.append(every_run("the obstacle run reaches the target without a collision",
                             [r["goal_reached"] and not r["collisions"] for r in ob]))
    return out


def adaptive_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(main_results(results))
    lines = ["| run | law | reached | max after 10 s: z (paper's unit) | cm | "
             "mean over the last 5 s: z | cm | collisions |",
             "|---|---|---|---|---|---|---|---|"]
    numbers: dict[str, Any] = {}
    for grp in ("line", "obstacles"):
        for law in ("non-adaptive", "adaptive"):
            runs = [r for r in ok if r["group"] == grp and r["controller"] == law]
            if not runs:
                continue
            keys = ("max_z_after_10s", "max_deviation_after_10s_m", "late_mean_z",
                    "late_mean_deviation_m")
            for k in keys:  # in their own units (z, metres); the table shows cm
                numbers[f"{grp}.{law}.{k}"] = stats([r[k] for r in runs])[0]
            vals = {k: stats([(1 if "_z" in k else 100) * r[k] for r in runs]) for k in keys}
            numbers[f"{grp}.{law}.collisions"] = sum(r["collisions"] for r in runs)
            numbers[f"{grp}.{law}.reached"] = sum(r["goal_reached"] for r in runs)
            dev = (" | ".join(fmt(vals[k], 4 if "_z" in k else 2) for k in keys)
                   if grp == "line" else "- | - | - | -")  # avoiding moves the line
            lines.append(f"| {grp} | {law} | {sum(r['goal_reached'] for r in runs)}/{len(runs)}"
                         f" | {dev} | {sum(r['collisions'] for r in runs)} |")
    figs = []
    line_runs = [r for r in ok if r["group"] == "line"]
    if line_runs:
        P = _plot()
        f, ax = P.plt.subplots(figsize=(8, 3.8), dpi=110)
        for r in line_runs:
            c = "C3" if r["controller"] == "non-adaptive" else "C0"
            ax.plot(r["truth"]["t"], 100 * np.asarray(r["truth"]["deviation"]), color=c,
                    lw=0.9, alpha=0.7, label=r["controller"] if r["seed"] == line_runs[0]["seed"]
                    else None)
        ax.axhline(PAPER_Z_LIMIT, color="0.4", ls=":",
                   label="the paper's 5 cm, read in z (0.05 cm of distance)")
        P.style(ax, "Tracking y = 100 x from (0, 0) at pi/3", "t (s)",
                "distance of C from the line (cm)")
        p = out / "line_deviation.png"
        P.save(f, p)
        figs.append(p.name)
    ob_runs = [r for r in ok if r["group"] == "obstacles"]
    if ob_runs:
        p = out / "obstacles_paths.png"
        _paths_png(p, "adaptive-obstacles", ob_runs, "Impedance avoidance, (0, 0) to (0.5, 9) m",
                   lambda r: r["controller"])
        figs.append(p.name)
    verdicts = adaptive_judge(ok)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds, from the simulator's truth: "
          "the tracking error z = y - 100 x of the mass centre C (the paper's unit: on this "
          "line about 100 times the distance) and its distance from the line. delta, the "
          "unknown deviation of the linear speed, is the drive's own speed error, alike in "
          "both drive units: a constant 0.006 m/s plus a slow part of 0.004 m/s, so |delta| "
          "<= 0.01 m/s, the paper's bound (sim/scenarios/adaptive-line.toml). The encoders "
          "count it, so the navigation module's pose and the master's z carry it, as the "
          "paper's model has it.", "", *lines, "",
          "Why a departure that is large in z is small in metres: z = y - 100 x grows by 100 "
          "for every metre across the line, so the paper's '5 cm' on a plot of z is half a "
          "millimetre of distance. Why the adaptive law has little to do: in the paper's "
          "model delta enters z' = f + g w through f = (sin a - a_l cos a)(v + delta), and "
          "that factor is zero when the robot heads along the line, so the nominal law "
          "settles on the line with delta or without it; what remains is its discrete-time "
          "tracking (the 'perfect robot' control). The adaptive law integrates z into "
          "f_hat, which slows its settling. No control that makes the adaptive law come out "
          "better can be built inside the paper's model; the positive control is the "
          "obstacle run's (the boxes taken away).", "",
          *_verdict_lines(verdicts)]
    return Report("\n".join(md) + _failures(results), combined(verdicts), figs, numbers,
                  verdicts)


# -- IR navigation -------------------------------------------------------------------
IR_RUNS = (("ir-free", "ir-nav"), ("ir-free", "ir-flcao"), ("ir-obstacles", "ir-flcao"))


def ir_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    return [Case(f"{sc} / {c}", sc, s, controller=c, real_time=real_time, group=sc)
            for sc, c in IR_RUNS for s in seeds]


def ir_judge(results: list[dict[str, Any]]) -> list[Verdict]:
    ok = _ok(results)
    out = []
    for sc, what in (("ir-free", "without obstacles"), ("ir-obstacles", "past obstacles")):
        runs = [r for r in ok if r["group"] == sc]
        if runs:
            out.append(every_run(f"{what}: the robot reaches the target without a collision",
                                 [r["goal_reached"] and not r["collisions"] for r in runs]))
    return out


def ir_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(main_results(results))
    lines = ["| run | controller | reached | time (s) | path length (m) | collisions |",
             "|---|---|---|---|---|---|"]
    numbers: dict[str, Any] = {}
    for sc, c in IR_RUNS:
        runs = [r for r in ok if r["group"] == sc and r["controller"] == c]
        n = sum(r["goal_reached"] for r in runs)
        col = sum(r["collisions"] for r in runs)
        numbers[f"{sc}.{c}.reached"] = n
        numbers[f"{sc}.{c}.collisions"] = col
        numbers[f"{sc}.{c}.runs"] = len(runs)
        lines.append(f"| {sc} | {c} | {n}/{len(runs)} | "
                     f"{fmt(stats([r['time_s'] for r in runs]), 2)} | "
                     f"{fmt(stats([r['path_length_m'] for r in runs]), 3)} | {col} |")
    figs = []
    for sc in ("ir-free", "ir-obstacles"):
        runs = [r for r in ok if r["group"] == sc]
        if runs:
            p = out / f"{sc}_paths.png"
            _paths_png(p, sc, runs, f"{sc}: IR-ranger robot", lambda r: r["controller"])
            figs.append(p.name)
    verdicts = ir_judge(ok)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds. The navigation FLC and the "
          "FLCAO rule bases are ours (the paper's are not readable or not published; "
          "docs/controllers.md). The IR rangers are read in process from the simulator.", "",
          *lines, "", *_verdict_lines(verdicts)]
    return Report("\n".join(md) + _failures(results), combined(verdicts), figs, numbers,
                  verdicts)


IDEAL_SENSORS = (("sensors.position.scale_error_fwd", 0.0),
                 ("sensors.position.scale_error_lat", 0.0),
                 ("sensors.position.max_speed_m_s", 0.0), ("sensors.compass.bias_deg", 0.0),
                 ("sensors.compass.hard_iron_deg", 0.0), ("sensors.compass.soft_iron_deg", 0.0))

#: the Table 5 robot's numbers no paper gives (sim/scenarios/parts/choomuang-robot.toml)
TABLE5_CHOSEN = (
    Chosen("sensors.position.scale_error_fwd", 0.02,  # not ICD: a 2 % scale error
           "ours: 'a few percent' for a "
           "mouse-type sensor 3 mm above the floor, off its lens's focus height; its data "
           "sheet states no scale accuracy", 0.0, 0.03),
    Chosen("sensors.position.scale_error_lat", -0.015, "ours, as the forward one (it counts "
           "only where the sensor moves sideways: off the axle centre, in a turn)", -0.03,
           0.0),
    Chosen("sensors.position.offset_m", 0.0, "ours: the paper puts the sensor under the "
           "chassis and gives no distance ahead of the axle", 0.0, 0.15, "m"),
    Chosen("sensors.position.max_speed_m_s", 0.356, "the ADNS-2051 data sheet: accurate "
           "motion up to 14 in/s at 400 cpi (the paper names only the 400 cpi)", 0.30, 0.50,
           "m/s"),
    Chosen("sensors.compass.bias_deg", 0.5, "ours: within a fluxgate module's stated "
           "accuracy (the Vector 2X of the time is quoted at 2 deg, 1 deg resolution; the "
           "paper's has 0.1 deg resolution and no stated accuracy)", 0.0, 2.0, "deg"),
    Chosen("sensors.compass.hard_iron_deg", 1.0, "ours: the residual once round, of the "
           "order of the stated accuracy", 0.0, 2.0, "deg"),
    Chosen("sensors.compass.soft_iron_deg", 0.3, "ours: the residual twice round", 0.0, 1.0,
           "deg"),
    Chosen("errors.wheel_diameter_left", 0.004, "ours: Borenstein and Feng's first "
           "systematic error at a typical size (right -0.2 %)", 0.0, 0.01),
    Chosen("errors.track_width", 0.01, "ours: their second systematic error", 0.0,
           0.02),  # not ICD: a 2 % track error
    Chosen("errors.slip_per_turn_s_rad", 0.02,  # not ICD: slip per rad/s
           "calibrated: odometry's X error at Table 5's "
           "times of the paper's order (docs/controllers.md)", 0.0, 0.05, "s/rad"),
    Chosen("errors.slip_per_accel_s2_m", 0.01, "calibrated with the one above", 0.0, 0.03,
           "s2/m"),
)

IT2_CHOSEN = (
    Chosen("sensors.compass.noise_deg", 0.2, "ours: a fluxgate module's white noise", 0.0,
           2.0, "deg"),
    Chosen("sensors.stereo.depth_noise_per_m2", 0.005, "ours: the stereo camera's depth "
           "noise grows with the square of the range", 0.0, 0.05, "1/m"),
    Chosen("sensors.stereo.fov_deg", 60.0, "ours: the camera's field of view, which decides "
           "when the avoidance table takes over (the paper gives no sensor)", 40.0, 90.0,
           "deg"),
)
ADAPTIVE_CHOSEN = (
    Chosen("errors.delta_mean_m_s", 0.006, "ours: the constant part of delta, within the "
           "paper's |delta| <= 0.01 m/s", 0.0, 0.01, "m/s"),
    Chosen("errors.delta_max_m_s", 0.004, "ours: the slow part's amplitude", 0.0, 0.01,
           "m/s"),
    Chosen("master.L_m", 0.15, "ours: the paper gives no L", 0.05, 0.30, "m"),
    Chosen("master.v_m_s", 0.25, "ours: the paper gives no speed", 0.10, 0.40, "m/s"),
    Chosen("sensors.gyro.noise_deg_s", 0.05, "ours: a fibre gyro's white noise", 0.0, 0.5,
           "deg/s"),
)
IR_CHOSEN = (
    Chosen("sensors.ir.noise_rel", 0.02,  # not ICD: 2 % noise
           "ours: an IR ranger's noise, 2 % of the range", 0.0,
           0.10),
    Chosen("sensors.ir.max_range_m", 0.8, "ours: a Sharp-type ranger's reach", 0.5, 1.5, "m"),
    Chosen("errors.slip_sigma", 0.0, "ours: the IR scenarios' robot does what it is told",
           0.0, 0.05),
)

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("choomuang-table5", "Choomuang Table 5: FLC alone against FLC with EKF",
               "With the EKF the position error is lower; in X roughly halved.",
               table5_cases, table5_report, table5_judge, (
                   Control("no-position", "the EKF never given the position sensor: the "
                           "compass alone corrects odometry", (NOT_SUPPORTED,),
                           options=(("ekf_uses_position", False),)),
                   Control("ideal-sensors", "a position sensor without scale error or "
                           "tracking limit, a compass without bias or residual",
                           (SUPPORTED, DIRECTION_ONLY), scenario_set=IDEAL_SENSORS)),
               chosen=TABLE5_CHOSEN),
    Experiment("it2-vs-t1", "IT2 against type-1 fuzzy navigation",
               "IT2 reaches the target faster, more smoothly and by a shorter path.",
               it2_cases, it2_report, it2_judge, (
                   Control("reversed", "the sides swapped: type-1 runs where IT2 did and IT2 "
                           "where type-1 did; a better IT2 must then come out worse",
                           (NOT_SUPPORTED,),
                           swap=(("it2-it2", "it2-t1"), ("it2-t1", "it2-it2"))),
                   Control("head-start", "IT2 starts 0.7 m nearer the goal, on its line, with "
                           "type-1 as it was: it must come out faster, shorter and smoother",
                           (SUPPORTED,), only="it2-free", side="it2-it2",
                           scenario_set=(("robot.start.x_m", 2.95),
                                         ("robot.start.y_m", 3.95)))),
               default_seeds=30, chosen=IT2_CHOSEN),
    Experiment("adaptive-line", "Adaptive against non-adaptive virtual line tracking (CAN)",
               "The non-adaptive law departs from the line by more than 5 cm and does not "
               "converge; the adaptive one brings the error close to zero. The obstacle run "
               "reaches the target without a collision.", adaptive_cases, adaptive_report,
               adaptive_judge, (
                   Control("perfect-robot", "delta = 0, a noiseless gyro and unquantised "
                           "encoders: nothing for the non-adaptive law to depart by",
                           (NOT_SUPPORTED,), only="line",
                           scenario_set=(("errors.delta_mean_m_s", 0.0),
                                         ("errors.delta_max_m_s", 0.0),
                                         ("errors.encoder_quantisation", False),
                                         ("sensors.gyro.noise_deg_s", 0.0))),
                   Control("no-adaptation", "gamma = 0: the adaptive law never adapts",
                           (NOT_SUPPORTED,), options=(("gamma", 0.0),), only="line"),
                   Control("no-avoidance", "the obstacle run without the impedance avoidance: "
                           "it must hit a box", (NOT_SUPPORTED,), only="obstacles",
                           options=(("avoid", False),)),
                   Control("no-boxes", "the obstacle run with the boxes taken away: it must "
                           "reach the target", (SUPPORTED,), only="obstacles",
                           scenario_set=(("obstacles", []),))),
               chosen=ADAPTIVE_CHOSEN),
    Experiment("ir-navigation", "IR paper: navigation with and without obstacles",
               "The robot reaches the target, and with obstacles in the way without a "
               "collision.", ir_cases, ir_report, ir_judge, (
                   Control("no-avoidance", "past the obstacles with the navigation FLC alone "
                           "(no IR avoidance)", (NOT_SUPPORTED,), only="ir-obstacles",
                           swap=(("ir-flcao", "ir-nav"),)),
                   Control("no-obstacles", "the obstacle run with the obstacles taken away: "
                           "it must reach the target", (SUPPORTED,), only="ir-obstacles",
                           scenario_set=(("obstacles", []),))),
               chosen=IR_CHOSEN),
)}

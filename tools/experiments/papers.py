"""The papers' experiments: what to run, and the report (Markdown plus PNG) of the results.

Each :class:`Experiment` makes its cases for N seeds, and turns the results into a
report that states the paper's claim, our measured numbers and whether they
support it.  ``hil experiment NAME`` runs one (``tools/cli/experiment.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tools.experiments.runner import Case, fmt, stats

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
    supported: bool | None  # None: the claim could not be checked
    figures: list[str]
    numbers: dict[str, Any]


@dataclass
class Experiment:
    name: str
    title: str
    claim: str
    cases: Callable[[Sequence[int], bool], list[Case]]
    report: Callable[[list[dict[str, Any]], Path], Report]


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


def _verdict(ok: bool | None) -> str:
    return {True: "**supported**", False: "**not supported**",
            None: "**not checked** (no successful runs)"}[ok]


# -- Choomuang Table 5 ---------------------------------------------------------------
def table5_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    return [Case(f"map{m}", f"choomuang-map{m}", s, sample_times=tuple(r[0] for r in TABLE5[m]),
                 real_time=real_time, group=f"map{m}") for m in (1, 2, 3) for s in seeds]


def table5_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(results)
    lines = ["| map | t (s) | action | paper FLC X% | paper EKF X% | paper FLC Y% | "
             "paper EKF Y% | ours odometry X% | ours EKF X% | ours odometry Y% | ours EKF Y% | "
             "ours odometry mm | ours EKF mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    agg: dict[str, list[float]] = {k: [] for k in ("ox", "ex", "oy", "ey", "om", "em")}
    paper: dict[str, list[float]] = {"fx": [], "ex": []}
    for m in (1, 2, 3):
        runs = [r for r in ok if r["group"] == f"map{m}"]
        for j, (t, act, tx, ty, fx, fy, ex, ey) in enumerate(TABLE5[m]):
            paper["fx"].append(pct(fx, tx))
            paper["ex"].append(pct(ex, tx))
            vals: dict[str, list[float]] = {k: [] for k in agg}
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
            for k in agg:
                agg[k].extend(vals[k])
            lines.append(f"| {m} | {t} | {act} | {pct(fx, tx):.2f} | {pct(ex, tx):.2f} | "
                         f"{pct(fy, ty):.2f} | {pct(ey, ty):.2f} | "
                         + " | ".join(fmt(stats(vals[k]), 2 if k[1] != "m" else 1)
                                      for k in ("ox", "ex", "oy", "ey", "om", "em")) + " |")
    mo, me = stats(agg["ox"])[0], stats(agg["ex"])[0]
    supported = None if not ok else bool(me < mo)
    ratio = me / mo if mo else float("nan")
    # the error over the whole run, not only at the paper's first 2 s
    final = [(r["final_error_odometry_m"], r["final_error_ekf_m"]) for r in ok]
    fig = out / "table5_errors.png"
    P = _plot()
    f, axes = P.plt.subplots(1, 3, figsize=(12, 3.8), dpi=110, sharey=True)
    for m, ax in zip((1, 2, 3), axes, strict=True):
        runs = [r for r in ok if r["group"] == f"map{m}"]
        ts = [row[0] for row in TABLE5[m]]
        for key, lab, c in (("odo", "odometry (FLC alone)", "C3"), ("ekf", "FLC with EKF", "C0")):
            e = [[1000 * math.hypot(r["samples"][j][f"{key}_x"] - r["samples"][j]["true_x"],
                                    r["samples"][j][f"{key}_y"] - r["samples"][j]["true_y"])
                  for r in runs] for j in range(len(ts))]
            ax.errorbar(ts, [np.mean(v) for v in e], yerr=[np.std(v) for v in e], fmt="o-",
                        color=c, label=lab, capsize=3)
        ax.set_title(f"map {m}")
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("position error (mm)")
    axes[0].legend(fontsize=8)
    P.save(f, fig)
    figs = [fig.name]
    for m in (1, 2, 3):
        runs = [r for r in ok if r["group"] == f"map{m}"]
        if runs:
            p = out / f"map{m}_paths.png"
            _paths_png(p, f"choomuang-map{m}", runs, f"Choomuang map {m}: truth, every seed",
                       lambda r: "truth")
            figs.append(p.name)
    n_seeds = len({r["seed"] for r in ok})
    md = [f"Measured over {n_seeds} seeds per map (mean ± standard deviation). Percent errors "
          "are the paper's: |estimate - true| / true x 100, per axis, in our map coordinates "
          "(the maps read in cm, so metres here). 'Odometry' is the estimate without the EKF, "
          "the paper's 'FLC'.", "", *lines, "",
          f"Mean X error: odometry {mo:.3f} %, EKF {me:.3f} % (ratio {ratio:.2f}; the paper's "
          f"rows: {np.mean(paper['fx']):.2f} % and {np.mean(paper['ex']):.2f} %, ratio "
          f"{np.mean(paper['ex']) / np.mean(paper['fx']):.2f}).",
          f"Mean Y error: odometry {stats(agg['oy'])[0]:.3f} %, EKF {stats(agg['ey'])[0]:.3f} %.",
          "",
          "At the end of the runs (the goal or the time limit) the position error is "
          f"{fmt(stats([a for a, _ in final]), 3)} m for odometry and "
          f"{fmt(stats([b for _, b in final]), 3)} m for the EKF.", "",
          f"Verdict: the claim that the EKF lowers the error is {_verdict(supported)}"
          + ("" if supported is None else
             f"; 'X at least roughly halved' is {'met' if ratio <= 0.6 else 'not met'} "
             f"(ratio {ratio:.2f})") + ".", "",
          "Caveat: at the paper's sampling times (the first 2 s) odometry has had little time "
          "to drift; the end-of-run errors show the difference the EKF makes over a run."]
    return Report("\n".join(md) + _failures(results), supported, figs,
                  {"odometry_x_pct": mo, "ekf_x_pct": me, "ratio": ratio})


# -- IT2 against type-1 --------------------------------------------------------------
IT2_RUNS = ("it2-free", "it2-obstacles")
IT2_CONTROLLERS = ("it2-t1", "it2-it2")


def it2_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    return [Case(f"{sc} / {c}", sc, s, controller=c, real_time=real_time, group=sc)
            for sc in IT2_RUNS for c in IT2_CONTROLLERS for s in seeds]


def it2_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(results)
    metrics = (("time_s", "time to target (s)", 2), ("path_length_m", "path length (m)", 3),
               ("smoothness_rad_s", "smoothness, sum of abs(delta omega) (rad/s)", 3),
               ("collisions", "collisions", 1))
    lines = ["| run | controller | reached | " + " | ".join(m[1] for m in metrics) + " |",
             "|---|---|---|" + "---|" * len(metrics)]
    better: dict[str, list[bool]] = {"time_s": [], "path_length_m": [], "smoothness_rad_s": []}
    numbers: dict[str, Any] = {}
    figs = []
    for sc in IT2_RUNS:
        for c in IT2_CONTROLLERS:
            runs = [r for r in ok if r["group"] == sc and r["controller"] == c]
            reached = sum(r["goal_reached"] for r in runs)
            lines.append(f"| {sc} | {c} | {reached}/{len(runs)} | " + " | ".join(
                fmt(stats([r[k] for r in runs]), d) for k, _, d in metrics) + " |")
            for k, _, _ in metrics:
                numbers[f"{sc}.{c}.{k}"] = stats([r[k] for r in runs])[0]
        for k in better:
            a, b = numbers[f"{sc}.it2-it2.{k}"], numbers[f"{sc}.it2-t1.{k}"]
            if math.isfinite(a) and math.isfinite(b):
                better[k].append(a < b)
        runs = [r for r in ok if r["group"] == sc]
        if runs:
            p = out / f"{sc}_paths.png"
            _paths_png(p, sc, runs, f"{sc}: type-1 against interval type-2",
                       lambda r: r["controller"])
            figs.append(p.name)
    if ok:
        P = _plot()
        f, axes = P.plt.subplots(1, len(IT2_RUNS), figsize=(11, 3.6), dpi=110)
        for sc, ax in zip(IT2_RUNS, axes, strict=True):
            for c, col in zip(IT2_CONTROLLERS, ("C0", "C1"), strict=True):
                r = next((r for r in ok if r["group"] == sc and r["controller"] == c), None)
                if r:
                    ax.plot(r["trace"]["t"], r["trace"]["omega"], color=col, lw=0.9, label=c)
            P.style(ax, f"{sc}: commanded omega (seed {ok[0]['seed']})", "t (s)",
                  "omega (rad/s)")
        p = out / "omega.png"
        P.save(f, p)
        figs.append(p.name)
    verdicts = {k: (all(v) if v else None) for k, v in better.items()}
    supported = None if not ok else all(v for v in verdicts.values() if v is not None)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds (mean ± standard deviation). "
          "Both controllers use the same tables I and II, the same switch (the avoidance "
          "table while a camera obstacle is within 1 m and 70 degrees of the heading, held "
          "1 s) and the same consequent centres; type-1 defuzzifies by the weighted average "
          "of the centres, IT2 by Karnik-Mendel over the same centres with a footprint of "
          "0.2 (docs/controllers.md).", "", *lines, "",
          "IT2 better than type-1 on every run: "
          + ", ".join(f"{k}: {'yes' if v else ('no' if v is not None else '-')}"
                      for k, v in verdicts.items()) + ".", "",
          f"Verdict: the claim is {_verdict(supported)}."]
    return Report("\n".join(md) + _failures(results), supported, figs, numbers)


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


def adaptive_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(results)
    lines = ["| run | law | reached | max deviation (cm) | max after 10 s (cm) | "
             "mean over the last 5 s (cm) | collisions |", "|---|---|---|---|---|---|---|"]
    numbers: dict[str, Any] = {}
    for grp in ("line", "obstacles"):
        for law in ("non-adaptive", "adaptive"):
            runs = [r for r in ok if r["group"] == grp and r["controller"] == law]
            if not runs:
                continue
            vals = {k: stats([100 * r[k] for r in runs]) for k in
                    ("max_deviation_m", "max_deviation_after_10s_m", "late_mean_deviation_m")}
            for k, v in vals.items():
                numbers[f"{grp}.{law}.{k}"] = v[0]
            numbers[f"{grp}.{law}.collisions"] = sum(r["collisions"] for r in runs)
            numbers[f"{grp}.{law}.reached"] = sum(r["goal_reached"] for r in runs)
            dev = (" | ".join(fmt(vals[k], 2) for k in ("max_deviation_m",
                                                         "max_deviation_after_10s_m",
                                                         "late_mean_deviation_m"))
                   if grp == "line" else "- | - | -")  # avoiding moves the line: no meaning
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
        ax.axhline(5.0, color="0.4", ls=":", label="5 cm")
        P.style(ax, "Tracking y = 100 x from (0, 0) at pi/3, delta_max 0.01 m/s", "t (s)",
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
    na = numbers.get("line.non-adaptive.max_deviation_after_10s_m", float("nan"))
    ad_late = numbers.get("line.adaptive.late_mean_deviation_m", float("nan"))
    na_late = numbers.get("line.non-adaptive.late_mean_deviation_m", float("nan"))
    claim_line = None if not line_runs else bool(na > 5.0 and ad_late < 1.0 and ad_late < na_late)
    claim_ob = None if not ob_runs else bool(
        numbers.get("obstacles.adaptive.collisions", 1) == 0
        and numbers.get("obstacles.adaptive.reached", 0) == len(ob_runs))
    supported = None if claim_line is None and claim_ob is None else bool(claim_line and claim_ob)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds: the distance of the mass centre "
          "C from the virtual line, from the simulator's truth. The linear-speed deviation "
          "delta (|delta| <= 0.01 m/s) is a slow sine in the wheel speeds (the scenario's "
          "errors.delta_*).", "", *lines, "",
          f"Line tracking: the non-adaptive law departs by more than 5 cm after the approach "
          f"and stays away: {_verdict(claim_line)} (measured: at most {na:.2f} cm after 10 s, "
          f"{na_late:.2f} cm over the last 5 s; adaptive {ad_late:.2f} cm).",
          f"Obstacle run reaches the target without a collision: {_verdict(claim_ob)}.", "",
          f"Verdict: the claims are {_verdict(supported)} together.", "",
          "Why the line claim does not reproduce here: with delta in the linear speed only "
          "(the paper's own model), delta enters z' through f = (sin a - a_l cos a) v, which is "
          "zero when the robot heads along the line, so the nominal law converges as well. "
          "The paper's plot is in z = y - 100 x, which is about 100 times the distance."]
    return Report("\n".join(md) + _failures(results), supported, figs, numbers)


# -- IR navigation -------------------------------------------------------------------
IR_RUNS = (("ir-free", "ir-nav"), ("ir-free", "ir-flcao"), ("ir-obstacles", "ir-flcao"))


def ir_cases(seeds: Sequence[int], real_time: bool) -> list[Case]:
    return [Case(f"{sc} / {c}", sc, s, controller=c, real_time=real_time, group=sc)
            for sc, c in IR_RUNS for s in seeds]


def ir_report(results: list[dict[str, Any]], out: Path) -> Report:
    ok = _ok(results)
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
    supported = None if not ok else all(
        numbers[f"{sc}.{c}.reached"] == numbers[f"{sc}.{c}.runs"] > 0
        and numbers[f"{sc}.{c}.collisions"] == 0 for sc, c in IR_RUNS)
    md = [f"Measured over {len({r['seed'] for r in ok})} seeds. The navigation FLC and the "
          "FLCAO rule bases are ours (the paper's are not readable or not published; "
          "docs/controllers.md). The IR rangers are read in process from the simulator.", "",
          *lines, "", f"Verdict: 'reaches the target, and with obstacles without a collision' "
          f"is {_verdict(supported)}."]
    return Report("\n".join(md) + _failures(results), supported, figs, numbers)


EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("choomuang-table5", "Choomuang Table 5: FLC alone against FLC with EKF",
               "With the EKF the position error is lower; in X roughly halved.",
               table5_cases, table5_report),
    Experiment("it2-vs-t1", "IT2 against type-1 fuzzy navigation",
               "IT2 reaches the target faster, more smoothly and by a shorter path.",
               it2_cases, it2_report),
    Experiment("adaptive-line", "Adaptive against non-adaptive virtual line tracking (CAN)",
               "The non-adaptive law departs from the line by more than 5 cm and does not "
               "converge; the adaptive one brings the error close to zero. The obstacle run "
               "reaches the target without a collision.", adaptive_cases, adaptive_report),
    Experiment("ir-navigation", "IR paper: navigation with and without obstacles",
               "The robot reaches the target, and with obstacles in the way without a "
               "collision.", ir_cases, ir_report),
)}

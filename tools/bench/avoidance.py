"""Random layouts no one tuned to: each controller's collision-free and goal rates.

``--layouts N`` layouts of each kind are drawn from ``--seed``, the robot as built (the
default scenario's odometry errors and sensor noise), in virtual time:

- ``single``: one obstacle, a circle of radius 0.1-0.4 m or a box 0.2-0.8 m wide and
  0.1-0.5 m deep, its centre 1-3 m ahead and within 0.3 m of the line to the goal;
- ``three``: three such obstacles 1-3 m ahead, centres within 0.6 m of the line, every
  two at least 0.8 m apart surface to surface, so a gap the robot passes is there by
  construction.

The goal is 4 m ahead.  Every layout is a scenario file (``include = "default"``) in
the report folder's ``layouts/``; the worst of each controller (a contact, else the
least clearance) are copied to ``worst/``, each a file ``hil run --scenario FILE``
reruns.  A run counts as collision-free when the body never touched an obstacle
(docs/simulator.md).  The controllers: the master's FLC with each avoidance reading
(``memory``, ``tangent``, ``literal``), the IT2 paper's two, and the IR paper's FLCAO on
the robot with its IR rangers.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from protocols.errors import ConfigError
from tools.bench import emit_bench
from tools.experiments.runner import Case, run_cases
from tools.report import table

#: label -> (controller, master options)
CONTROLLERS: dict[str, tuple[str, tuple[tuple[str, Any], ...]]] = {
    "memory": ("choomuang", (("avoidance", "memory"),)),
    "tangent": ("choomuang", (("avoidance", "tangent"),)),
    "literal": ("choomuang", (("avoidance", "literal"),)),
    "it2-t1": ("it2-t1", ()),
    "it2-it2": ("it2-it2", ()),
    "ir-flcao": ("ir-flcao", ()),
}
KINDS = ("single", "three")
GOAL_X = 4.0
ROBOT_R = 0.17  # the default robot's body radius
#: the targets of a layout kind: the fraction of runs without a contact
TARGETS = {"single": 0.99, "three": 0.95}


def _obstacle(rng: np.random.Generator, y_span: float) -> dict[str, Any]:
    x, y = float(rng.uniform(1.0, 3.0)), float(rng.uniform(-y_span, y_span))
    if rng.random() < 0.5:
        return {"type": "circle", "x_m": round(x, 3), "y_m": round(y, 3),
                "radius_m": round(float(rng.uniform(0.1, 0.4)), 3)}
    w, dpt = float(rng.uniform(0.2, 0.8)), float(rng.uniform(0.1, 0.5))
    xa, ya = round(x - dpt / 2, 3), round(y - w / 2, 3)
    xb, yb = round(x + dpt / 2, 3), round(y + w / 2, 3)
    return {"type": "polygon", "points_m": [[xa, ya], [xb, ya], [xb, yb], [xa, yb]]}


def _extent(ob: dict[str, Any]) -> tuple[np.ndarray, float]:
    """A disc that covers the obstacle: its centre and radius."""
    if ob["type"] == "circle":
        return np.array([ob["x_m"], ob["y_m"]]), ob["radius_m"]
    pts = np.array(ob["points_m"])
    c = pts.mean(axis=0)
    return c, float(np.max(np.hypot(*(pts - c).T)))


def layouts(kind: str, n: int, seed: int) -> list[list[dict[str, Any]]]:
    """``n`` layouts of ``kind``, the same for the same seed on every host."""
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    out: list[list[dict[str, Any]]] = []
    while len(out) < n:
        if kind == "single":
            obs = [_obstacle(rng, 0.3)]
        else:
            obs = [_obstacle(rng, 0.6) for _ in range(3)]
            ext = [_extent(o) for o in obs]
            if any(float(np.hypot(*(ext[i][0] - ext[j][0]))) - ext[i][1] - ext[j][1] < 0.8
                   for i in range(3) for j in range(i + 1, 3)):
                continue
        for i, o in enumerate(obs):
            o["name"] = f"{o['type']}{i + 1}"
        out.append(obs)
    return out


def _toml(name: str, obs: list[dict[str, Any]], seed: int) -> str:
    lines = ['include = "default"', "", "[scenario]", f'name = "{name}"',
             'description = "a layout drawn by hil bench avoidance"', "duration_s = 90.0",
             f"seed = {seed}", "", "[goal]", f"x_m = {GOAL_X}", "y_m = 0.0", ""]
    for o in obs:
        lines.append("[[obstacles]]")
        for k, v in o.items():
            lines.append(f"{k} = {json.dumps(v)}")
        lines.append("")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from tools.args import positive_int
    p.add_argument("--layouts", type=positive_int, default=100,
                   help="layouts of each kind (default 100)")
    p.add_argument("--kinds", default="single,three", help="single,three (default both)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help=f"which ({', '.join(CONTROLLERS)}; default all)")
    p.add_argument("--seed", type=int, default=1, help="the layouts' seed (default 1)")
    p.add_argument("--workers", type=positive_int, default=2, help="local processes")
    p.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler instead")
    p.add_argument("--out", metavar="DIR", help="report folder (default runs/<time>-...)")
    p.add_argument("--worst", type=positive_int, default=5,
                   help="worst layouts kept per controller and kind (default 5)")


def run(args: argparse.Namespace) -> int:
    kinds = [k for k in args.kinds.split(",") if k]
    ctrls = [c for c in args.controllers.split(",") if c]
    for k in kinds:
        if k not in KINDS:
            raise ConfigError(f"unknown layout kind {k!r}: {', '.join(KINDS)}")
    for c in ctrls:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r}: {', '.join(CONTROLLERS)}")
    from tools.harness.runfolder import new_run_folder
    out = new_run_folder(args.out, "bench-avoidance")
    (out / "layouts").mkdir(exist_ok=True)
    cases, files = [], {}
    for kind in kinds:
        for i, obs in enumerate(layouts(kind, args.layouts, args.seed)):
            name = f"{kind}-{i:04d}"
            f = out / "layouts" / f"{name}.toml"
            f.write_text(_toml(name, obs, args.seed * 10_000 + i))
            files[name] = f
            for c in ctrls:
                ctrl, opts = CONTROLLERS[c]
                cases.append(Case(f"{name}/{c}", str(f), args.seed * 10_000 + i,
                                  controller=ctrl, options=opts, group=kind))
    from tools.experiments.runner import Progress
    prog = Progress(len(cases), "hil bench avoidance", enabled=not args.json)
    try:
        res = run_cases(cases, workers=args.workers, dask=args.dask, progress=prog)
    finally:
        prog.close()
    summary = judge(res, kinds, ctrls, out, args.worst, files)
    (out / "results.json").write_text(json.dumps(
        [{k: v for k, v in r.items() if k not in ("trace", "truth", "samples")}
         for r in res], indent=1) + "\n")
    _plot(summary, out / "avoidance.png")
    (out / "report.md").write_text(_markdown(summary, args) + "\n")
    if args.json:
        emit_bench(summary)
    else:
        rows = [[f"{c} ({k})", f"{s['collision_free']:.1%}", f"{s['goal']:.1%}",
                 _m(s["clearance_p5_m"]), _m(s["clearance_p50_m"]), str(s["runs"])]
                for k in kinds for c in ctrls for s in [summary["by"][k][c]]]
        table(["controller (layouts)", "collision-free", "goal", "clearance p5", "p50",
               "runs"], rows)
        print(f"report: {out / 'report.md'}")
    failed = sum(bool(r.get("error")) for r in res)
    return 1 if failed else 0


def _m(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} cm"


def judge(res: list[dict[str, Any]], kinds: list[str], ctrls: list[str], out: Path,
          n_worst: int, files: dict[str, Path]) -> dict[str, Any]:
    by: dict[str, dict[str, Any]] = {}
    (out / "worst").mkdir(exist_ok=True)
    for kind in kinds:
        by[kind] = {}
        for c in ctrls:
            rs = [r for r in res if r["label"].startswith(kind + "-")
                  and r["label"].endswith("/" + c)]
            ok = [r for r in rs if not r.get("error")]
            free = [not r["collisions"] for r in ok]
            clear = sorted(r["min_clearance_m"] for r in ok
                           if r.get("min_clearance_m") is not None)
            worst = sorted(ok, key=lambda r: (-r["collisions"], r["min_clearance_m"]))
            kept = []
            for r in worst[:n_worst]:
                name = r["label"].split("/")[0]
                dst = out / "worst" / f"{c}-{name}.toml"
                shutil.copyfile(files[name], dst)
                kept.append({"layout": name, "file": str(dst), "collisions": r["collisions"],
                             "goal_reached": r["goal_reached"],
                             "min_clearance_m": r["min_clearance_m"],
                             "contacts": r.get("contacts", [])[:3]})
            by[kind][c] = {
                "runs": len(rs), "failed": len(rs) - len(ok),
                "collision_free": sum(free) / len(ok) if ok else math.nan,
                "goal": sum(r["goal_reached"] for r in ok) / len(ok) if ok else math.nan,
                "clearance_p5_m": clear[int(0.05 * (len(clear) - 1))] if clear else None,
                "clearance_p50_m": statistics.median(clear) if clear else None,
                "target": TARGETS[kind],
                "meets_target": bool(ok) and sum(free) / len(ok) >= TARGETS[kind],
                "worst": kept}
    return {"by": by, "layouts_per_kind": len(files) // max(1, len(kinds)),
            "report_dir": str(out)}


def _markdown(s: dict[str, Any], args: argparse.Namespace) -> str:
    md = ["# Avoidance on random layouts", "",
          f"`hil bench avoidance --layouts {args.layouts} --seed {args.seed}`: "
          f"{s['layouts_per_kind']} layouts of each kind, the robot as built, virtual time "
          "(tools/bench/avoidance.py says how they are drawn).", "",
          "| layouts | controller | collision-free | target | goal | least clearance p5 / "
          "p50 |", "|---|---|---|---|---|---|"]
    for kind, cs in s["by"].items():
        for c, v in cs.items():
            md.append(f"| {kind} | {c} | {v['collision_free']:.1%} | {v['target']:.0%} | "
                      f"{v['goal']:.1%} | {_m(v['clearance_p5_m'])} / "
                      f"{_m(v['clearance_p50_m'])} |")
    md += ["", "![rates](avoidance.png)", "", "## The worst layouts", ""]
    for cs in s["by"].values():
        for c, v in cs.items():
            for w in v["worst"]:
                md.append(f"- {c}, `{w['file']}`: {w['collisions']} contact(s), least "
                          f"clearance {_m(w['min_clearance_m'])}, goal "
                          f"{'reached' if w['goal_reached'] else 'not reached'}")
    return "\n".join(md)


def _plot(s: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kinds = list(s["by"])
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 3.6), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        cs = s["by"][kind]
        names = list(cs)
        x = np.arange(len(names))
        ax.bar(x - 0.2, [cs[c]["collision_free"] * 100 for c in names], 0.4,
               label="collision-free", color="#2e7d32")
        ax.bar(x + 0.2, [cs[c]["goal"] * 100 for c in names], 0.4, label="goal reached",
               color="#1565c0")
        ax.axhline(TARGETS[kind] * 100, color="k", ls="--", lw=1, label="target")
        ax.set_xticks(x, names, rotation=30)
        ax.set_ylim(0, 105)
        ax.set_ylabel("% of runs")
        ax.set_title(f"{kind} obstacle(s): {cs[names[0]]['runs']} layouts")
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

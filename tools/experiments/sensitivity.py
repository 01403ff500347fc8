"""A verdict's sensitivity to the numbers the project chose: sweeps and their plots.

Every experiment lists the parameters it runs with that no paper gives
(:class:`Chosen`: the key, the shipped value, where it comes from, a range to sweep).
``hil experiment NAME --sweep KEY=LO:HI:N`` (repeatable: the grid of every value of
every key) runs the experiment's cases once per point of the grid, judges each point
with the experiment's own ``judge``, and draws the verdict's region: the headline
figure with its 95 % confidence interval against the parameter, each point coloured by
its outcome.  ``--sensitivity`` sweeps every chosen parameter alone over its range.

A key is a scenario key, dotted (``sensors.position.scale_error_fwd``), or a master
option (``master.gamma``).  Keys and values are checked before anything runs: an
unknown key or a value the scenario refuses is a usage error naming both.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from protocols.errors import ConfigError
from tools.experiments.runner import Case
from tools.experiments.verdict import (
    DIRECTION_ONLY,
    INCONCLUSIVE,
    NOT_CHECKED,
    NOT_SUPPORTED,
    SUPPORTED,
    Verdict,
    combined,
)

MASTER = "master."
#: a verdict's colour on every sweep plot
COLOURS = {SUPPORTED: "#2e7d32", DIRECTION_ONLY: "#ef8f00", NOT_SUPPORTED: "#c62828",
           INCONCLUSIVE: "#bdbdbd",
           NOT_CHECKED: "#9e9e9e"}


@dataclass(frozen=True)
class Chosen:
    """A number an experiment runs with that its paper does not give."""

    key: str  # dotted scenario key, or master.NAME
    value: float  # as shipped (a test holds it equal to the scenario's)
    source: str  # where the value comes from, in words
    lo: float  # the range a sweep covers by default
    hi: float
    unit: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Axis:
    key: str
    values: tuple[float, ...]


def _number(text: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"--sweep {spec}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"--sweep {spec}: {text!r} is not a finite number")
    return v


def parse_sweep(spec: str, chosen: Sequence[Chosen] = (), default_n: int = 5) -> Axis:
    """``KEY=LO:HI:N`` (N evenly spaced values, both ends included), ``KEY=V1,V2,...``,
    or ``KEY`` alone for a chosen parameter's own range at ``default_n`` values."""
    key, eq, rng = spec.partition("=")
    key = key.strip()
    if not key:
        raise ConfigError(f"--sweep {spec!r}: name a key, as KEY=LO:HI:N")
    if not eq:
        known = {c.key: c for c in chosen}
        if key not in known:
            raise ConfigError(f"--sweep {key}: give its range as {key}=LO:HI:N (only the "
                              "experiment's chosen parameters have one of their own: "
                              + (", ".join(known) or "none") + ")")
        c = known[key]
        return Axis(key, tuple(_even(c.lo, c.hi, default_n)))
    if ":" in rng:
        parts = rng.split(":")
        if len(parts) != 3:
            raise ConfigError(f"--sweep {spec}: write the range as LO:HI:N, e.g. "
                              f"{key}=0:0.03:7")
        lo, hi = _number(parts[0], spec), _number(parts[1], spec)
        try:
            n = int(parts[2])
        except ValueError:
            raise ConfigError(f"--sweep {spec}: N must be a whole number of values, got "
                              f"{parts[2]!r}") from None
        if n < 2 or n > 101:
            raise ConfigError(f"--sweep {spec}: N must be 2 to 101 values, got {n}")
        if lo == hi:
            raise ConfigError(f"--sweep {spec}: LO and HI are equal; give one value as "
                              f"{key}={parts[0]}")
        return Axis(key, tuple(_even(lo, hi, n)))
    vals = tuple(_number(v, spec) for v in rng.split(",") if v.strip())
    if not vals:
        raise ConfigError(f"--sweep {spec}: no values")
    return Axis(key, vals)


def _even(lo: float, hi: float, n: int) -> list[float]:
    # rounded to 12 significant digits: 0.005 * 3 is 0.015, not 0.015000000000000001
    return [float(f"{v:.12g}") for v in np.linspace(lo, hi, n)]


def _value(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**31 else v


def apply(case: Case, point: dict[str, float]) -> Case:
    """The case run at one point of the grid (scenario keys and master options)."""
    sc = tuple((k, _value(v)) for k, v in point.items() if not k.startswith(MASTER))
    opts = tuple((k[len(MASTER):], _value(v)) for k, v in point.items()
                 if k.startswith(MASTER))
    tag = ", ".join(f"{k}={v:g}" for k, v in point.items())
    return replace(case, label=f"{case.label} [{tag}]", group=f"sweep:{tag}:{case.group}",
                   scenario_set=case.scenario_set + sc, options=case.options + opts)


def check_axes(axes: Sequence[Axis], cases: Sequence[Case]) -> None:
    """Refuses, before anything runs, a key no case's scenario or master knows, and a value
    the scenario refuses (with the scenario's own message)."""
    from tools.experiments.runner import _scenario

    seen = set()
    for ax in axes:
        if ax.key in seen:
            raise ConfigError(f"--sweep {ax.key}: given twice")
        seen.add(ax.key)
        if ax.key.startswith(MASTER):
            _check_master_option(ax.key[len(MASTER):], cases)
            continue
        for c in _distinct(cases):
            sc = _scenario(c)
            for v in ax.values:
                try:
                    sc.replace(**{ax.key: _value(v)})
                except ConfigError as e:
                    raise ConfigError(f"--sweep {ax.key}={v:g}: scenario {c.scenario}: "
                                      f"{e}") from None


def _distinct(cases: Sequence[Case]) -> list[Case]:
    """One case per scenario and set of scenario changes."""
    out: dict[tuple, Case] = {}
    for c in cases:
        out.setdefault((c.scenario, c.scenario_set), c)
    return list(out.values())


def _check_master_option(name: str, cases: Sequence[Case]) -> None:
    from master.can_master import CanMasterConfig
    from master.program import MasterConfig

    for platform, cfg in (("serial", MasterConfig), ("can", CanMasterConfig)):
        if not any(c.platform == platform for c in cases):
            continue
        # the options a number can be swept over: those whose default is a number
        fields = {f.name for f in dataclasses.fields(cfg)
                  if isinstance(f.default, (int, float)) and not isinstance(f.default, bool)}
        if name not in fields:
            import difflib
            close = difflib.get_close_matches(name, fields, n=1)
            hint = f"; did you mean master.{close[0]}?" if close else ""
            raise ConfigError(f"--sweep master.{name}: the {platform} master has no "
                              f"numeric option {name!r}{hint}")


def grid(axes: Sequence[Axis]) -> list[dict[str, float]]:
    return [dict(zip([a.key for a in axes], vals, strict=True))
            for vals in itertools.product(*[a.values for a in axes])]


def sweep_cases(main: Sequence[Case], axes: Sequence[Axis]) -> list[Case]:
    return [apply(c, pt) for pt in grid(axes) for c in main]


def point_results(results: Sequence[dict[str, Any]], point: dict[str, float]
                  ) -> list[dict[str, Any]]:
    """The results of one point, with the experiment's own groups and labels."""
    tag = ", ".join(f"{k}={v:g}" for k, v in point.items())
    pre = f"sweep:{tag}:"
    return [{**r, "group": r["group"][len(pre):], "label": r["label"].rsplit(" [", 1)[0]}
            for r in results if r.get("group", "").startswith(pre)]


@dataclass
class Sweep:
    axes: list[Axis]
    points: list[dict[str, Any]]  # per point: values, verdict, ratio, ci, verdicts
    shipped: dict[str, float | None]

    def as_dict(self) -> dict[str, Any]:
        return {"keys": [a.key for a in self.axes], "shipped": self.shipped,
                "points": self.points, "flips": flips(self), "hinges": hinges(self)}


def judge_sweep(judge: Any, axes: Sequence[Axis], results: Sequence[dict[str, Any]],
                shipped: dict[str, float | None]) -> Sweep:
    """Each point judged by the experiment's own ``judge``; ``ratio`` and ``ci`` are the
    headline's (the first verdict's figure), ``verdict`` the combined outcome."""
    points = []
    for pt in grid(axes):
        rs = [r for r in point_results(results, pt) if not r.get("error")]
        vs: list[Verdict] = judge(rs) if rs else []
        head = vs[0] if vs else None
        points.append({
            "values": pt, "runs": len(rs),
            "failed_runs": len(point_results(results, pt)) - len(rs),
            "verdict": combined(vs) if vs else NOT_CHECKED,
            "headline_verdict": head.outcome if head else NOT_CHECKED,
            "ratio": head.figure if head else math.nan,
            "ci": list(head.ci) if head else [math.nan, math.nan],
            "p_value": head.p_value if head else math.nan,
            "headline": head.claim if head else "",
            "verdicts": [v.as_dict() for v in vs]})
    return Sweep(list(axes), points, shipped)


WHOLE = "the experiment as a whole"


def _outcomes(p: dict[str, Any]) -> dict[str, str]:
    """A point's outcomes: the combined verdict, then each claim's."""
    return {WHOLE: p["verdict"], **{v["claim"]: v["outcome"] for v in p.get("verdicts", [])}}


def flips(sw: Sweep) -> list[dict[str, Any]]:
    """Along each key (the others held), where an outcome changes between two neighbouring
    values: the experiment's combined verdict, or one claim's (``claim``).  An
    inconclusive point decides nothing: it is no flip, from or to."""
    out = []
    for i, ax in enumerate(sw.axes):
        others = [a.key for j, a in enumerate(sw.axes) if j != i]
        lines: dict[tuple, list[dict[str, Any]]] = {}
        for p in sw.points:
            lines.setdefault(tuple(p["values"][k] for k in others), []).append(p)
        for held, pts in lines.items():
            pts = sorted(pts, key=lambda p: p["values"][ax.key])
            for a, b in zip(pts, pts[1:], strict=False):
                oa, ob = _outcomes(a), _outcomes(b)
                for claim in oa:
                    if (claim in ob and oa[claim] != ob[claim]
                            and INCONCLUSIVE not in (oa[claim], ob[claim])):
                        out.append({"key": ax.key, "claim": claim,
                                    "between": [a["values"][ax.key], b["values"][ax.key]],
                                    "from": oa[claim], "to": ob[claim],
                                    "held": dict(zip(others, held, strict=True))})
    return out


def hinges(sw: Sweep) -> list[str]:
    """The keys along which the verdict, or one claim's outcome, changes somewhere in the
    swept range."""
    return sorted({f["key"] for f in flips(sw)})


def shipped_values(axes: Sequence[Axis], cases: Sequence[Case]) -> dict[str, float | None]:
    """Each key's value as the experiment runs it (that of its first case's scenario, or
    the master's default); None where the cases disagree."""
    from master.program import MasterConfig
    from tools.experiments.runner import _scenario

    out: dict[str, float | None] = {}
    for ax in axes:
        if ax.key.startswith(MASTER):
            name = ax.key[len(MASTER):]
            vals = set()
            for c in cases:
                opts = dict(c.options)
                if name in opts:
                    vals.add(opts[name])
                elif c.platform == "serial":
                    vals.add(getattr(MasterConfig, name, None))
                else:
                    from master.can_master import CanMasterConfig
                    vals.add(getattr(CanMasterConfig, name, None))
        else:
            vals = set()
            for c in _distinct(cases):
                d: Any = _scenario(c).data
                for part in ax.key.split("."):
                    d = d[part]
                vals.add(d)
        v = vals.pop() if len(vals) == 1 else None
        out[ax.key] = float(v) if isinstance(v, (int, float)) and not isinstance(
            v, bool) else None
    return out


def sweep_markdown(sw: Sweep) -> list[str]:
    keys = [a.key for a in sw.axes]
    head = sw.points[0]["headline"] if sw.points else ""
    lines = [f"Swept: {', '.join(f'`{k}`' for k in keys)} (as shipped: "
             + ", ".join(f"{k} = {'-' if v is None else f'{v:g}'}"
                         for k, v in sw.shipped.items()) + "). "
             f"The figure and its outcome are the headline claim's ({head}); the verdict is "
             "the whole experiment's, all its claims judged as the report judges them.", "",
             "| " + " | ".join(keys) + " | figure | 95 % CI | p | the claim | verdict | runs |",
             "|" + "---|" * (len(keys) + 6)]
    for p in sw.points:
        lo, hi = p["ci"]
        ci = "-" if not math.isfinite(lo) else f"{lo:.3g} to {hi:.3g}"
        fig = "-" if not math.isfinite(p["ratio"]) else f"{p['ratio']:.3g}"
        pv = "-" if not math.isfinite(p["p_value"]) else f"{p['p_value']:.2g}"
        bad = f" ({p['failed_runs']} failed)" if p["failed_runs"] else ""
        lines.append("| " + " | ".join(f"{p['values'][k]:g}" for k in keys)
                     + f" | {fig} | {ci} | {pv} | {p.get('headline_verdict', '-')} | "
                     f"{p['verdict']} | {p['runs']}{bad} |")
    fl = flips(sw)
    lines.append("")
    if not fl:
        lines.append("No outcome changes over the swept range, the verdict's nor any "
                     "claim's: they do not hinge on " + ", ".join(f"`{k}`" for k in keys)
                     + " there.")
    for f in fl:
        held = "".join(f" with {k} = {v:g}" for k, v in f["held"].items())
        what = "the verdict" if f["claim"] == WHOLE else f"the claim \"{f['claim']}\""
        lines.append(f"- {what[0].upper()}{what[1:]} hinges on `{f['key']}`: it flips from "
                     f"**{f['from']}** to **{f['to']}** between {f['between'][0]:g} and "
                     f"{f['between'][1]:g}{held}.")
    return lines


def sweep_png(sw: Sweep, path: Path) -> None:
    """One panel per claim: its figure with the 95 % CI against the first key (a line per
    value of a second key), each point coloured by that claim's outcome; the paper's
    figure dashed, the shipped value dotted."""
    from tools.experiments import plot as P

    ax0 = sw.axes[0]
    claims = [v["claim"] for v in sw.points[0]["verdicts"]] if sw.points else []
    n = max(1, len(claims))
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axs = P.plt.subplots(rows, cols, figsize=(4.6 * cols, 3.6 * rows), dpi=110,
                              squeeze=False)
    held_keys = [a.key for a in sw.axes[1:]]
    series: dict[tuple, list[dict[str, Any]]] = {}
    for p in sw.points:
        series.setdefault(tuple(p["values"][k] for k in held_keys), []).append(p)
    markers = "osD^v<>"
    for ci_, claim in enumerate(claims):
        ax = axs[ci_ // cols][ci_ % cols]
        for si, (held, pts) in enumerate(series.items()):
            pts = sorted(pts, key=lambda p: p["values"][ax0.key])
            x = np.array([p["values"][ax0.key] for p in pts])
            vs = [next((v for v in p["verdicts"] if v["claim"] == claim), None) for p in pts]
            y = np.array([v["figure"] if v else np.nan for v in vs], dtype=float)
            lo = np.array([v["ci"][0] if v else np.nan for v in vs], dtype=float)
            hi = np.array([v["ci"][1] if v else np.nan for v in vs], dtype=float)
            lab = ", ".join(f"{k}={v:g}" for k, v in zip(held_keys, held, strict=True))
            ax.plot(x, y, color="0.5", lw=0.8, label=lab or None)
            ok = np.isfinite(lo) & np.isfinite(hi)
            if ok.any():
                ax.vlines(x[ok], lo[ok], hi[ok], color="0.35", lw=1.2)
            for xi, yi, v in zip(x, y, vs, strict=True):
                oc = v["outcome"] if v else NOT_CHECKED
                ax.plot([xi], [yi], markers[si % len(markers)], ms=7, color=COLOURS[oc],
                        mec="black", mew=0.5)
        pap = next((v["paper"] for p in sw.points for v in p["verdicts"]
                    if v["claim"] == claim and v["paper"] is not None), None)
        if pap is not None:
            ax.axhline(pap, color="0.3", ls="--", lw=0.9, label=f"the paper's {pap:.3g}")
        if sw.shipped.get(ax0.key) is not None:
            ax.axvline(sw.shipped[ax0.key], color="0.3", ls=":", lw=0.9, label="as shipped")
        short = claim if len(claim) < 60 else claim[:57] + "..."
        P.style(ax, short, ax0.key, "figure (95 % CI)")
        ax.title.set_fontsize(8)
        if ci_ == 0:
            handles = [P.plt.Line2D([], [], marker="o", ls="", color=c, mec="black", mew=0.5,
                                    label=o) for o, c in COLOURS.items()]
            ax.legend(handles=handles + ax.get_legend_handles_labels()[0], fontsize=7)
    for k in range(n, rows * cols):
        axs[k // cols][k % cols].set_visible(False)
    P.save(fig, path)

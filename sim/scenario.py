"""Scenarios: TOML files, validated on load.

Every key carries its unit in its name (``x_m``, ``theta_deg``, ``rate_hz``,
``tau_s``, ``speed_m_s``).  Unknown keys, wrong types, negative sizes and a
start or a goal that the robot's body cannot reach (inside an obstacle, or nearer one
than its radius) are refused with a message naming the file, the key
and the problem; a key that looks like a misspelt or mis-united one gets a
suggestion.  Nothing the user wrote is silently replaced by a default.

Shipped scenarios live in ``sim/scenarios/``; ``load_scenario(name)`` takes a
shipped name or a path.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols import icd
from protocols.errors import ConfigError

SCENARIO_DIR = Path(__file__).with_name("scenarios")

NUM = (int, float)


@dataclass(frozen=True)
class F:
    """One key: type(s), default, and a constraint."""

    types: tuple[type, ...]
    default: Any = None
    check: str | None = None  # "pos", "nonneg", "prob", "frac", "angle"
    required: bool = False


def _num(default: float | None = None, check: str | None = None, required: bool = False) -> F:
    return F(NUM, default, check, required)


def _bool(default: bool) -> F:
    return F((bool,), default)


def _sensor(rate: float, **extra: F) -> dict[str, F]:
    return {"enabled": _bool(True), "rate_hz": _num(rate, "pos"), **extra}


SCHEMA: dict[str, Any] = {
    "scenario": {
        "name": F((str,), None, None, True),
        "description": F((str,), ""),
        "duration_s": _num(60.0, "pos"),
        "seed": F((int,), 0, "nonneg"),
        "source": F((str,), ""),
    },
    "robot": {
        "start": {"x_m": _num(0.0), "y_m": _num(0.0), "theta_deg": _num(0.0)},
        "body_diameter_m": _num(0.340, "pos"),
        "wheel_diameter_m": _num(0.0925, "pos"),
        "track_m": _num(0.208, "pos"),
        "top_speed_m_s": _num(0.45, "pos"),
        "motor_tau_s": _num(0.020, "pos"),  # not ICD: the motors'
        "coast_tau_s": _num(0.060, "pos"),
        "brake_tau_s": _num(0.005, "pos"),
        "deadband": _num(0.04, "frac"),
        "stiction_m_s": _num(0.005, "nonneg"),
        "mass_centre_offset_m": _num(0.0, "nonneg"),
        # the body against an obstacle: the motion along the surface is cut by this times
        # the motion into it (0: it slides freely; large: it sticks); docs/simulator.md
        "contact_friction": _num(0.3, "nonneg"),
        "step_s": _num(0.001, "pos"),
        # one wheel's motor where it differs from the robot-wide values above (a twin
        # fitted by ``hil calibrate`` writes both): unset keys take those values
        "left": {"motor_tau_s": _num(None, "pos"), "top_speed_m_s": _num(None, "pos"),
                 "deadband": _num(None, "frac")},
        "right": {"motor_tau_s": _num(None, "pos"), "top_speed_m_s": _num(None, "pos"),
                  "deadband": _num(None, "frac")},
    },
    # the boards' firmware: turnaround from a request's last byte to the reply's first
    # start bit (unset: the ICD's defaults; ``hil rig --fw-latency-ms`` wins over both)
    "firmware": {"board1_turnaround_s": _num(None, "nonneg"),
                 "board2_turnaround_s": _num(None, "nonneg")},
    "goal": {"x_m": _num(None, None, True), "y_m": _num(None, None, True),
             "tolerance_m": _num(0.10, "pos")},
    "line": {"from_m": F((list, tuple), None), "to_m": F((list, tuple), None)},
    "errors": {
        "wheel_diameter_left": _num(0.0),
        "wheel_diameter_right": _num(0.0),
        "track_width": _num(0.0),
        "slip_sigma": _num(0.0, "nonneg"),
        "slip_per_accel_s2_m": _num(0.0, "nonneg"),
        "slip_per_turn_s_rad": _num(0.0, "nonneg"),
        "delta_max_m_s": _num(0.0, "nonneg"),
        "delta_period_s": _num(20.0, "pos"),
        # where delta acts: "ground" (wheel radius: the encoders count rotation, so they
        # never see it) or "drive" (the servo holds v + delta: the encoders count it)
        "delta_where": F((str,), "ground"),
        "delta_mean_m_s": _num(0.0),  # a constant part (drive only)
        "encoder_quantisation": _bool(True),
    },
    "sensors": {
        "encoders": {"enabled": _bool(True), "counts_per_rev": F((int,), icd.COUNTS_PER_REV, "pos"),
                     "can_counts_per_rev": F((int,), icd.CAN_COUNTS_PER_REV, "pos")},
        "compass": _sensor(20.0, noise_deg=_num(0.2, "nonneg"), bias_deg=_num(0.0),
                           hard_iron_deg=_num(0.0, "nonneg"), hard_iron_phase_deg=_num(0.0),
                           soft_iron_deg=_num(0.0, "nonneg"), soft_iron_phase_deg=_num(0.0),
                           resolution_deg=_num(0.1, "pos")),
        "position": _sensor(1000.0, counts_per_inch=_num(400.0, "pos"),
                            noise_m_per_sqrt_m=_num(0.0005, "nonneg"),
                            scale_error=_num(0.0), scale_error_fwd=_num(0.0),
                            scale_error_lat=_num(0.0), max_speed_m_s=_num(0.0, "nonneg"),
                            offset_m=_num(0.0), slip=_num(0.0, "frac")),
        "stereo": _sensor(15.0, fov_deg=_num(60.0, "pos"), rays=F((int,), 61, "pos"),
                          min_range_m=_num(0.5, "pos"), max_range_m=_num(6.0, "pos"),
                          depth_noise_per_m2=_num(0.005, "nonneg")),
        "ir": _sensor(25.0, min_range_m=_num(0.10, "pos"), max_range_m=_num(0.80, "pos"),
                      beam_deg=_num(5.0, "pos"), noise_m=_num(0.005, "nonneg"),
                      noise_rel=_num(0.02, "nonneg")),  # not ICD: 2 % noise
        "sonar": _sensor(10.0, cone_deg=_num(25.0, "pos"), min_range_m=_num(0.15, "pos"),
                         max_range_m=_num(10.7, "pos"), noise_m=_num(0.01, "nonneg"),
                         noise_rel=_num(0.005, "nonneg")),
        "gyro": _sensor(50.0, bias_deg_s=_num(0.0), noise_deg_s=_num(0.05, "nonneg")),
    },
}
OBSTACLE = {
    "circle": {"type": F((str,)), "name": F((str,), ""), "x_m": _num(None, None, True),
               "y_m": _num(None, None, True), "radius_m": _num(None, "pos", True)},
    "polygon": {"type": F((str,)), "name": F((str,), ""),
                "points_m": F((list, tuple), None, None, True)},
    "wall": {"type": F((str,)), "name": F((str,), ""), "from_m": F((list, tuple), None, None, True),
             "to_m": F((list, tuple), None, None, True)},
}
PATCH = {"kind": F((str,), None, None, True), "name": F((str,), ""),
         "x_m": _num(None, None, True), "y_m": _num(None, None, True),
         "radius_m": _num(None, "pos", True), "slip": _num(0.3, "frac")}
WINDOW = {"sensor": F((str,), None, None, True), "start_s": _num(None, "nonneg", True),
          "duration_s": _num(None, "pos", True)}
TOP = {**{k: None for k in SCHEMA}, "obstacles": None, "floor": None, "faults": None}


@dataclass
class Scenario:
    """A validated scenario: plain nested dicts with every default filled in."""

    data: dict[str, Any]
    source: str

    @property
    def name(self) -> str:
        return self.data["scenario"]["name"]

    def __getitem__(self, key: str) -> Any:
        return self.data[key]

    @property
    def start(self) -> tuple[float, float, float]:
        s = self.data["robot"]["start"]
        return s["x_m"], s["y_m"], math.radians(s["theta_deg"])

    @property
    def goal(self) -> tuple[float, float] | None:
        g = self.data.get("goal")
        return (g["x_m"], g["y_m"]) if g else None

    def replace(self, **changes: Any) -> Scenario:
        """A copy with dotted keys changed (``errors.slip_sigma=0.1``), validated again."""
        raw = copy.deepcopy(self.data)
        for dotted, v in changes.items():
            d = raw
            *head, last = dotted.split(".")
            for h in head:
                d = d.setdefault(h, {})
            d[last] = v
        return parse_scenario(raw, self.source)


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path, twin: str | Path | None = None) -> Scenario:
    """``twin``: a fragment (``hil calibrate --out``) whose tables are laid over the
    scenario's, key by key, after its includes: the twin's values win."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{name_or_path}.toml"
        if not p.exists():
            raise ConfigError(f"unknown scenario {str(name_or_path)!r}; shipped scenarios: "
                              + ", ".join(scenario_names()))
    raw = _read_with_includes(p, ())
    if twin is None:
        return parse_scenario(raw, str(p))
    t = Path(twin)
    if not t.is_file():
        raise ConfigError("no such twin file (hil calibrate --out writes one)", source=str(t))
    over = _read_with_includes(t, ())
    if "scenario" in over:
        raise ConfigError("a twin describes a robot, not a scenario: it has no [scenario] "
                          "table", source=str(t), key="scenario")
    try:
        parsed = parse_scenario(_merge(raw, over), str(p))
    except ConfigError as e:  # say which file the bad key came from
        if e.key and _has_key(over, e.key):
            raise ConfigError(e.message, source=str(t), key=e.key) from None
        raise
    return parsed


def _has_key(raw: dict[str, Any], dotted: str) -> bool:
    d: Any = raw
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read scenario: {e.strerror}", source=str(p)) from e
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", source=str(p)) from e


def _read_with_includes(p: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The file's tables over those of the files its ``include`` names, in order (a later
    one over an earlier one; tables merge key by key, an array of tables such as
    ``obstacles`` is replaced whole).  An include is a path relative to the including
    file, or a shipped name (``default``, ``parts/choomuang-robot``)."""
    here = p.resolve()
    if here in chain:
        loop = " -> ".join(str(c) for c in (*chain, here))
        raise ConfigError(f"include loop: {loop}", source=str(p), key="include")
    raw = _read_toml(p)
    inc = raw.pop("include", [])
    if isinstance(inc, str):
        inc = [inc]
    if not isinstance(inc, list) or not all(isinstance(i, str) for i in inc):
        raise ConfigError("must be a file name or an array of them", source=str(p),
                          key="include")
    merged: dict[str, Any] = {}
    for name in inc:
        q = _include_path(p, name)
        merged = _merge(merged, _read_with_includes(q, (*chain, here)))
    return _merge(merged, raw)


def _include_path(p: Path, name: str) -> Path:
    for q in (p.parent / name, p.parent / f"{name}.toml", SCENARIO_DIR / f"{name}.toml"):
        if q.is_file():
            return q
    raise ConfigError(f"include {name!r}: no such file next to it, and no shipped scenario "
                      f"of that name ({', '.join(scenario_names())})", source=str(p),
                      key="include")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_scenario(raw: dict[str, Any], source: str = "<scenario>") -> Scenario:
    for k in raw:
        if k not in TOP:
            raise ConfigError(_unknown(k, TOP), source=source, key=k)
    data: dict[str, Any] = {}
    for section, schema in SCHEMA.items():
        if section in ("goal", "line") and section not in raw:
            continue
        data[section] = _validate(raw.get(section, {}), schema, section, source)
    if "scenario" not in raw:
        raise ConfigError("missing table [scenario] (with at least name)", source=source)
    data["obstacles"] = [_obstacle(o, i, source) for i, o in enumerate(_list(raw, "obstacles",
                                                                                source))]
    data["floor"] = [_validate(p, PATCH, f"floor[{i}]", source)
                     for i, p in enumerate(_list(raw, "floor", source))]
    for i, p in enumerate(data["floor"]):
        if p["kind"] not in ("slip", "pos_lost", "hdg_invalid"):
            raise ConfigError(f"kind must be slip, pos_lost or hdg_invalid, got {p['kind']!r}",
                              source=source, key=f"floor[{i}].kind")
    data["faults"] = [_validate(w, WINDOW, f"faults[{i}]", source)
                      for i, w in enumerate(_list(raw, "faults", source))]
    for i, w in enumerate(data["faults"]):
        if w["sensor"] not in ("hdg_invalid", "pos_lost", "gyro_fault"):
            raise ConfigError(f"sensor must be hdg_invalid, pos_lost or gyro_fault, got "
                              f"{w['sensor']!r}", source=source, key=f"faults[{i}].sensor")
    _cross_checks(data, source)
    return Scenario(data, source)


def _list(raw: dict[str, Any], key: str, source: str) -> list[Any]:
    v = raw.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ConfigError(f"must be an array of tables ([[{key}]])", source=source, key=key)
    return v


def _unknown(key: str, known: dict[str, Any]) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(known)}"
    return f"unknown key {key!r}{hint}"


def _validate(raw: Any, schema: dict[str, Any], path: str, source: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ConfigError("must be a table", source=source, key=path)
    out: dict[str, Any] = {}
    for k in raw:
        if k not in schema:
            raise ConfigError(_unknown(k, schema), source=source, key=f"{path}.{k}")
    for k, spec in schema.items():
        key = f"{path}.{k}"
        if isinstance(spec, dict):
            out[k] = _validate(raw.get(k, {}), spec, key, source)
            continue
        if k not in raw:
            if spec.required:
                raise ConfigError("missing (required)", source=source, key=key)
            out[k] = copy.deepcopy(spec.default)
            continue
        v = raw[k]
        if v is None and spec.default is None and not spec.required:
            out[k] = None  # unset (TOML has no null: only a re-validated copy holds one)
            continue
        if isinstance(v, bool) and bool not in spec.types:
            raise ConfigError(f"must be a number, got {v!r}", source=source, key=key)
        if not isinstance(v, spec.types):
            want = " or ".join(t.__name__ for t in spec.types).replace("int or float", "number")
            raise ConfigError(f"must be a {want}, got {type(v).__name__} {v!r}", source=source,
                              key=key)
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"must be finite, got {v!r}", source=source, key=key)
        problem = _check(spec.check, v)
        if problem:
            raise ConfigError(f"{problem}, got {v!r}", source=source, key=key)
        out[k] = float(v) if spec.types == NUM else v
    return out


def _check(check: str | None, v: Any) -> str | None:
    if check == "pos" and not v > 0:
        return "must be positive"
    if check == "nonneg" and not v >= 0:
        return "must not be negative"
    if check == "frac" and not 0 <= v < 1:
        return "must be a fraction from 0 to below 1"
    return None


def _point(v: Any, key: str, source: str) -> tuple[float, float]:
    if (not isinstance(v, list | tuple) or len(v) != 2
            or not all(isinstance(c, NUM) and not isinstance(c, bool) for c in v)):
        raise ConfigError(f"must be a point [x, y] in metres, got {v!r}", source=source, key=key)
    return float(v[0]), float(v[1])


def _obstacle(raw: dict[str, Any], i: int, source: str) -> dict[str, Any]:
    path = f"obstacles[{i}]"
    kind = raw.get("type")
    if kind not in OBSTACLE:
        raise ConfigError(f"type must be one of {', '.join(OBSTACLE)}, got {kind!r}",
                          source=source, key=f"{path}.type")
    ob = _validate(raw, OBSTACLE[kind], path, source)
    if kind == "polygon":
        pts = ob["points_m"]
        if not isinstance(pts, list) or len(pts) < 3:
            raise ConfigError("a polygon needs at least 3 points [[x, y], ...]", source=source,
                              key=f"{path}.points_m")
        ob["points_m"] = [_point(p, f"{path}.points_m[{j}]", source) for j, p in enumerate(pts)]
        import numpy as np

        from .geometry import is_convex
        if not is_convex(np.asarray(ob["points_m"])):
            raise ConfigError("polygon must be convex with distinct vertices (split a concave one "
                              "into convex parts)", source=source, key=f"{path}.points_m")
    if kind == "wall":
        ob["from_m"] = _point(ob["from_m"], f"{path}.from_m", source)
        ob["to_m"] = _point(ob["to_m"], f"{path}.to_m", source)
        if ob["from_m"] == ob["to_m"]:
            raise ConfigError("a wall needs two distinct ends", source=source, key=path)
    return ob


def _cross_checks(data: dict[str, Any], source: str) -> None:
    from .geometry import World

    r = data["robot"]
    radius = r["body_diameter_m"] / 2
    if r["track_m"] > r["body_diameter_m"]:
        raise ConfigError(f"track {r['track_m']} m is wider than the body "
                          f"{r['body_diameter_m']} m", source=source, key="robot.track_m")
    for side in ("wheel_diameter_left", "wheel_diameter_right", "track_width"):
        if not -0.5 < data["errors"][side] < 0.5:
            raise ConfigError("relative error must be within +-0.5", source=source,
                              key=f"errors.{side}")
    e = data["errors"]
    if e["delta_where"] not in ("ground", "drive"):
        raise ConfigError(f"must be ground or drive, got {e['delta_where']!r}", source=source,
                          key="errors.delta_where")
    if e["delta_mean_m_s"] and e["delta_where"] != "drive":
        raise ConfigError("a constant delta is modelled in the drive only: set "
                          "errors.delta_where = \"drive\" (or use the wheel diameters)",
                          source=source, key="errors.delta_mean_m_s")
    for s in ("stereo", "ir", "sonar"):
        c = data["sensors"][s]
        if c["min_range_m"] >= c["max_range_m"]:
            raise ConfigError("min_range_m must be below max_range_m", source=source,
                              key=f"sensors.{s}.min_range_m")
    if data.get("line"):
        ln = data["line"]
        if ln["from_m"] is None or ln["to_m"] is None:
            raise ConfigError("a line needs from_m and to_m", source=source, key="line")
        ln["from_m"] = _point(ln["from_m"], "line.from_m", source)
        ln["to_m"] = _point(ln["to_m"], "line.to_m", source)
    world = World.build(data["obstacles"])
    st = r["start"]
    if not world.empty:
        import numpy as np
        clear, who = world.clearance(np.array([st["x_m"]]), np.array([st["y_m"]]))
        if clear[0] < radius:
            raise ConfigError(
                f"the robot (radius {radius:.3f} m) starts inside or touching obstacle "
                f"{world.names[who[0]]!r} (clearance {clear[0]:.3f} m)",
                source=source, key="robot.start")
        g = data.get("goal")
        if g and g.get("x_m") is not None and g.get("y_m") is not None:
            clear, who = world.clearance(np.array([g["x_m"]]), np.array([g["y_m"]]))
            if clear[0] < radius:
                where = "inside" if clear[0] < 0 else f"{clear[0]:.3f} m from"
                raise ConfigError(
                    f"the goal ({g['x_m']:g}, {g['y_m']:g}) is {where} obstacle "
                    f"{world.names[who[0]]!r}, closer than the robot's radius "
                    f"({radius:.3f} m): the robot cannot reach it", source=source,
                    key="goal")

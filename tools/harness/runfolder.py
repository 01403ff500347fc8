"""A run folder: made (``new_run_folder``), summed up (``summarise``) and read as it grows
(``RunFolder``): telemetry.csv, truth.csv, faults.jsonl, summary.json.

Who writes what: ``hil run``, ``hil master``, ``hil rig`` and ``hil run --can`` make the
folder here; the master writes its telemetry row by row, the rig its truth (40 Hz), its
fault log and its capture; ``hil run`` writes ``summary.json`` from ``summarise`` when the
run is over, however it ended.

The live view and ``hil view RUN_DIR`` read the same files the same way: the master
writes its telemetry row by row, the rig its truth (40 Hz) and its fault log, and a
reader here returns whatever complete lines arrived since the last poll.  So the view
costs the real-time path nothing (no call in the 20 ms cycle) and an old run folder is
replayed by exactly the code that watched it live.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocols.errors import ConfigError
from protocols.icd import PERIOD_S
from protocols.numeric import quantile


def new_run_folder(given: str | None, name: str) -> Path:
    """--out DIR (relative to where the user stands), or ./runs/<time>-<name>; created, or
    a usage error.  Never inside the installed package."""
    out = Path(given) if given else \
        Path.cwd() / "runs" / (time.strftime("%Y%m%d-%H%M%S") + f"-{name}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out}: {e.strerror}") from None
    return out


class TailReader:
    """The complete lines appended to a file since the last ``poll`` (a file that does
    not exist yet reads as empty; a partial last line waits for its newline)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self._rest = ""

    def poll(self) -> list[str]:
        try:
            with open(self.path, newline="") as f:
                f.seek(self._pos)
                data = f.read()
                self._pos = f.tell()
        except FileNotFoundError:
            return []
        text = self._rest + data
        lines = text.split("\n")
        self._rest = lines.pop()  # "" after a final newline, else a partial line
        return [ln for ln in lines if ln]


def _num(v: str) -> float | None:
    if v in ("", "None", "nan"):
        return None
    try:
        x = float(v)
    except ValueError:
        return None
    return None if math.isnan(x) else x


class CsvTail:
    """Rows of a CSV file as dicts of floats (empty cells None), header first."""

    def __init__(self, path: Path) -> None:
        self._tail = TailReader(path)
        self.header: list[str] | None = None

    def poll(self) -> list[dict[str, Any]]:
        lines = self._tail.poll()
        if not lines:
            return []
        rows = list(csv.reader(io.StringIO("\n".join(lines))))
        if self.header is None:
            self.header, rows = rows[0], rows[1:]
        out = []
        for r in rows:
            if len(r) != len(self.header):
                continue
            d: dict[str, Any] = {}
            for k, v in zip(self.header, r, strict=True):
                d[k] = v if k == "event" else _num(v)
            out.append(d)
        return out


class CanLogTail:
    """The frames of a candump-format bus log (``hil run --can``'s ``bus.log``), decoded
    against the DBC: (t, name, fields), t in seconds since the log's first frame (the CAN
    rig's start, within a frame of its t = 0)."""

    def __init__(self, path: Path) -> None:
        self._tail = TailReader(path)
        self.t0: float | None = None

    def poll(self) -> list[tuple[float, str, dict[str, Any]]]:
        from protocols import can as cdb

        out = []
        for ln in self._tail.poll():
            parts = ln.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            try:
                t = float(parts[0].strip("()"))
                fid, data = parts[2].split("#", 1)
                name, fields = cdb.decode(int(fid, 16), bytes.fromhex(data))
            except (ValueError, cdb.UnknownId, cdb.WrongDlc):
                continue
            if self.t0 is None:
                self.t0 = t
            out.append((t - self.t0, name, fields))
        return out


def _json_lines(tail: TailReader) -> list[dict[str, Any]]:
    out = []
    for ln in tail.poll():
        try:
            out.append(json.loads(ln))
        except json.JSONDecodeError:
            continue
    return out


def _relative(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The CAN run's files count ``t_s`` from the rig's start: the view's time key."""
    for r in rows:
        if "t_monotonic" not in r and "t_s" in r:
            r["t_monotonic"] = r["t_s"]
    return rows


class RunFolder:
    """The streams of one run folder, polled together: telemetry, truth, faults and (a
    CAN run) the bus log's frames."""

    def __init__(self, path: Path, telemetry: Path | None = None) -> None:
        self.path = path
        self.telemetry = CsvTail(telemetry or path / "telemetry.csv")
        self.truth = CsvTail(path / "truth.csv")
        self._faults = TailReader(path / "faults.jsonl")
        self._vision = TailReader(path / "vision.jsonl")
        self.can = CanLogTail(path / "bus.log")

    def poll(self) -> tuple[list[dict], list[dict], list[dict]]:
        """Telemetry, truth and faults."""
        return (_relative(self.telemetry.poll()), _relative(self.truth.poll()),
                _json_lines(self._faults))

    def poll_all(self) -> tuple[list[dict], list[dict], list[dict],
                                list[tuple[float, str, dict[str, Any]]], list[dict]]:
        """``poll``'s three, then the CAN frames and the stereo frames the rig served
        ({"t", "points"}, robot frame): ``Scene.add``'s arguments, in its order."""
        return (*self.poll(), self.can.poll(), _json_lines(self._vision))

    def scenario_name(self) -> str | None:
        """The scenario the run used: ``scenario.txt`` (written at its start) or its
        ``summary.json``."""
        p = self.path / "scenario.txt"
        if p.exists():
            return p.read_text().strip() or None
        try:
            return json.loads((self.path / "summary.json").read_text()).get("scenario")
        except (OSError, ValueError):
            return None


# -- the summary of a serial run (hil run) --------------------------------------------------
#: an unanswered request counts as the deadline in the summary's exchange quantiles
DEADLINE_MS = PERIOD_S * 1000
GATED_KEYS = ("position", "heading", "reopened")


@dataclass
class Tracks:
    """What the trajectory plot draws: (x, y) lists, truth up to the master's end."""

    truth: list[tuple[float, float]] = field(default_factory=list)
    odometry: list[tuple[float, float]] = field(default_factory=list)
    ekf: list[tuple[float, float]] = field(default_factory=list)
    collisions: list[tuple[float, float]] = field(default_factory=list)


def _rows(path: Path) -> list[dict[str, str]]:
    try:
        with path.open(newline="") as f:
            return list(csv.DictReader(f))
    except (OSError, csv.Error):
        return []


def _r(v: float | None, nd: int = 4) -> float | None:
    """Rounded; None for what is not known (NaN: the EKF never started)."""
    if v is None or not math.isfinite(v):
        return None
    return round(v, nd)


def _f(text: str | None) -> float | None:
    try:
        return float(text) if text not in (None, "") else None  # type: ignore[arg-type]
    except ValueError:
        return None


def as_built(scenario: Any) -> dict[str, float]:
    """The scenario's robot as built: what its sensors and wheels get wrong (the EKF's
    assumptions are the summary's ``sensors``; these are the emulated truth's)."""
    e, pos, cmp_ = (scenario.data["errors"], scenario.data["sensors"]["position"],
                    scenario.data["sensors"]["compass"])
    return {"position_scale_error_fwd": pos["scale_error"] + pos["scale_error_fwd"],
            "position_scale_error_lat": pos["scale_error"] + pos["scale_error_lat"],
            "position_max_speed_m_s": pos["max_speed_m_s"],
            "compass_bias_deg": cmp_["bias_deg"], "compass_hard_iron_deg": cmp_["hard_iron_deg"],
            "compass_soft_iron_deg": cmp_["soft_iron_deg"],
            "wheel_diameter_left": e["wheel_diameter_left"],
            "wheel_diameter_right": e["wheel_diameter_right"], "track_width": e["track_width"],
            "slip_sigma": e["slip_sigma"]}


def summarise(out: Path, scenario_name: str, goal: tuple[float, float] | None, res: Any,
              failure: str | None = None, robot: dict[str, float] | None = None,
              cpu: dict[str, float] | None = None) -> tuple[dict[str, Any], Tracks]:
    """``hil run``'s summary from the run folder and the master's result, however the run
    ended: before the rig started (``res`` None), before the EKF started (its figures
    None), with a telemetry or a truth file short or missing.  Every key is always there;
    what the run did not reach is None (or 0 for counts).  Never raises on what it
    reads.  ``cpu``: the rig's and the master's CPU over the run, where it was measured."""
    tel = _rows(out / "telemetry.csv")
    rows = _rows(out / "truth.csv")
    truth: list[tuple[float, float, float]] = []
    coll: list[tuple[float, float]] = []
    contacts: list[dict[str, Any]] = []  # each contact's record, once it ended
    starts: list[tuple[float, str, float, float]] = []
    for r in rows:
        t, x, y = _f(r.get("t_monotonic")), _f(r.get("x_m")), _f(r.get("y_m"))
        if t is None or x is None or y is None:
            continue
        ev = r.get("event")
        if ev and str(ev).startswith("contact:"):
            with contextlib.suppress(ValueError):
                contacts.append(json.loads(str(ev)[len("contact:"):]))
        elif ev:
            coll.append((x, y))
            starts.append((t, str(ev).partition(":")[2], x, y))
        else:
            truth.append((t, x, y))
    t_end = res.t_end if res is not None else (truth[-1][0] if truth else 0.0)
    truth_run = [r for r in truth if r[0] <= t_end + 0.05] or truth
    tx = ty = None
    if truth_run:
        _, tx, ty = min(truth_run, key=lambda r: abs(r[0] - t_end))
    path = sum(math.hypot(b[1] - a[1], b[2] - a[2])
               for a, b in zip(truth_run, truth_run[1:], strict=False))
    exch = [_f(r.get("com1_ms")) or DEADLINE_MS for r in tel]
    exch2 = [_f(r.get("com2_ms")) or DEADLINE_MS for r in tel]

    def xy(kx: str, ky: str) -> list[tuple[float, float]]:
        pts = [(_f(r.get(kx)), _f(r.get(ky))) for r in tel]
        return [(a, b) for a, b in pts if a is not None and b is not None]

    tracks = Tracks([(r[1], r[2]) for r in truth_run], xy("odo_x_m", "odo_y_m"),
                    xy("ekf_x_m", "ekf_y_m"), coll)

    def err(est: Any) -> float | None:
        if est is None or tx is None or ty is None:
            return None
        return _r(math.hypot(est[0] - tx, est[1] - ty))

    com1: dict[str, Any] = dict(res.com1) if res is not None else {}
    com2: dict[str, Any] = dict(res.com2) if res is not None else {}
    gated = {k: 0 for k in GATED_KEYS}
    if res is not None:
        gated.update(res.ekf_gated)

    def q(v: list[float], p: float) -> float | None:
        return round(quantile(v, p), 3) if v else None

    reason = res.reason if res is not None else "not started"
    if failure is not None:
        reason = f"error: {failure}"
    summary = {
        "scenario": scenario_name,
        "goal_reached": bool(res.goal_reached) if res is not None else False,
        "reason": reason,
        "collisions": len(coll),
        "contacts": _contacts(contacts, starts, tel),
        "stalls": getattr(res, "stalls", 0) if res is not None else 0,
        "time_s": _r(res.time_s, 3) if res is not None else 0.0,
        "path_length_m": round(path, 4),
        "final_goal_distance_m": (_r(math.hypot(tx - goal[0], ty - goal[1]))
                                  if goal and tx is not None and ty is not None else None),
        "final_error_odometry_m": err(res.odometry if res is not None else None),
        "final_error_ekf_m": err(res.ekf if res is not None else None),
        "exchange_ms_p50": q(exch, 0.5),
        "exchange_ms_p99": q(exch, 0.99),
        "com2_exchange_ms_p50": q(exch2, 0.5),
        "com2_exchange_ms_p99": q(exch2, 0.99),
        "missed_periods": res.missed_periods if res is not None else 0,
        "skipped_periods": res.skipped_periods if res is not None else 0,
        "cycles": res.cycles if res is not None else 0,
        "frames": com1.get("frames", 0) + com2.get("frames", 0),
        "checksum_errors": com1.get("checksum_errors", 0) + com2.get("checksum_errors", 0),
        "timeouts": com1.get("timeouts", 0) + com2.get("timeouts", 0),
        "stale": {"com1": com1.get("stale", 0), "com2": com2.get("stale", 0)},
        "implausible": {"com1": com1.get("implausible", 0),
                        "com2": com2.get("implausible", 0)},
        "gated": gated,
        "sensors": dict(res.sensors) if res is not None else {},
        "robot": dict(robot or {}),
        "max_odometry_step_m": _r(res.max_odometry_step_m) if res is not None else 0.0,
        "com1": com1,
        "com2": com2,
        "stop_sent": bool(res.stop_sent) if res is not None else False,
        "cpu": cpu,
        "run_dir": str(out),
    }
    return summary, tracks


def _contacts(done: list[dict[str, Any]], starts: list[tuple[float, str, float, float]],
              tel: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every contact of the run: the rig's record of each (start, end, obstacle, push,
    wheel slip), and a bare one for a contact the rig had no time to close; each with what
    the master saw and chose in the second before it (``before``, from its telemetry)."""
    rows = [dict(r) for r in done]
    for _t, name, x, y in starts[len(done):]:
        rows.append({"obstacle": name, "start_s": None, "end_s": None, "x_m": round(x, 4),
                     "y_m": round(y, 4), "push_m": None, "slip_left_m": None,
                     "slip_right_m": None})
    for row, (t, _name, _x, _y) in zip(rows, starts, strict=False):
        win = [r for r in tel if (tt := _f(r.get("t_monotonic"))) is not None
               and t - 1.0 <= tt <= t]
        seen = [d for r in win if (d := _f(r.get("obstacle_d_m"))) is not None]
        last = win[-1] if win else {}
        row["before"] = {
            "cycles": len(win),
            "cycles_avoiding": sum(1 for r in win if _f(r.get("avoiding"))),
            "nearest_seen_m": round(min(seen), 3) if seen else None,
            "theta_error_deg": _r(_f(last.get("theta_error_deg")), 1) if last else None}
    return rows


def _contact_lines(s: dict[str, Any]) -> list[str]:
    cs = s.get("contacts") or []
    lines = []
    for c in cs[:5]:
        when = ("" if c.get("start_s") is None else
                f" from {c['start_s']:.2f} s to "
                + ("the end" if c.get("end_s") is None else f"{c['end_s']:.2f} s"))
        slip = ("" if c.get("slip_left_m") is None else
                f", wheel slip {c['slip_left_m'] * 100:.1f} / {c['slip_right_m'] * 100:.1f} cm "
                f"(left / right), deepest push {c['push_m'] * 1000:.3f} mm")
        b = c.get("before") or {}
        saw = ("" if not b.get("cycles") else
               "; the second before: " + (f"nearest obstacle seen {b['nearest_seen_m']:.2f} m"
                                         if b.get("nearest_seen_m") is not None
                                         else "no obstacle seen")
               + f", avoiding in {b['cycles_avoiding']} of {b['cycles']} cycles")
        lines.append(f"contact with {c['obstacle']} at ({c['x_m']:.2f}, {c['y_m']:.2f}){when}"
                     f"{slip}{saw}")
    if len(cs) > 5:
        lines.append(f"... and {len(cs) - 5} more contacts (summary.json)")
    if s.get("stalls"):
        lines.append(f"the master detected {s['stalls']} stall(s) (wheels turning, the floor "
                     "still) and backed off")
    return lines


def summary_text(s: dict[str, Any]) -> list[str]:
    """The summary's lines for a person; what the run did not reach is said as such."""
    def mm(v: float | None) -> str:
        return "-" if v is None else f"{v * 1000:.1f} mm"

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f} ms"

    ok = "reached" if s["goal_reached"] else f"NOT reached ({s['reason']})"
    dist = s["final_goal_distance_m"]
    far = "" if dist is None else f", {dist * 100:.1f} cm from the goal (truth)"
    what = f"goal {ok}"
    if s["reason"] == "manoeuvre done":  # an open-loop drive: it has no goal to reach
        what, far = "manoeuvre done", ""
    return [
        f"scenario {s['scenario']}: {what} in {s['time_s']:.1f} s, path "
        f"{s['path_length_m']:.2f} m, {s['collisions']} collisions{far}",
        f"final position error: odometry {mm(s['final_error_odometry_m'])}, "
        f"EKF {mm(s['final_error_ekf_m'])}",
        f"links: {s['frames']} frames, {s['checksum_errors']} checksum errors, "
        f"{s['timeouts']} timeouts, {s['missed_periods']} missed periods; exchange COM1 "
        f"p50 {ms(s['exchange_ms_p50'])} p99 {ms(s['exchange_ms_p99'])}, COM2 p50 "
        f"{ms(s['com2_exchange_ms_p50'])} p99 {ms(s['com2_exchange_ms_p99'])}",
        f"rejected before the estimator: {s['implausible']['com1']} / "
        f"{s['implausible']['com2']} implausible, {s['stale']['com1']} / "
        f"{s['stale']['com2']} stale (COM1 / COM2); EKF gated {s['gated']['position']} "
        f"positions, {s['gated']['heading']} headings; largest odometry step "
        f"{mm(s['max_odometry_step_m'])} a period",
        *_contact_lines(s),
        *_robot_line(s.get("robot") or {}, s.get("sensors") or {}),
        *_cpu_line(s.get("cpu")),
        f"run folder: {s['run_dir']} (telemetry.csv, truth.csv, trajectory.png)",
    ]


def _cpu_line(cpu: dict[str, float] | None) -> list[str]:
    if not cpu:
        return []
    return [f"CPU: rig {cpu['rig_pct']:.1f} % of a core, master {cpu['master_pct']:.1f} % "
            f"(this process), over the {cpu['over_s']:.1f} s from the rig's start to the "
            "master's end"]


def _robot_line(r: dict[str, float], sensors: dict[str, Any]) -> list[str]:
    if not r:
        return []
    track = (f", tracking up to {r['position_max_speed_m_s']:.3f} m/s"
             if r["position_max_speed_m_s"] else ", no tracking limit")
    assumes = ""
    if "position_scale_accuracy" in sensors and "compass_accuracy_deg" in sensors:
        assumes = (f" (the EKF assumes {sensors['position_scale_accuracy']:.1%} and "
                   f"{sensors['compass_accuracy_deg']:g} deg)")
    return [f"robot as built: position sensor scale {r['position_scale_error_fwd']:+.1%} "
            f"forward, {r['position_scale_error_lat']:+.1%} sideways{track}; compass bias "
            f"{r['compass_bias_deg']:g} deg, residuals {r['compass_hard_iron_deg']:g} and "
            f"{r['compass_soft_iron_deg']:g} deg{assumes}"]


# -- the CAN platform's run (hil run --can) ---------------------------------------------------
def write_can_folder(out: Path, scenario: Any, res: Any, rig: Any, bus_log: str
                     ) -> tuple[dict[str, Any], Tracks]:
    """truth.csv and telemetry.csv (the navigation module's NAV_POSE) of a CAN run, and its
    summary.  CAN frames carry a CRC the controller checks in hardware: what reaches the
    master wrong is a frame of a length its id does not have (``wrong_dlc``) or an id the
    DBC does not know (``unknown_id``)."""
    sim = rig.sim
    with (out / "truth.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "x_m", "y_m", "theta_rad"])
        w.writerows(sim.truth)
    with (out / "telemetry.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "nav_x_m", "nav_y_m", "nav_theta_rad"])
        w.writerows(res.poses)
    tx, ty, _ = sim.pose()
    cx, cy = sim.point_c()  # the goal is judged at C, as the paper defines it
    g = scenario.data["goal"]
    nav = res.poses[-1] if res.poses else (0, float("nan"), float("nan"), 0)
    summary = {
        "scenario": scenario.name, "goal_reached": res.goal_reached, "reason": res.reason,
        "collisions": len(sim.collisions),
        "contacts": [c.as_dict() for c in sim.collisions], "time_s": round(res.time_s, 3),
        "path_length_m": round(sim.path_length_m, 4),
        "final_goal_distance_m": round(math.hypot(cx - g["x_m"], cy - g["y_m"]), 4),
        "final_error_odometry_m": _r(math.hypot(nav[1] - tx, nav[2] - ty)),
        "final_error_ekf_m": None,  # the CAN master uses the navigation module's pose
        "exchange_ms_p50": None, "exchange_ms_p99": None,  # no serial exchanges on CAN
        "missed_periods": res.missed_periods,
        "wrong_dlc": res.wrong_dlc, "unknown_id": res.unknown_id,
        "timeouts": len(res.lost_nodes),
        "reaction_ms_p50": round(quantile(res.reaction_ms, 0.5), 3) if res.reaction_ms
        else None,
        "line_distance_max_m": round(max((d for _, d in res.z_distance_m), default=0.0), 4),
        "bus_log": bus_log, "run_dir": str(out),
    }
    tracks = Tracks([(x, y) for _, x, y, _ in sim.truth], [(x, y) for _, x, y, _ in res.poses],
                    [], [(c.x_m, c.y_m) for c in sim.collisions])
    return summary, tracks

"""What a run looks like in Rerun: the world, the time series, the links.

``Scene`` turns a run folder's rows (``tools.harness.runfolder``) into Rerun entities on one
timeline, ``t`` (seconds since the run's first row):

- ``world/``: the obstacles and the goal (static), the stereo camera's points
  (``world/stereo``, from the rig's ``vision.jsonl``), the truth (``world/truth``), the
  odometry and EKF estimates (``world/odometry``, ``world/ekf/pose``: one point per
  telemetry row), the EKF's heading and its 2-sigma covariance ellipse, the obstacle the
  master sees and the heading its avoidance chose; the layout shows the truth and the two
  estimates with their whole history up to the time cursor, so the paths grow as the
  robot moves (and ``world/paths/*`` holds each whole path once the run is over);
- ``series/``: the wheel commands and PWM duties, heading (compass as measured, EKF,
  truth), the position errors against the truth, the controller's inputs;
- ``links/``: per port the exchange time, with the 13.0 / 10.7 ms wire floors and the
  20 ms deadline drawn, a marker at every timeout and every checksum error, and
  ``links/events``: link down/up,
  checksum errors, sensor flags and every injected fault from the fault log.

A run without a truth (``hil master`` against real boards) has no truth and no errors:
the view shows what the master knows.  The CAN platform's run (``hil run --can``) is
drawn from its frames (``bus.log``): NAV_POSE as the estimate (``world/nav``), DRIVE_CMD
as the wheel commands, the eight sonars as rays from the robot (``world/sonar``),
DRIVE_FB's watchdog bit and DRIVE_CMD's enable as events; its truth once the run has
written it.
"""

from __future__ import annotations

import bisect
import math
from pathlib import Path
from typing import Any

import numpy as np

from protocols import icd
from protocols.icd import PERIOD_S, SONAR_BEARINGS_DEG
from protocols.numeric import wrap_pi

#: the wire's floor of each exchange: request and reply bytes at T_byte, plus the default
#: firmware turnaround (13.0 and 10.72 ms at 9600 baud)
FLOOR_MS = {"com1": ((icd.COMMAND_LEN + icd.REPLY_LEN) * icd.t_byte()
                     + icd.FW_LATENCY_BOARD1_S) * 1000,
            "com2": ((1 + icd.BOARD2_REPLY_LEN["all"]) * icd.t_byte()
                     + icd.FW_LATENCY_BOARD2_S) * 1000}
DEADLINE_MS = PERIOD_S * 1000
TRUTH_EVERY = 5  # truth rows are 10 ms apart: one point in 5 (20 Hz)
COLOURS = {"truth": (60, 60, 60), "odometry": (214, 39, 40), "ekf": (31, 119, 180),
           "nav": (31, 119, 180),
           "goal": (44, 160, 44), "obstacle": (140, 86, 75), "avoid": (255, 127, 14)}


def up(x: float, y: float) -> list[float]:
    """A world point as the 2-D view draws it: Rerun's 2-D views put y down, as in an
    image; the world's y points north, up."""
    return [x, -y]


def ups(points: Any) -> list[list[float]]:
    return [up(float(x), float(y)) for x, y in points]


def _circle(x: float, y: float, r: float, n: int = 48) -> list[list[float]]:
    a = np.linspace(0, 2 * np.pi, n)
    return np.column_stack([x + r * np.cos(a), y + r * np.sin(a)]).tolist()


def ellipse(cx: float, cy: float, sxx: float, syy: float, sxy: float, k: float = 2.0,
            n: int = 40) -> list[list[float]]:
    """The k-sigma ellipse of a 2x2 covariance, as a closed strip."""
    vals, vecs = np.linalg.eigh(np.array([[sxx, sxy], [sxy, syy]]))
    vals = np.sqrt(np.maximum(vals, 0.0)) * k
    a = np.linspace(0, 2 * np.pi, n)
    pts = vecs @ np.vstack([vals[0] * np.cos(a), vals[1] * np.sin(a)])
    return np.column_stack([cx + pts[0], cy + pts[1]]).tolist()


class Scene:
    """Logs a run into a Rerun recording stream; feed it with ``add`` as rows arrive."""

    def __init__(self, rec: Any, scenario: Any | None = None) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.t0: float | None = None
        self.truth: list[tuple[float, float, float, float]] = []  # t (s, run), x, y, theta
        self._truth_seen = 0
        self._pending: list[dict] = []  # telemetry rows waiting for the truth to pass them
        self._paths: dict[str, list[list[float]]] = {"truth": [], "odometry": [], "ekf": []}
        self._sonar = [0.0] * 8
        self.poses = 0  # telemetry rows logged (one EKF pose each)
        self._last_t = -1.0
        self._flags: dict[str, bool] = {}
        self._cols: dict[str, tuple[list[float], list[Any]]] = {}
        self._floors_logged = False
        self._can = False
        self._last_pose: tuple[float, float, float] | None = None  # the EKF's, latest
        self._bad: dict[str, float] = {}  # checksum errors so far, per port
        self._nav: tuple[float, float, float] | None = None
        self._nav_rows: list[tuple[float, float, float]] = []
        self._enabled = True
        self._wdt = False
        self._down = {"com1": False, "com2": False}
        self._static(scenario)

    # -- helpers ---------------------------------------------------------------------
    def _log(self, path: str, what: Any, static: bool = False) -> None:
        self.rr.log(path, what, static=static, recording=self.rec)

    def _col(self, path: str, t: float, value: Any) -> None:
        """One row of a per-row entity, sent with the others of its poll in one columnar
        call (``flush``): a tenth of the per-row calls' work, which the real-time processes
        on the other core felt (docs/architecture.md)."""
        ts, vs = self._cols.setdefault(path, ([], []))
        ts.append(t)
        vs.append(value)

    def flush(self) -> None:
        rr = self.rr
        for path, (ts, vs) in self._cols.items():
            if not ts:
                continue
            if isinstance(vs[0], list):  # a 2-D position
                cols = rr.Points2D.columns(positions=np.asarray(vs, dtype=float))
            else:
                cols = rr.Scalars.columns(scalars=np.asarray(vs, dtype=float))
            rr.send_columns(path, indexes=[rr.TimeColumn("t", duration=np.asarray(ts))],
                            columns=cols, recording=self.rec)
            ts.clear()
            vs.clear()

    def _at(self, t: float) -> None:
        self.rr.set_time("t", duration=t, recording=self.rec)

    def _rel(self, t_monotonic: float) -> float:
        if self.t0 is None:
            self.t0 = t_monotonic
        return t_monotonic - self.t0

    def _static(self, scenario: Any | None) -> None:
        rr = self.rr
        series = {
            "series/command/v_right_pct": "right wheel %", "series/command/v_left_pct":
            "left wheel %", "series/pwm/pwm1": "PWM1 (left)", "series/pwm/pwm2": "PWM2 (right)",
            "series/heading/compass_deg": "compass (as measured)",
            "series/heading/ekf_deg": "EKF", "series/heading/truth_deg": "truth",
            "series/error/odometry_mm": "odometry", "series/error/ekf_mm": "EKF",
            "series/inputs/theta_error_deg": "theta_error (deg)",
            "series/inputs/goal_distance_m": "distance to the goal (m)",
            "links/com1/exchange_ms": "COM1 exchange", "links/com2/exchange_ms": "COM2 exchange",
            "links/com1/floor_ms": "COM1 wire floor 13.0 ms",
            "links/com2/floor_ms": "COM2 wire floor 10.7 ms",
            "links/deadline_ms": "20 ms deadline"}
        for path, name in series.items():
            self._log(path, rr.SeriesLines(names=name), static=True)
        for path, colour, radius in (("world/truth", COLOURS["truth"], 0.012),
                                     ("world/odometry", COLOURS["odometry"], 0.008),
                                     ("world/ekf/pose", COLOURS["ekf"], 0.01)):
            self._log(path, rr.Points2D.from_fields(radii=radius, colors=colour), static=True)
        for port in ("com1", "com2"):
            self._log(f"links/{port}/timeout", rr.SeriesPoints(
                names=f"{port.upper()} timeout", markers="cross", marker_sizes=4.0,
                colors=(214, 39, 40)), static=True)
            self._log(f"links/{port}/checksum_error", rr.SeriesPoints(
                names=f"{port.upper()} checksum error", markers="diamond", marker_sizes=5.0,
                colors=(148, 103, 189)), static=True)
        if scenario is None:
            return
        d = scenario.data
        for i, ob in enumerate(d.get("obstacles", [])):
            name = ob.get("name") or f"{ob['type']}{i}"
            if ob["type"] == "circle":
                strip = _circle(ob["x_m"], ob["y_m"], ob["radius_m"])
            elif ob["type"] == "polygon":
                strip = [list(p) for p in ob["points_m"]] + [list(ob["points_m"][0])]
            else:
                strip = [list(ob["from_m"]), list(ob["to_m"])]
            self._log(f"world/obstacles/{name}", rr.LineStrips2D(
                [ups(strip)], colors=COLOURS["obstacle"], radii=0.01, labels=name), static=True)
        g = d.get("goal")
        if g:
            self._log("world/goal", rr.Points2D([up(g["x_m"], g["y_m"])], radii=g["tolerance_m"],
                                                colors=COLOURS["goal"], labels="goal"),
                      static=True)
        x0, y0, _ = scenario.start
        self._log("world/start", rr.Points2D([up(x0, y0)], radii=0.03, colors=(0, 0, 0)),
                  static=True)

    # -- feeding -----------------------------------------------------------------------
    def add(self, telemetry: list[dict], truth: list[dict], faults: list[dict],
            frames: list[tuple[float, str, dict]] | None = None,
            vision: list[dict] | None = None) -> None:
        for r in truth:
            self._truth_row(r)
        for v in vision or ():
            self._stereo(v)
        if frames:
            self._can = True
        for fr in frames or ():
            self._can_frame(*fr)
        for r in telemetry:
            if self._can and "nav_x_m" in r:
                continue  # the CAN run's pose file repeats its NAV_POSE frames
            self._telemetry_row(r)
        for f in faults:
            self._fault(f)
        self._errors()
        self.flush()

    def finish(self) -> None:
        """The last paths and errors, once every row is in."""
        self._errors(final=True)
        self.flush()
        if self._floors_logged:  # the floors and the deadline: constant lines, end to end
            t = max(self.truth[-1][0] if self.truth else -1.0, self._last_t)
            self._at(t)
            self._constants()
        if self.truth or self.poses:
            self._draw_paths(max(self.truth[-1][0] if self.truth else -1.0, self._last_t))

    def _truth_row(self, r: dict) -> None:
        rr = self.rr
        if r.get("t_monotonic") is None:
            return
        t = self._rel(r["t_monotonic"])
        if str(r.get("event") or "").startswith("contact:"):  # a contact's end and figures
            self._at(t)
            self._log("links/events", rr.TextLog(f"contact ended: {r['event'][8:]}",
                                                 level="WARN"))
            return
        if r.get("event"):
            self._at(t)
            self._log("links/events", rr.TextLog(f"{r['event']} at ({r['x_m']:.2f}, "
                                                 f"{r['y_m']:.2f})", level="ERROR"))
            self._log("world/collisions", rr.Points2D([up(r["x_m"], r["y_m"])], radii=0.04,
                                                      colors=(214, 39, 40)))
            return
        if r.get("theta_rad") is None:
            return
        self.truth.append((t, r["x_m"], r["y_m"], r["theta_rad"]))
        self._paths["truth"].append([r["x_m"], r["y_m"]])
        self._truth_seen += 1
        if self._truth_seen % TRUTH_EVERY == 1:
            self._col("world/truth", t, up(r["x_m"], r["y_m"]))
            self._col("series/heading/truth_deg", t, math.degrees(wrap_pi(r["theta_rad"])))

    def _telemetry_row(self, r: dict) -> None:
        rr = self.rr
        if r.get("t_monotonic") is None:
            return
        t = self._rel(r["t_monotonic"])
        self._last_t = t
        self._at(t)
        if not self._floors_logged:
            self._floors_logged = True
            self._constants()
        ox, oy, ex, ey, eth = (r.get(k) for k in ("odo_x_m", "odo_y_m", "ekf_x_m", "ekf_y_m",
                                                   "ekf_theta_rad"))
        if ox is not None and oy is not None:
            self._col("world/odometry", t, up(ox, oy))
            self._paths["odometry"].append([ox, oy])
        # the arrows, the ellipse and the obstacle: drawn at 10 Hz, the eye needs no more
        drawn = self.poses % 5 == 0
        if ex is not None and ey is not None and eth is not None:
            self._last_pose = (ex, ey, eth)
            self._col("world/ekf/pose", t, up(ex, ey))
            self._paths["ekf"].append([ex, ey])
        if drawn and ex is not None and ey is not None and eth is not None:
            self._log("world/ekf/heading", rr.Arrows2D(
                origins=[up(ex, ey)], vectors=[up(0.25 * math.cos(eth), 0.25 * math.sin(eth))],
                colors=COLOURS["ekf"]))
            if r.get("ekf_sxx_mm2") is not None:
                self._log("world/ekf/covariance", rr.LineStrips2D(
                    [ups(ellipse(ex, ey, r["ekf_sxx_mm2"] * 1e-6, r["ekf_syy_mm2"] * 1e-6,
                                 r["ekf_sxy_mm2"] * 1e-6))],
                    colors=COLOURS["ekf"], radii=0.003))
            self._avoidance(r, ex, ey, eth)
        self.poses += 1
        self._pending.append(r)
        for key, path in (("v_right_pct", "series/command/v_right_pct"),
                          ("v_left_pct", "series/command/v_left_pct"),
                          ("pwm1", "series/pwm/pwm1"), ("pwm2", "series/pwm/pwm2"),
                          ("theta_error_deg", "series/inputs/theta_error_deg"),
                          ("goal_dist_m", "series/inputs/goal_distance_m")):
            if r.get(key) is not None:
                self._col(path, t, r[key])
        if eth is not None:
            self._col("series/heading/ekf_deg", t, math.degrees(eth))
        if r.get("meas_theta_rad") is not None:
            self._col("series/heading/compass_deg", t, math.degrees(r["meas_theta_rad"]))
        for port in ("com1", "com2"):
            if r.get(f"{port}_ok"):
                if r.get(f"{port}_ms") is not None:
                    self._col(f"links/{port}/exchange_ms", t, r[f"{port}_ms"])
            else:
                self._col(f"links/{port}/timeout", t, DEADLINE_MS)
            bad = r.get(f"{port}_checksum_errors")
            if bad is not None:
                if bad > self._bad.get(port, 0):
                    self._col(f"links/{port}/checksum_error", t, DEADLINE_MS + 1.0)
                self._bad[port] = bad
        down = bool(r.get("link_down"))
        for flag, what in (("wdt", "WDT (board I's watchdog stopped the motors)"),
                           ("cerr", "CERR (board I saw a bad checksum)"),
                           ("hdg_invalid", "HDG_INVALID"), ("pos_lost", "POS_LOST")):
            on = bool(r.get(flag))
            if on != self._flags.get(flag, False):  # said when it comes and when it goes
                self._flags[flag] = on
                self._log("links/events", rr.TextLog(what if on else f"{flag.upper()} clear",
                                                     level="WARN" if on else "INFO"))
        if down != self._down["com1"]:
            self._down["com1"] = down
            self._log("links/events", rr.TextLog("a link is down: stop frames"
                                                 if down else "links up again",
                                                 level="ERROR" if down else "INFO"))

    def _can_frame(self, t: float, name: str, f: dict) -> None:
        rr = self.rr
        if self.t0 is None:
            self.t0 = 0.0  # the CAN files and the bus log both count from the rig's start
        if not self._nav_rows and self._nav is None and not self.poses:
            for path, label in (("series/heading/nav_deg", "navigation module (NAV_POSE)"),
                                ("series/command/left_mm_s", "DRIVE_CMD left (mm/s)"),
                                ("series/command/right_mm_s", "DRIVE_CMD right (mm/s)"),
                                ("series/error/nav_mm", "navigation module")):
                self._log(path, rr.SeriesLines(names=label), static=True)
            self._log("world/nav/pose", rr.Points2D.from_fields(radii=0.01,
                                                                colors=COLOURS["ekf"]),
                      static=True)
        self._last_t = max(self._last_t, t)
        if name == "NAV_POSE":
            x, y, th = f["x"] / 1000.0, f["y"] / 1000.0, float(f["theta"])
            self._nav = (x, y, th)
            self._nav_rows.append((t, x, y))
            self.poses += 1
            self._col("world/nav/pose", t, up(x, y))
            self._paths.setdefault("nav", []).append([x, y])
            self._col("series/heading/nav_deg", t, math.degrees(th))
            if self.poses % 5 == 0:
                self._at(t)
                self._log("world/nav/heading", rr.Arrows2D(
                    origins=[up(x, y)], vectors=[up(0.3 * math.cos(th), 0.3 * math.sin(th))],
                    colors=COLOURS["ekf"]))
        elif name == "DRIVE_CMD":
            self._col("series/command/left_mm_s", t, float(f["left_speed"]))
            self._col("series/command/right_mm_s", t, float(f["right_speed"]))
            on = bool(f["enable"])
            if on != self._enabled:
                self._enabled = on
                self._at(t)
                self._log("links/events", rr.TextLog("DRIVE_CMD enable" if on else
                                                     "DRIVE_CMD disable: the drive stops",
                                                     level="INFO" if on else "WARN"))
        elif name == "DRIVE_FB":
            wdt = bool(int(f["status"]) & 1)
            if wdt != self._wdt:
                self._wdt = wdt
                self._at(t)
                self._log("links/events", rr.TextLog(
                    "drive watchdog stop (no DRIVE_CMD for 100 ms)" if wdt
                    else "drive watchdog clear", level="WARN" if wdt else "INFO"))
        elif name in ("SONAR_A", "SONAR_B") and self._nav is not None and name == "SONAR_B":
            x, y, th = self._nav
            self._sonar[4:] = [f[f"range_{i}"] / 1000.0 for i in range(5, 9)]
            vecs, origins = [], []
            for r, b in zip(self._sonar, SONAR_BEARINGS_DEG, strict=True):
                if r > 0:
                    a = th + math.radians(b)
                    origins.append(up(x, y))
                    vecs.append(up(r * math.cos(a), r * math.sin(a)))
            self._at(t)
            self._log("world/sonar", rr.Arrows2D(origins=origins, vectors=vecs,
                                                 colors=COLOURS["avoid"]) if vecs
                      else rr.Clear(recursive=False))
        elif name == "SONAR_A":
            self._sonar[:4] = [f[f"range_{i}"] / 1000.0 for i in range(1, 5)]

    def _stereo(self, v: dict) -> None:
        """A stereo frame's points (robot frame) in the world, placed by the truth's pose
        at its time (the camera sees from where the robot is), else the EKF's."""
        if v.get("t") is None or not v.get("points"):
            return
        t = self._rel(float(v["t"]))
        pts = [p for p in v["points"] if p[0] or p[1]]  # (0, 0, 0): nothing seen
        pose = self._truth_pose(t, clamp=True) or self._last_pose
        self._at(t)
        if not pts or pose is None:
            self._log("world/stereo", self.rr.Clear(recursive=False))
            return
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        self._log("world/stereo", self.rr.Points2D(
            [up(x + px * c - py * s, y + px * s + py * c) for px, py, *_ in pts],
            radii=0.015, colors=(148, 103, 189)))

    def _constants(self) -> None:
        self._log("links/deadline_ms", self.rr.Scalars(DEADLINE_MS))
        for port in ("com1", "com2"):
            self._log(f"links/{port}/floor_ms", self.rr.Scalars(FLOOR_MS[port]))

    def _avoidance(self, r: dict, ex: float, ey: float, eth: float) -> None:
        rr = self.rr
        d, b = r.get("obstacle_d_m"), r.get("obstacle_bearing_deg")
        if d is not None and b is not None:
            a = eth + math.radians(b)
            self._log("world/obstacle_seen", rr.Arrows2D(
                origins=[up(ex, ey)], vectors=[up(d * math.cos(a), d * math.sin(a))],
                colors=COLOURS["obstacle"]))
        else:
            self._log("world/obstacle_seen", rr.Clear(recursive=False))
        if r.get("avoiding") and r.get("theta_error_deg") is not None:
            a = eth - math.radians(r["theta_error_deg"])  # theta_error = theta_r - theta_avoid
            self._log("world/avoidance/heading", rr.Arrows2D(
                origins=[up(ex, ey)], vectors=[up(0.4 * math.cos(a), 0.4 * math.sin(a))],
                colors=COLOURS["avoid"], labels="avoid"))
        else:
            self._log("world/avoidance/heading", rr.Clear(recursive=False))

    def _truth_pose(self, t: float, clamp: bool = False
                    ) -> tuple[float, float, float] | None:
        """The truth's pose (x, y, theta) at ``t``: the first logged at or after it; out of
        the truth's span None, or (``clamp``) its nearest end."""
        if not self.truth:
            return None
        if not clamp and (t > self.truth[-1][0] or t < self.truth[0][0]):
            return None
        i = min(bisect.bisect_left(self.truth, (t,)), len(self.truth) - 1)
        _, x, y, th = self.truth[i]
        return x, y, th

    def _errors(self, final: bool = False) -> None:
        """The position errors of the rows the truth has passed (live, it lags the
        master by up to its 25 ms flush)."""
        if final and self.truth and self._nav_rows:  # the CAN run's truth comes at its end
            for t, x, y in self._nav_rows:
                p = self._truth_pose(t)
                if p is not None:
                    self._col("series/error/nav_mm", t, 1000 * math.hypot(x - p[0], y - p[1]))
            self._nav_rows = []
        if not self.truth:
            if final:
                self._pending.clear()
            return
        keep = []
        for r in self._pending:
            t = r["t_monotonic"] - (self.t0 or 0.0)
            if t > self.truth[-1][0] and not final:
                keep.append(r)
                continue
            p = self._truth_pose(t)
            if p is None:
                continue
            for key, path in (("odo", "series/error/odometry_mm"), ("ekf", "series/error/ekf_mm")):
                ex, ey = r.get(f"{key}_x_m"), r.get(f"{key}_y_m")
                if ex is not None and ey is not None:
                    self._col(path, t, 1000 * math.hypot(ex - p[0], ey - p[1]))
        self._pending = keep

    def _fault(self, f: dict) -> None:
        if f.get("t") is None:
            return
        self._at(self._rel(f["t"]))
        what = ", ".join(f"{k}={v}" for k, v in f.items() if k not in ("t",))
        self._log("links/events", self.rr.TextLog(f"fault: {what}", level="WARN"))

    def _draw_paths(self, t: float) -> None:
        self._at(t)
        for name, pts in self._paths.items():
            if len(pts) > 1:
                self._log(f"world/paths/{name}", self.rr.LineStrips2D(
                    [ups(pts)], colors=COLOURS[name], radii=0.004))


def blueprint() -> Any:
    """The layout: the world on the left, the series and links stacked on the right."""
    import rerun.blueprint as rrb

    trail = rrb.VisibleTimeRange("t", start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    grows: dict[str, Any] = {e: [trail] for e in ("world/truth", "world/odometry", "world/ekf/pose",
                                  "world/nav/pose", "world/collisions")}
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial2DView(name="world", origin="/world",
                          overrides=grows),  # type: ignore[arg-type]
        rrb.Vertical(
            rrb.TimeSeriesView(name="wheel commands (%)", origin="/series/command"),
            rrb.TimeSeriesView(name="heading (deg)", origin="/series/heading"),
            rrb.TimeSeriesView(name="position error (mm)", origin="/series/error"),
            rrb.TimeSeriesView(name="links: exchange (ms)", origin="/links",
                               contents=["/links/com1/**", "/links/com2/**",
                                         "/links/deadline_ms"]),
            rrb.TextLogView(name="events", origin="/links/events"),
        ), column_shares=[3, 2]), collapse_panels=True)


def record(folder: Path, out: Path, scenario: Any | None, name: str, recording_id: str,
           telemetry: Path | None = None) -> Scene:
    """A whole run folder into the recording file ``out`` (``hil view``, and ``--view
    save`` once the run is over)."""
    import rerun as rr

    from tools.harness.runfolder import RunFolder

    rec = rr.RecordingStream("pc104-hil", recording_id=recording_id)
    rec.save(str(out), default_blueprint=blueprint())
    rec.send_recording_name(name)
    sc = Scene(rec, scenario)
    sc.add(*RunFolder(folder, telemetry).poll_all())
    sc.finish()
    rec.flush()
    rec.disconnect()
    return sc

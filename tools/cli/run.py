"""``hil run``: the main job.  The rig (a separate process) and the master on ptys, to the
goal or the time limit; then a summary and a run folder (telemetry.csv, truth.csv,
trajectory.png, summary.json)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from master.program import MasterError
from protocols.errors import ConfigError
from protocols.icd import PERIOD_S
from protocols.link import run as run_loop
from protocols.link.clock import try_realtime_priority
from sim import Scenario
from tools.args import nonneg_float
from tools.cli.master import (
    EXIT_STATUSES,
    add_master_arguments,
    exit_status,
    open_telemetry,
    refuse_ir_controller,
    sensor_specs,
)
from tools.cli.rig import add_rig_arguments, rig_config
from tools.harness.config import master_config_for
from tools.harness.ports import run_master
from tools.harness.rigproc import RigChild, RigError
from tools.report import LiveLine, quantile


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="closed-loop run: rig and master on ptys, summary and plot",
                       epilog=EXIT_STATUSES)
    add_rig_arguments(p)
    add_master_arguments(p)
    p.add_argument("--time-limit", type=nonneg_float, default=None,
                   help="seconds (default: the scenario's duration_s)")
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/<time>-<scenario>)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    from tools.cli.can_args import add_can_arguments
    add_can_arguments(p)
    p.add_argument("--non-adaptive", action="store_true",
                   help="with --can: the nominal line-tracking law instead of the adaptive one")
    p.set_defaults(func=main)


def run_folder(given: str | None, name: str) -> Path:
    """--out DIR (relative to where the user stands), or ./runs/<time>-<name>; created, or
    a usage error.  Never inside the installed package."""
    out = Path(given) if given else \
        Path.cwd() / "runs" / (time.strftime("%Y%m%d-%H%M%S") + f"-{name}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out}: {e.strerror}") from None
    return out


def main(args: argparse.Namespace) -> int:
    """Exit status: 0 at the goal, 1 on a runtime failure, 2 on a usage error, 3 at the
    time limit (130 when stopped by SIGINT); the summary is printed however it ends."""
    if args.can:
        if args.sensor:
            raise ConfigError("--sensor sets the serial robot's compass and position sensor "
                              "(the EKF's R); the CAN platform has neither")
        from tools.cli.can import run_main
        return run_main(args)
    refuse_ir_controller(args.controller)
    sensors = sensor_specs(args)  # a mistake in --sensor is said before a port opens
    cfg_rig = rig_config(args)  # validates scenario, faults (exit 2 before anything starts)
    scenario = cfg_rig.scenario
    if scenario.goal is None:
        raise ConfigError(f"scenario {scenario.name} has no [goal]")
    if args.view:
        from tools.view.live import check_mode
        check_mode(args.view)  # the extra installed, a display for the native viewer
    out = run_folder(args.out, scenario.name)
    # for hil view of this folder later: the scenario that drew its world
    (out / "scenario.txt").write_text(str(Path(scenario.source).resolve()) + "\n")
    tel_path = out / "telemetry.csv"
    tel = open_telemetry(str(tel_path), line_buffered=bool(args.view))
    if not args.json:
        print(f"hil run: scenario {scenario.name}, run folder {out}", file=sys.stderr)
    # the rig runs where the user stands: every path it gets is absolute
    rig_args = ["--scenario", str(Path(scenario.source).resolve()),
                "--truth", str((out / "truth.csv").resolve()),
                "--vision-log", str((out / "vision.jsonl").resolve()),
                # every frame both ways, as the boards' side of the wire saw it (hil export
                # --mcap carries them; Wireshark reads them with our dissector)
                "--pcap", str((out / "frames.pcapng").resolve()),
                "--baud", str(args.baud),
                "--fw-latency-ms", ",".join(str(v * 1000) for v in args.fw_latency_ms),
                "--fault-seed", str(args.fault_seed), "--adapter", args.adapter]
    if args.seed is not None:
        rig_args += ["--seed", str(args.seed)]
    for f in args.fault:
        rig_args += ["--fault", f]
    rig_args += ["--fault-log", str(Path(args.fault_log or out / "faults.jsonl").resolve())]
    res: Any = None
    failure: str | None = None
    view = None
    rig = RigChild(*rig_args)
    try:
        with rig:
            if args.view:
                from tools.view.live import LiveView
                view = LiveView(out, args.view, str(Path(scenario.source).resolve()),
                                f"hil run {scenario.name}")
                if view.url and not args.json:
                    print(f"hil run: viewer: {view.url}", file=sys.stderr, flush=True)
            progress = _Progress(not args.json)
            line = LiveLine("hil run", lambda: "",
                            enabled=False if (args.quiet or args.json) else None)
            if line.enabled:
                progress.log = line.say  # type: ignore[method-assign]
            limit = {} if args.time_limit is None else {"time_limit_s": args.time_limit}
            cfg = master_config_for(scenario, avoidance=args.avoidance, min_duty=args.min_duty,
                                    give_up_s=args.give_up_s, telemetry=tel,
                                    log=progress.log, controller=args.controller,
                                    baud=args.baud, sensors=sensors, **limit)
            try_realtime_priority()
            from master.kernels import defer_compilation
            defer_compilation()
            info = rig.info
            res = run_loop(lambda: run_master(cfg, info["com1"], info["com2"], info["vision"],
                                              args.baud, args.pcap,
                                              watch=line.watch if line.enabled else None))
    except MasterError as e:
        res, failure = e.result, str(e)
    except RigError as e:
        failure = str(e)
    finally:
        tel.close()  # type: ignore[union-attr]
    if res is not None:
        summary = summarise(out, scenario, res)
        if failure is not None:
            summary["reason"] = f"error: {failure}"
    else:
        summary = {"scenario": scenario.name, "goal_reached": False,
                   "reason": f"error: {failure}", "run_dir": str(out)}
    if view is not None and args.view != "web":  # web: after the summary (it waits)
        rec = view.stop()
        summary["recording"] = str(rec) if rec else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if failure is not None:
        print(f"hil run: error: {failure}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary), flush=True)
    elif res is not None:
        print_summary(summary)
        if summary.get("recording"):
            print(f"recording: {summary['recording']} (hil view {out})")
    if view is not None and args.view == "web":
        view.stop()
    return exit_status(res, failure)


class _Progress:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def log(self, msg: str) -> None:
        if self.enabled:
            print(f"hil run: {msg}", file=sys.stderr, flush=True)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _truth_at(truth: list[tuple[float, float, float, float]], t: float) -> tuple[float, float]:
    best = min(truth, key=lambda r: abs(r[0] - t))
    return best[1], best[2]


DEADLINE_MS = PERIOD_S * 1000


def summarise(out: Path, scenario: Scenario, res: Any) -> dict[str, Any]:
    tel = _read_csv(out / "telemetry.csv")
    rows = _read_csv(out / "truth.csv")
    truth = [(float(r["t_monotonic"]), float(r["x_m"]), float(r["y_m"]), float(r["theta_rad"]))
             for r in rows if not r["event"]]
    coll = [(float(r["x_m"]), float(r["y_m"])) for r in rows if r["event"]]
    t_end = res.t_end
    truth_run = [r for r in truth if r[0] <= t_end + 0.05]
    tx, ty = _truth_at(truth_run or truth, t_end)
    path = sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(truth_run, truth_run[1:],
                                                                     strict=False))
    gx, gy = scenario.goal  # type: ignore[misc]
    # every request counts: one with no good reply by the deadline counts as the deadline, so
    # the quantiles are of what the control loop saw (with many timeouts, a lower bound), not
    # of the replies that survived (``com1``/``com2`` keep those: answered exchanges only)
    exch = [float(r["com1_ms"]) if r["com1_ms"] else DEADLINE_MS for r in tel]
    exch2 = [float(r["com2_ms"]) if r["com2_ms"] else DEADLINE_MS for r in tel]
    odo = [(float(r["odo_x_m"]), float(r["odo_y_m"])) for r in tel]
    ekf = [(float(r["ekf_x_m"]), float(r["ekf_y_m"])) for r in tel]
    from tools.experiments.plot import (
        trajectory_png,  # matplotlib: 0.3 s, not for every hil command
    )
    trajectory_png(str(out / "trajectory.png"), scenario, [(r[1], r[2]) for r in truth_run],
                   odo, ekf, coll,
                   f"{scenario.name}: {'goal reached' if res.goal_reached else res.reason} "
                   f"in {res.time_s:.1f} s")
    fin_goal = math.hypot(tx - gx, ty - gy)
    return {
        "scenario": scenario.name,
        "goal_reached": bool(res.goal_reached),
        "reason": res.reason,
        "collisions": len(coll),
        "time_s": round(res.time_s, 3),
        "path_length_m": round(path, 4),
        "final_goal_distance_m": round(fin_goal, 4),
        "final_error_odometry_m": round(math.hypot(res.odometry[0] - tx,
                                                   res.odometry[1] - ty), 4),
        "final_error_ekf_m": round(math.hypot(res.ekf[0] - tx, res.ekf[1] - ty), 4),
        "exchange_ms_p50": round(quantile(exch, 0.5), 3),
        "exchange_ms_p99": round(quantile(exch, 0.99), 3),
        "com2_exchange_ms_p50": round(quantile(exch2, 0.5), 3),
        "com2_exchange_ms_p99": round(quantile(exch2, 0.99), 3),
        "missed_periods": res.missed_periods,
        "skipped_periods": res.skipped_periods,
        "cycles": res.cycles,
        "frames": res.com1["frames"] + res.com2["frames"],
        "checksum_errors": res.com1["checksum_errors"] + res.com2["checksum_errors"],
        "timeouts": res.com1["timeouts"] + res.com2["timeouts"],
        "stale": {"com1": res.com1["stale"], "com2": res.com2["stale"]},
        "implausible": {"com1": res.com1["implausible"], "com2": res.com2["implausible"]},
        "gated": dict(res.ekf_gated),
        "sensors": dict(res.sensors),
        "max_odometry_step_m": round(res.max_odometry_step_m, 4),
        "com1": res.com1,
        "com2": res.com2,
        "stop_sent": res.stop_sent,
        "run_dir": str(out),
    }


def print_summary(s: dict[str, Any]) -> None:
    ok = "reached" if s["goal_reached"] else f"NOT reached ({s['reason']})"
    print(f"scenario {s['scenario']}: goal {ok} in {s['time_s']:.1f} s, path "
          f"{s['path_length_m']:.2f} m, {s['collisions']} collisions, "
          f"{s['final_goal_distance_m'] * 100:.1f} cm from the goal (truth)")
    print(f"final position error: odometry {s['final_error_odometry_m'] * 1000:.1f} mm, "
          f"EKF {s['final_error_ekf_m'] * 1000:.1f} mm")
    print(f"links: {s['frames']} frames, {s['checksum_errors']} checksum errors, "
          f"{s['timeouts']} timeouts, {s['missed_periods']} missed periods; exchange COM1 "
          f"p50 {s['exchange_ms_p50']:.2f} ms p99 {s['exchange_ms_p99']:.2f} ms, COM2 p50 "
          f"{s['com2_exchange_ms_p50']:.2f} ms p99 {s['com2_exchange_ms_p99']:.2f} ms")
    print(f"rejected before the estimator: {s['implausible']['com1']} / "
          f"{s['implausible']['com2']} implausible, {s['stale']['com1']} / "
          f"{s['stale']['com2']} stale (COM1 / COM2); EKF gated {s['gated']['position']} "
          f"positions, {s['gated']['heading']} headings; largest odometry step "
          f"{s['max_odometry_step_m'] * 1000:.1f} mm a period")
    print(f"run folder: {s['run_dir']} (telemetry.csv, truth.csv, trajectory.png)")

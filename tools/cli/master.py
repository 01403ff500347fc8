"""``hil master``: the PC104 program against any pair of ports (ptys, /dev/ttyS*, URLs)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import IO, Any

from master.program import MasterConfig, MasterError, MasterResult
from master.sensors import SensorSpecs
from protocols.errors import ConfigError
from protocols.link import run
from protocols.link.clock import try_realtime_priority
from tools.args import key_value, nonneg_float, point, positive_int
from tools.harness.ports import run_master
from tools.report import LiveLine

EXIT_STATUSES = ("exit status: 0 goal reached, 1 runtime failure (a link lost, a port "
                 "missing), 2 usage error, 3 time limit, 130 stopped (SIGINT, SIGTERM)")


def controller_name(text: str) -> str:
    from master.controllers import CONTROLLERS
    if text not in CONTROLLERS:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r}; known: "
                                         f"{', '.join(CONTROLLERS)}")
    return text


def refuse_ir_controller(name: str) -> None:
    from master.controllers import make_controller
    if make_controller(name).needs_ir:
        raise ConfigError(f"--controller {name} needs the nine IR rangers, which the serial "
                          "boards do not carry (ICD); run it with hil experiment ir-navigation")


def add_master_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true",
                   help="no live status line (there is none when stderr is not a terminal)")
    p.add_argument("--telemetry", metavar="FILE", help="write the per-cycle telemetry CSV")
    p.add_argument("--pcap", metavar="FILE",
                   help="capture both ports, as the master sees them, to a pcapng file")
    p.add_argument("--controller", type=controller_name, default="choomuang",
                   help="choomuang (default), it2-t1, it2-it2, ir-nav; ir-flcao needs IR "
                        "rangers, which only the in-process runs of hil experiment have")
    p.add_argument("--avoidance", choices=["tangent", "literal", "off"], default="tangent",
                   help="eqs. 24-26 reading (default tangent; see docs/protocol.md)")
    p.add_argument("--min-duty", type=nonneg_float, default=0.06,
                   help="deadband compensation, fraction of full duty (default 0.06)")
    p.add_argument("--give-up-s", type=nonneg_float, default=3.0,
                   help="exit when a link stays down this long (default 3 s)")
    p.add_argument("--sensor", type=key_value, action="append", default=[],
                   metavar="KEY=VALUE",
                   help="a sensor specification the EKF's R is derived from, as the data "
                        "sheet gives it: compass_resolution_deg (0.1), compass_accuracy_deg "
                        "(1.0), position_counts_per_inch (400), position_scale_accuracy "
                        "(0.02); repeat for several (docs/controllers.md, 'R from the "
                        "specifications')")
    from tools.view.live import add_view_argument
    add_view_argument(p)


def sensor_specs(args: argparse.Namespace) -> SensorSpecs:
    return SensorSpecs().with_values(args.sensor)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("master", help="run the master program against two ports",
                       epilog=EXIT_STATUSES)
    p.add_argument("--com1", help="board I port: pty path, /dev/ttyS0 or URL (required)")
    p.add_argument("--com2", help="board II port (required)")
    p.add_argument("--vision", help="vision source (the rig's Unix socket path); default none")
    p.add_argument("--goal", type=point, metavar="X,Y", help="goal in metres (required)")
    p.add_argument("--start", type=point, default=(0.0, 0.0), metavar="X,Y",
                   help="where the robot stands when the position counters are zeroed")
    p.add_argument("--tolerance", type=nonneg_float, default=0.10, help="goal tolerance (m)")
    p.add_argument("--time-limit", type=nonneg_float, default=120.0, help="seconds")
    p.add_argument("--baud", type=positive_int, default=9600)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_master_arguments(p)
    from tools.cli.can_args import add_can_arguments
    add_can_arguments(p)
    p.add_argument("--non-adaptive", action="store_true",
                   help="with --can: the nominal line-tracking law instead of the adaptive one")
    p.set_defaults(func=main)


def open_telemetry(path: str | None, line_buffered: bool = False) -> IO[str] | None:
    """The telemetry CSV; ``line_buffered`` (a view follows it): every row reaches the file
    as it is written, a write(2) of about 250 bytes a cycle, instead of every 8 KiB."""
    if not path:
        return None
    try:
        return open(path, "w", newline="", buffering=1 if line_buffered else -1)  # noqa: SIM115
    except OSError as e:
        raise ConfigError(f"--telemetry {path}: {e.strerror}") from None


def stderr_log(msg: str) -> None:
    print(f"hil master: {msg}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    if args.can:
        from tools.cli.can import master_main
        return master_main(args)
    missing = [o for o, v in (("--com1", args.com1), ("--com2", args.com2),
                              ("--goal", args.goal)) if v is None]
    if missing:
        raise ConfigError(f"the following arguments are required: {', '.join(missing)}")
    refuse_ir_controller(args.controller)
    sensors = sensor_specs(args)  # a mistake in --sensor is said before a port opens
    view, folder = None, None
    if args.view:  # it follows the telemetry: next to --telemetry, or in a run folder
        from tools.harness.runfolder import new_run_folder
        from tools.view.live import view_folder
        folder, args.telemetry = view_folder(args.view, args.telemetry,
                                             lambda: new_run_folder(None, "master"),
                                             "telemetry.csv")
    tel = open_telemetry(args.telemetry, line_buffered=bool(args.view))
    line = LiveLine("hil master", lambda: "", enabled=False if args.quiet else None)
    if args.view and folder is not None:
        from tools.view.live import LiveView
        view = LiveView(folder, args.view, None, "hil master", telemetry=Path(args.telemetry))
        line.say(f"view: {folder / 'recording.rrd'}"
                 + (f", viewer {view.url}" if view.url else ""))
    cfg = MasterConfig(goal=args.goal, start=args.start, tolerance_m=args.tolerance,
                       time_limit_s=args.time_limit, avoidance=args.avoidance,
                       min_duty=args.min_duty, give_up_s=args.give_up_s, telemetry=tel,
                       log=line.say, controller=args.controller, baud=args.baud,
                       sensors=sensors)
    try_realtime_priority()
    from master.kernels import use_plain_kernels  # numba stays unimported
    use_plain_kernels()
    try:
        res: MasterResult | None = run(lambda: run_master(
            cfg, args.com1, args.com2, args.vision, args.baud, args.pcap,
            watch=line.watch if line.enabled else None))
        failure = None
    except MasterError as e:
        res, failure = e.result, str(e)
    finally:
        if tel is not None:
            tel.close()
    if view is not None and args.view != "web":
        view.stop()
    if failure is not None:
        print(f"hil master: error: {failure}", file=sys.stderr)
    if args.json:
        print(json.dumps(result_json(res, failure)))
    elif res is not None and failure is None:
        where = (f"({res.ekf[0]:.3f}, {res.ekf[1]:.3f}) m" if math.isfinite(res.ekf[0])
                 else "not started")
        print(f"{res.reason} after {res.time_s:.1f} s ({res.cycles} cycles); EKF "
              f"{where}; COM1 {res.com1['frames']} frames, "
              f"{res.com1['timeouts']} timeouts, {res.com1['implausible']} implausible; COM2 "
              f"{res.com2['frames']} frames, {res.com2['timeouts']} timeouts, "
              f"{res.com2['implausible']} implausible, {res.com2['stale']} stale")
    if view is not None and args.view == "web":
        view.stop()
    return exit_status(res, failure)


def exit_status(res: MasterResult | None, failure: str | None) -> int:
    """0 at the goal, 1 on a runtime failure (a port missing included), 3 at the time
    limit, 130 when stopped by SIGINT or SIGTERM (2, a usage error, never gets here)."""
    if failure is not None or res is None:
        return 1
    if res.reason == "stopped":
        return 130
    return 0 if res.goal_reached else 3


def result_json(res: MasterResult | None, failure: str | None = None) -> dict[str, Any]:
    """The master's summary, however the run ended (``failure``: the error's one line)."""
    if res is None:
        return {"goal_reached": False, "reason": f"error: {failure}", "cycles": 0,
                "stop_sent": False}
    def r4(v: float) -> float | None:  # NaN (the EKF never started) is not JSON
        return round(float(v), 4) if math.isfinite(v) else None

    return {"goal_reached": res.goal_reached,
            "reason": f"error: {failure}" if failure else res.reason, "cycles": res.cycles,
            "time_s": round(res.time_s, 3), "missed_periods": res.missed_periods,
            "skipped_periods": res.skipped_periods,
            "ekf": [r4(v) for v in res.ekf],
            "odometry": [r4(v) for v in res.odometry],
            "stale": {"com1": res.com1["stale"], "com2": res.com2["stale"]},
            "implausible": {"com1": res.com1["implausible"], "com2": res.com2["implausible"]},
            "gated": dict(res.ekf_gated),
            "sensors": dict(res.sensors),
            "max_odometry_step_m": round(res.max_odometry_step_m, 4),
            "com1": res.com1, "com2": res.com2, "stop_sent": res.stop_sent}


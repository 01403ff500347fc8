"""``hil view RUN_DIR``: reopen any run folder in Rerun; ``hil export RUN_DIR --mcap FILE``.

``hil view`` opens the folder's ``recording.rrd`` (left by ``--view``) or, for a folder
without one (an older run), builds it from ``telemetry.csv``, ``truth.csv`` and
``faults.jsonl`` by the code that draws a live run.  ``--web`` serves the web viewer on
127.0.0.1 instead of the native one; ``--save FILE`` only writes the recording.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocols.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="reopen a run folder in Rerun (hil run --view's recording, "
                       "or one built from its CSV files)")
    p.add_argument("run_dir", type=Path, help="a run folder (hil run, hil master --view, ...)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--web", action="store_true",
                      help="serve the web viewer on 127.0.0.1 and print its URL")
    mode.add_argument("--save", metavar="FILE", type=Path,
                      help="only write the recording (built anew from the CSV files)")
    p.set_defaults(func=main)
    e = sub.add_parser("export", help="export a run folder for other viewers (MCAP: Foxglove, "
                       "PlotJuggler)")
    e.add_argument("run_dir", type=Path)
    e.add_argument("--mcap", metavar="FILE", type=Path, required=True,
                   help="write the run's telemetry, truth, faults and frames as MCAP")
    e.set_defaults(func=export_main)


def _folder(path: Path) -> Path:
    if not path.is_dir():
        raise ConfigError(f"{path}: not a run folder (no such directory)")
    if not any((path / n).exists() for n in ("telemetry.csv", "truth.csv", "recording.rrd")):
        raise ConfigError(f"{path}: not a run folder (no telemetry.csv, truth.csv or "
                          "recording.rrd in it)")
    return path


def build(folder: Path, out: Path) -> int:
    """The recording of ``folder`` from its CSV files into ``out``; the poses logged."""
    from tools.harness.runfolder import RunFolder
    from tools.view.live import require_rerun
    from tools.view.scene import record

    require_rerun("hil view")
    scenario = None
    name = RunFolder(folder).scenario_name()
    if name:
        from sim import load_scenario
        try:
            scenario = load_scenario(name)
        except ConfigError:
            print(f"hil view: scenario {name!r} not found: no obstacles drawn", file=sys.stderr)
    return record(folder, out, scenario, f"hil view {folder.name}",
                  f"view-{folder.resolve().name}").poses


def main(args: argparse.Namespace) -> int:
    from tools.view.live import Viewer, check_mode, require_rerun

    folder = _folder(args.run_dir)
    require_rerun("hil view")
    if args.save:
        n = build(folder, args.save)
        print(f"hil view: {args.save}: {n} poses")
        return 0
    rrd = folder / "recording.rrd"
    if not rrd.exists():
        n = build(folder, rrd)
        print(f"hil view: built {rrd} from the run's CSV files ({n} poses)", file=sys.stderr)
    if not args.web:
        check_mode("live")
    import signal

    # SIGTERM as Ctrl-C: the viewer, in a session of its own, goes with us either way
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    viewer = Viewer(web=args.web)
    try:
        viewer.send_file(rrd)
        if args.web:
            print(f"hil view: {viewer.web_url} (Ctrl-C to stop)", flush=True)
        viewer.proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


def export_main(args: argparse.Namespace) -> int:
    from tools.view.export import write_mcap

    folder = _folder(args.run_dir)
    counts = write_mcap(folder, args.mcap)
    print(f"hil export: {args.mcap}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0

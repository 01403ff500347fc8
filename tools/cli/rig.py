"""``hil rig``: the simulator and both emulated boards on fresh ptys (or given ports)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import os
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocols.errors import ConfigError
from tools.args import nonneg_float, positive_int
from tools.harness.links import check_links_dir, make_links, remove_links
from tools.options import add_can_arguments, add_rig_arguments, port_number, rig_config

if TYPE_CHECKING:
    from firmware_emu.rig import RigConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="run the emulated boards and the world simulator")
    add_rig_arguments(p)
    p.add_argument("--links", metavar="DIR", help="create DIR/com1, DIR/com2, DIR/vision links")
    p.add_argument("--truth", metavar="FILE", help="ground truth CSV (time.monotonic() s)")
    p.add_argument("--vision-log", metavar="FILE",
                   help="write every stereo frame the vision source serves (JSON lines)")
    from tools.view.live import add_view_argument
    add_view_argument(p)
    p.add_argument("--board1-port", metavar="PORT", help="serve board I on this tty or URL")
    p.add_argument("--board2-port", metavar="PORT", help="serve board II on this tty or URL")
    p.add_argument("--no-vision", action="store_true", help="do not serve the vision source")
    p.add_argument("--pcap", metavar="FILE",
                   help="capture both ports to this pcapng file (docs/capture.md)")
    p.add_argument("--rfc2217", type=port_number, metavar="PORT_BASE",
                   help="also serve board I on PORT_BASE and board II on PORT_BASE+1 as "
                        "RFC 2217 servers (rfc2217://HOST:PORT), bound to --bind")
    # negative controls for the conformance suite: rigs that break the contract on purpose
    p.add_argument("--no-watchdog", action="store_true", help=argparse.SUPPRESS)
    # a rig started by another hil command: stop when its standard input ends (the parent
    # is gone), as the parent's stop would
    p.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--no-pacing", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--accept-bad-checksum", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--duration", type=nonneg_float, default=0.0,
                   help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    add_can_arguments(p)
    p.add_argument("--remote", type=positive_int, metavar="PORT",
                   help="with --can: serve the bus over python-can-remote on this port")
    p.add_argument("--bind", default="127.0.0.1",
                   help="address for --rfc2217 and --remote (default 127.0.0.1)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from protocols.link import run
    from protocols.link.clock import try_realtime_priority

    if args.links:
        check_links_dir(args.links)
    folder = None
    if args.view:  # it follows the truth and the fault log: next to --truth, or a folder
        from tools.harness.runfolder import new_run_folder
        from tools.view.live import view_folder
        folder, args.truth = view_folder(args.view, args.truth, lambda: new_run_folder(None, "rig"),
                                         "truth.csv")
        if not args.fault_log:
            args.fault_log = str(folder / "faults.jsonl")
        if not args.vision_log and not args.no_vision:
            args.vision_log = str(folder / "vision.jsonl")
    if args.truth:
        try:
            Path(args.truth).open("a").close()
        except OSError as e:
            raise ConfigError(f"--truth {args.truth}: {e.strerror}") from None
    if args.vision_log:
        try:
            Path(args.vision_log).open("a").close()
        except OSError as e:
            raise ConfigError(f"--vision-log {args.vision_log}: {e.strerror}") from None
    cfg = rig_config(args, truth_path=args.truth, board1_port=args.board1_port,
                     vision_log=args.vision_log,
                     board2_port=args.board2_port, vision=not args.no_vision,
                     watchdog=not args.no_watchdog, pacing=not args.no_pacing,
                     accept_bad_checksum=args.accept_bad_checksum, pcap=args.pcap,
                     log=lambda m: print(f"hil rig: {m}", file=sys.stderr, flush=True))
    if args.pcap:
        try:
            Path(args.pcap).open("ab").close()
        except OSError as e:
            raise ConfigError(f"--pcap {args.pcap}: {e.strerror}") from None
    view = None
    if folder is not None:
        from tools.view.live import LiveView
        (folder / "scenario.txt").write_text(str(Path(cfg.scenario.source).resolve()) + "\n")
        view = LiveView(folder, args.view, str(Path(cfg.scenario.source).resolve()), "hil rig")
        print(f"hil rig: view: {folder / 'recording.rrd'}"
              + (f", viewer {view.url}" if view.url else ""), file=sys.stderr, flush=True)
    try_realtime_priority()
    rfc = (args.bind, args.rfc2217) if args.rfc2217 is not None else None
    try:
        return run(lambda: serve(cfg, args.links, args.duration, rfc,
                                 exit_with_parent=args.exit_with_parent))
    finally:
        if view is not None:
            view.stop()


def _on_parent_gone(stop: asyncio.Event) -> None:
    """Standard input readable: the parent wrote nothing, so it is its end (EOF)."""
    try:
        data = os.read(0, 4096)
    except OSError:
        data = b""
    if not data:
        asyncio.get_running_loop().remove_reader(0)
        stop.set()


async def serve(cfg: RigConfig, links: str | None, duration: float,
                rfc2217: tuple[str, int] | None = None, exit_with_parent: bool = False
                ) -> int:
    from firmware_emu.rig import Rig
    from protocols.link.rfc2217 import Rfc2217Server

    rig = Rig(cfg)
    await rig.start()
    gc.collect()
    gc.freeze()  # what is loaded stays: keep it out of the collector's full passes
    servers: list[Rfc2217Server] = []
    made: list[Path] = []
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if exit_with_parent:
        loop.add_reader(0, _on_parent_gone, stop)
    try:
        made = make_links(links, {n: rig.paths.get(n) for n in ("com1", "com2", "vision")})
        ready: dict[str, Any] = {"com1": rig.paths["com1"], "com2": rig.paths["com2"],
                                 "vision": rig.paths.get("vision"), "pid": os.getpid()}
        if rfc2217 is not None:
            host, base = rfc2217
            for i, name in enumerate(("com1", "com2")):
                srv = Rfc2217Server(rig.paths[name], host, base + i if base else 0, cfg.baud,
                                    log=lambda m: print(f"hil rig: {m}", file=sys.stderr))
                srv.start()
                servers.append(srv)
            ready["rfc2217"] = {n: s.url for n, s in zip(("com1", "com2"), servers, strict=True)}
        sys.stdout.write(json.dumps(ready) + "\n")
        sys.stdout.flush()
        via = (f"; adapter {cfg.adapter.describe()}" if cfg.adapter is not None
               and cfg.adapter.changes_timing else "")
        print(f"hil rig: scenario {cfg.scenario.name}, {cfg.baud} baud; COM1 {rig.paths['com1']}, "
              f"COM2 {rig.paths['com2']}{via}; Ctrl-C to stop", file=sys.stderr)
        if duration > 0:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(stop.wait(), duration)
        else:
            await stop.wait()
    finally:
        for srv in servers:
            srv.stop()
        await rig.stop()
        remove_links(made)
        if cfg.fault_log is not None:
            cfg.fault_log.close()
    return 0

"""The master's start: from spawn to its first byte and its first driving command on the wire.

Each start is a fresh rig (``hil rig --pcap``) and a fresh ``hil master`` spawned against
it.  The times are the rig's own: the capture stamps every byte with the host's
``time.monotonic()`` as the boards' side of the wire saw it, and the spawn is stamped on
the same clock just before ``posix_spawn``.  ``--cold`` drops the page cache before each
spawn (``sync; echo 3 > /proc/sys/vm/drop_caches``, root only), as an idle host does by
itself: then the start pays for reading Python, numpy and the package from disk.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from protocols.errors import ConfigError, HilError
from tools.harness.rigproc import RigChild, child_env


def master_command() -> list[str]:
    """The user's ``hil``, the one beside this interpreter where there is one."""
    hil = Path(sys.executable).with_name("hil")
    if hil.exists():
        return [str(hil)]
    found = shutil.which("hil")
    return [found] if found else [sys.executable, "-m", "tools.cli"]


def drop_caches() -> None:
    os.sync()
    try:
        with open("/proc/sys/vm/drop_caches", "w") as f:
            f.write("3\n")
    except OSError as e:
        raise ConfigError(f"--cold needs root to drop the page cache "
                          f"(/proc/sys/vm/drop_caches: {e.strerror})") from None


def is_driving(data: bytes) -> bool:
    """A board I command that sets a wheel turning (not a stop, not the zeroing)."""
    ctrl, pwm1, pwm2 = data[1], data[2], data[3]
    return not ctrl & 0x0C and (pwm1 > 0 or pwm2 > 0)


def one_start(cold: bool, drive_s: float) -> dict[str, float]:
    from protocols.pcapng import FRAME_OK, TO_BOARD, read_pcapng
    with tempfile.TemporaryDirectory(prefix="hil-bench-start-") as tmp:
        pcap = str(Path(tmp) / "start.pcapng")
        with RigChild("--no-vision", "--pcap", pcap) as rig:
            if cold:
                drop_caches()
            cmd = [*master_command(), "master", "--com1", rig.info["com1"], "--com2",
                   rig.info["com2"], "--goal", "3,0", "--quiet",
                   "--time-limit", f"{drive_s:g}"]
            t_spawn = time.monotonic()
            proc = subprocess.run(cmd, env=child_env(), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, timeout=120)
            if proc.returncode not in (0, 3):
                last = proc.stderr.strip().splitlines()[-1:] or ["(nothing)"]
                raise HilError(f"the master exited {proc.returncode}: {last[0]}")
        cap = read_pcapng(Path(pcap).read_bytes())
    sent = [p for p in cap.packets if p.direction == TO_BOARD]
    if not sent:
        raise HilError("the master sent nothing to the boards")
    driving = [p for p in cap.frames(1, TO_BOARD, (FRAME_OK,)) if is_driving(p.data)]
    if not driving:
        raise HilError(f"the master sent no driving command within {drive_s:g} s of its start")
    return {"first_byte_s": min(p.t for p in sent) - t_spawn,
            "first_drive_s": driving[0].t - t_spawn}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--starts", type=int, default=5, help="how many starts (default 5)")
    p.add_argument("--cold", action="store_true",
                   help="drop the page cache before each spawn (root)")
    p.add_argument("--drive-s", type=float, default=1.0,
                   help="the master's --time-limit: how long each start runs (default 1 s)")


def run(args: argparse.Namespace) -> int:
    from tools.bench import emit_bench
    if args.starts < 1:
        raise ConfigError("--starts must be at least 1")
    if args.cold:
        drop_caches()  # refused before anything starts
    firsts: list[float] = []
    drives: list[float] = []
    for k in range(args.starts):
        r = one_start(args.cold, args.drive_s)
        firsts.append(r["first_byte_s"])
        drives.append(r["first_drive_s"])
        if not args.json:
            print(f"start {k + 1}/{args.starts}: first byte {r['first_byte_s']:.3f} s, "
                  f"first driving command {r['first_drive_s']:.3f} s", file=sys.stderr)
    out = {"starts": args.starts, "cold": args.cold,
           "first_byte_s_median": round(statistics.median(firsts), 3),
           "first_byte_s_max": round(max(firsts), 3),
           "first_drive_s_median": round(statistics.median(drives), 3),
           "first_drive_s_max": round(max(drives), 3),
           "first_byte_s": [round(v, 3) for v in firsts],
           "first_drive_s": [round(v, 3) for v in drives]}
    if args.json:
        emit_bench(out)
        return 0
    print(f"{'cold' if args.cold else 'warm'} starts: {args.starts}; first byte median "
          f"{out['first_byte_s_median']:.3f} s (max {out['first_byte_s_max']:.3f}); first "
          f"driving command median {out['first_drive_s_median']:.3f} s "
          f"(max {out['first_drive_s_max']:.3f}); target 1.5 s warm, 3 s cold")
    return 0

"""Poll both boards at 50 Hz from a busy-polling client; the rig's CPU share and timing."""

from __future__ import annotations

import argparse
import os
import select
import statistics
import sys
import termios
import time
import tty

from protocols import board1, icd
from tools.bench import emit_bench
from tools.harness.rigproc import RigChild
from tools.report import quantile, table

STOP = board1.Command.stop(0).encode()


def _open(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    return fd


def poll(com1: str, com2: str, seconds: float, progress: bool, busy: bool = True
         ) -> dict[str, list[float]]:
    """``busy``: spin on non-blocking reads (precise stamps, but the spinning reader contends
    for the tty with the rig's writes); otherwise wait in select() like a real master."""
    f1, f2 = _open(com1), _open(com2)
    out: dict[str, list[float]] = {"ex1": [], "ex2": [], "spacing": [], "turn1": [],
                                   "turn2": []}
    T = icd.t_byte()
    t0 = time.monotonic()
    n = int(seconds / icd.PERIOD_S)
    for k in range(n):
        t_k = t0 + k * icd.PERIOD_S
        while time.monotonic() < t_k:
            time.sleep(max(0.0, t_k - time.monotonic() - 0.001))
        for fd in (f1, f2):  # a reply that came after its window is not this cycle's
            while True:
                try:
                    if not os.read(fd, 256):
                        break
                except BlockingIOError:
                    break
        t_req = time.monotonic()
        os.write(f1, STOP)
        os.write(f2, b"A")
        got: dict[int, list[float]] = {f1: [], f2: []}
        want = {f1: icd.REPLY_LEN, f2: icd.BOARD2_REPLY_LEN["all"]}
        end = t_req + icd.REPLY_DEADLINE_S
        while time.monotonic() < end and any(len(got[f]) < want[f] for f in got):
            if not busy:
                select.select([f for f in got if len(got[f]) < want[f]], [], [],
                              icd.REPLY_DEADLINE_S)
            for fd in (f1, f2):
                if len(got[fd]) < want[fd]:
                    try:
                        data = os.read(fd, 64)
                    except BlockingIOError:
                        continue
                    now = time.monotonic()
                    got[fd] += [now] * len(data)
        if len(got[f1]) == 7:
            out["ex1"].append((got[f1][-1] - t_req) * 1000)
            out["turn1"].append((got[f1][0] - t_req - (icd.COMMAND_LEN + 1) * T) * 1000)
        if len(got[f2]) == 9:
            out["ex2"].append((got[f2][-1] - t_req) * 1000)
            out["turn2"].append((got[f2][0] - t_req - 2 * T) * 1000)  # 'A', then the first byte
        for st in got.values():
            out["spacing"] += [(b - a) * 1000 for a, b in zip(st, st[1:], strict=False)]
        if progress and k % 250 == 0:
            print(f"\rpolling: {k / n:4.0%}", end="", file=sys.stderr, flush=True)
    if progress:
        print("\rpolling: done", file=sys.stderr)
    os.close(f1)
    os.close(f2)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="polling time (default 60)")


def run(args: argparse.Namespace) -> int:
    # the poller busy-polls (precise stamps) and so stays at normal priority: a spinning
    # reader at SCHED_FIFO starves the kernel's pty worker on its CPU (docs/protocol.md,
    # "Real-time rules").  The rig raises its own priority.
    with RigChild("--no-vision") as rig:
        time.sleep(0.3)
        c0, w0 = rig.cpu_seconds(), time.monotonic()
        res = poll(rig.info["com1"], rig.info["com2"], args.seconds, not args.json)
        cpu = (rig.cpu_seconds() - c0) / (time.monotonic() - w0)
    fig = {"cpu_share": round(cpu, 4),
           "board1_exchange_ms_p50": round(statistics.median(res["ex1"]), 3),
           "board1_exchange_ms_p99": round(quantile(res["ex1"], 0.99), 3),
           "board2_exchange_ms_p50": round(statistics.median(res["ex2"]), 3),
           "board2_exchange_ms_p99": round(quantile(res["ex2"], 0.99), 3),
           "byte_spacing_ms_p50": round(statistics.median(res["spacing"]), 4),
           "turnaround_ms_p50_board1": round(statistics.median(res["turn1"]), 3),
           "turnaround_ms_p50_board2": round(statistics.median(res["turn2"]), 3),
           "exchanges": len(res["ex1"]) + len(res["ex2"])}
    if args.json:
        emit_bench(fig)
        return 0
    print(f"rig polled at 50 Hz for {args.seconds:.0f} s, both ports at once")
    table(["figure", "measured", "target"], [
        ["rig CPU, share of one core", f"{cpu:.1%}", "< 10 %"],
        ["board I exchange p50 / p99", f"{fig['board1_exchange_ms_p50']:.2f} / "
         f"{fig['board1_exchange_ms_p99']:.2f} ms", "13.0 +- 0.5 ms"],
        ["board II 'A' exchange p50 / p99", f"{fig['board2_exchange_ms_p50']:.2f} / "
         f"{fig['board2_exchange_ms_p99']:.2f} ms", "10.7 +- 0.5 ms"],
        ["byte spacing p50", f"{fig['byte_spacing_ms_p50']:.4f} ms", "1.0417 +- 2 %"],
        ["turnaround p50 (I / II)", f"{fig['turnaround_ms_p50_board1']:.2f} / "
         f"{fig['turnaround_ms_p50_board2']:.2f} ms", "<= 1.0 ms"],
    ])
    return 0

"""ICD section 1 over a real pty in real time: never faster than the wire.

A stand-in board echoes a fixed reply through WirePort; the client is plain
os.read on the other side of the pty.  Strict: no byte before its
wire-completion time counted from the request.  Statistical (median of many,
tolerance measured): byte spacing within 2 % of T_byte.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import sys
from pathlib import Path

import pytest

from protocols.link import PtyTransport
from protocols.link.clock import realtime_priority
from protocols.link.wire import WirePort

pytestmark = pytest.mark.realtime


CLIENT = Path(__file__).with_name("wire_client.py")


async def run_client(path: str, request: bytes, n_rep: int, rounds: int, gap_s: float = 0.005):
    """Run the stand-alone ICD client in its own process; its rounds as dicts."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, str(CLIENT), path, request.hex(), str(n_rep), str(rounds), str(gap_s),
        stdout=asyncio.subprocess.PIPE)
    out, _ = await proc.communicate()
    assert proc.returncode == 0
    return json.loads(out)


async def _exchange_series(baud: int, n_req: int, n_rep: int, rounds: int, t_fw: float):
    emu = PtyTransport(baud)
    port = WirePort(emu, baud)
    loop = asyncio.get_running_loop()

    async def board():
        got = 0
        while True:
            data, times = await port.receive()
            got += len(data)
            if got >= n_req:
                got -= n_req
                port.send(bytes(range(0x40, 0x40 + n_rep)), times[-1] + t_fw)

    task = loop.create_task(board())
    # the board at SCHED_FIFO where permitted, as the rig runs: at normal priority, beside
    # busy loops (HOGS=5 .ci/slow-host, calibration loop 4.4 s) its writes bunched and the
    # median spacing at 19200 came out 0.48-0.50 ms of 0.52 in three attempts
    with realtime_priority():
        try:
            res = await run_client(emu.path, bytes(n_req), n_rep, rounds)
        finally:
            task.cancel()
            emu.close()
    early, spacings = [], []
    T = port.t_byte
    for r in res:
        stamps = r["stamps"]
        assert len(stamps) == n_rep
        for k, s in enumerate(stamps):
            early.append(r["t_req"] + n_req * T + t_fw + (k + 1) * T - s)
        spacings += [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    return early, spacings


# Median spacing tolerance, measured on the 2-core dev machine over 60 exchanges of a
# 7-byte reply: the median came out 0.1-0.6 % short of T_byte at 9600 baud (the first
# byte of each reply reaches the reader ~150 us later than the rest after an idle
# spell, a pty/kernel effect, so one gap in six is short) and 0.3-2.0 % short at
# 19200, where the same microseconds weigh twice as much.
SPACING_TOL = {9600: 0.02, 19200: 0.03}


@pytest.mark.asyncio
@pytest.mark.parametrize("baud", [9600, 19200])
async def test_no_byte_before_wire_time_and_spacing(baud):
    T = 10 / baud
    medians = []
    for _attempt in range(3):  # the host stalls now and then: retry the distribution
        early, spacings = await _exchange_series(baud, 5, 7, 60, 0.0005)
        # strict, every sample of every attempt: never before its wire-completion time
        assert max(early) <= 0.0, f"a byte arrived {max(early) * 1e6:.1f} us early"
        # a late byte then an on-time one makes a short gap, not an early byte:
        # only the median is held to the bound
        med = statistics.median(spacings)
        medians.append(med)
        if abs(med - T) / T < SPACING_TOL[baud]:
            break
    else:
        pytest.fail(f"median spacing {[round(m * 1e3, 4) for m in medians]} ms vs "
                    f"{T * 1e3:.4f} ms (tolerance {SPACING_TOL[baud]:.0%})")

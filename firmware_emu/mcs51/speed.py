"""``python -m firmware_emu.mcs51.speed``: both cores' speed, in clocks of DS89C420 time a
second, on the first 10 of the reference's batches of random sequences; and what a second
of board I's firmware driving (both PWM at 150, 2,000 encoder counts a second on each
wheel, a command every 20 ms) costs the compiled chip, in milliseconds of the host."""

from __future__ import annotations

import random
import statistics
import time

from . import fast
from . import reference as R
from .cpu import Cpu
from .fastcpu import FastCpu
from .regs import CLOCK_HZ, P3


def _board1_driving() -> float:
    """Milliseconds of the host for one second of board I's firmware driving."""
    from protocols import icd
    from protocols.board1 import Command

    from .build import image_path
    from .chip import Chip
    from .ihex import load
    image = load(image_path("board1"))
    chip = Chip(bytes(image.code), limit=image.end, compiled=True)
    chip.run_until(CLOCK_HZ // 10)
    ms, byte = CLOCK_HZ // 1000, round(icd.t_byte() * CLOCK_HZ)
    t0 = time.perf_counter()
    for k in range(1000):
        now = chip.cpu.cycles
        if k % 20 == 0:
            for i, b in enumerate(Command(seq=k // 20 & 0x0F, pwm1=150, pwm2=150).encode()):
                chip.receive(b, now + i * byte)
        if k % 5 == 0:
            chip.pulses(now, 5 * ms, 10, P3, 2)
            chip.pulses(now, 5 * ms, 10, P3, 3)
        chip.run_until(now + ms)
    return (time.perf_counter() - t0) * 1e3


def main() -> int:
    if fast.COMPILED:
        fast.warm_up()
    for compiled in (False, True) if fast.COMPILED else (False,):
        clocks, took = 0, 0.0
        for seed in range(10):
            batch = R.make_batch(random.Random(seed), 200)
            core = (FastCpu if compiled else Cpu)(batch.code, limit=batch.limit)
            t0 = time.perf_counter()
            while core.pc != batch.end:
                if compiled:
                    core.run(core.cycles + 10_000)
                else:
                    core.step()
            took += time.perf_counter() - t0
            clocks += core.cycles
        rate = clocks / took
        print(f"{'compiled path' if compiled else 'Python core'}: {rate / 1e6:.2f} M clocks "
              f"a second ({rate / CLOCK_HZ:.2f} DS89C420s at 11.0592 MHz)")
    if fast.COMPILED:
        took_ms = statistics.median(_board1_driving() for _ in range(5))
        print(f"board I's firmware driving, on the compiled chip: {took_ms:.1f} ms of the "
              "host a second (median of 5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

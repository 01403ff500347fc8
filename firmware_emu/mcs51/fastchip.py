"""The compiled chip: :class:`chip.Chip` with its event loop and peripherals compiled
beside the core, so that a board's wake-ups run without the interpreter.

``Chip.run_until`` is ``fast.run`` in its chip mode: the next event, sleep in idle mode
up to it, interrupts taken as ``Cpu.step`` takes them, the instructions, whose reads and
writes of the chip's SFRs go to the compiled peripherals (``periph``), the events due.
It returns to Python only when the clock reaches the target, when its output is to be
handed on (``out`` nearly full), when a Python read hook must give a value (board II's
compass on P1), and at a fault.

:class:`CompiledChip` has ``Chip``'s interface (the boards use either);
:func:`new_chip` gives it where numba compiles, ``Chip`` elsewhere.  A Python write
hook on a compiled chip's core is refused: its compiled path cannot call one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocols.jit import COMPILED

from . import cpu as C
from . import fast as F
from . import periph as P
from .chip import CLOCK_HZ, Chip
from .cpu import Cpu, CpuFault

OUT_ROWS = 4096
EV_ROWS = 1024


class CompiledChip:
    """``Chip`` compiled: the same interface, its state in arrays (``periph``)."""

    def __init__(self, code: bytes, limit: int | None = None, clock_hz: int = CLOCK_HZ
                 ) -> None:
        self.cpu = Cpu(code, limit=limit, fast=True)
        self.clock_hz = clock_hz
        self.sent: list[tuple[int, int]] = []
        self.port_log: dict[int, list[tuple[int, int]]] = {p: [] for p in C.PORTS}
        self.watchdog_resets: list[int] = []
        cpu = self.cpu
        self._st: np.ndarray = cpu.chip_state
        self._ev = np.zeros((EV_ROWS, 5), dtype=np.int64)
        self._out = np.zeros((OUT_ROWS, 3), dtype=np.int64)
        cpu.chip_out = self._out
        cpu.claim(P.READS, P.WRITES)
        P.power_on(np.frombuffer(cpu.sfr, dtype=np.uint8), self._st, 0)
        f: tuple[Any, ...] = cpu._fast  # type: ignore[assignment]
        self._mem = f[1:9]  # code iram sfr xram pins hooks length clocks
        self._ms = clock_hz // 1000
        self._fresh = False  # AWAKE_AT_END, NEXT_AT_END are what awake(), next_event() say

    # -- time --------------------------------------------------------------------------
    def seconds(self, clock: int) -> float:
        return clock / self.clock_hz

    def clock(self, seconds: float) -> int:
        return int(round(seconds * self.clock_hz))

    # -- state -------------------------------------------------------------------------
    @property
    def idle(self) -> bool:
        return bool(self._st[P.IDLE])

    @property
    def overruns(self) -> int:
        return int(self._st[P.OVERRUNS])

    @property
    def bit_clocks(self) -> float | None:
        b = int(P.bit_clocks(self._mem[2]))
        return float(b) if b else None

    @property
    def baud(self) -> float | None:
        b = self.bit_clocks
        return None if b is None else self.clock_hz / b

    # -- the world ---------------------------------------------------------------------
    def _room(self, n: int) -> None:
        self._fresh = False  # an event to come: the next one may be sooner
        have = self._ev.shape[0]
        need = int(self._st[P.NEV]) + n
        if need > have:
            grown = np.zeros((max(2 * have, need), 5), dtype=np.int64)
            grown[:have] = self._ev
            self._ev = grown

    def set_pin(self, at: int, port: int, bit: int, level: int) -> None:
        self._room(1)
        P.push(self._ev, self._st, max(at, self.cpu.cycles), P.EV_PIN, port << 8 | bit, level)

    def pulse(self, at: int, port: int, bit: int) -> None:
        self._room(1)
        P.push(self._ev, self._st, max(at, self.cpu.cycles), P.EV_PULSE, port << 8 | bit, 0)

    def pulses(self, start: int, span: int, n: int, port: int, bit: int) -> None:
        """``n`` pulses spread evenly over ``span`` clocks from ``start`` (``pulse``'s,
        in one call)."""
        self._room(n)
        if start + span // (n + 1) < self.cpu.cycles:  # pulses in the past: one by one
            for k in range(n):
                self.pulse(start + (k + 1) * span // (n + 1), port, bit)
            return
        P.push_pulses(self._ev, self._st, start, span, n, port, bit)

    def receive(self, byte: int, done_at: int) -> None:
        self._room(1)
        P.push(self._ev, self._st, max(done_at, self.cpu.cycles), P.EV_RX, byte, 0)

    # -- running -----------------------------------------------------------------------
    def run_until(self, target: int, awake: bool = False) -> None:
        """``Chip.run_until``; ``awake``: only while the firmware is awake and has sent
        nothing (``Chip.run_awake``)."""
        cpu, st = self.cpu, self._st
        if cpu._wr:
            raise RuntimeError("a Python write hook on the compiled chip's core: its "
                               f"compiled path cannot call it (SFRs {sorted(cpu._wr)})")
        m = self._mem
        while True:
            cpu.pc, cpu.cycles, why = F.run(
                m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], cpu._lvl, st, self._ev,
                self._out, cpu.pc, cpu.cycles, target, cpu.limit, F.HOLD if cpu._hold else 0,
                True, awake, self._ms)
            cpu._hold = bool(why & F.HOLD)
            st[P.GIVEN] = -1
            self._drain()
            if st[P.FAULT]:
                raise CpuFault(P.FAULTS[int(st[P.FAULT])], pc=int(st[P.FAULTPC]))
            if why & F.SLOW:
                if st[P.ASK] < 0:  # the core's faults: code past the image, opcode 0xA5
                    P._fault(st, P.F_OFF_CODE if cpu.pc >= cpu.limit else P.F_ILLEGAL, cpu.pc)
                    continue
                addr = int(st[P.ASK])  # a Python read hook's value, for one instruction
                st[P.ASK] = -1
                st[P.GIVEN_V] = cpu._rd[addr]()
                st[P.GIVEN] = addr
            elif not why & F.FULL:
                self._fresh = True  # awake() and next_event() known, until an event is pushed
                return

    def run_awake(self, limit: int) -> None:
        """Run while the firmware is awake and has sent nothing, up to clock ``limit``."""
        self.run_until(limit, awake=True)

    def _drain(self) -> None:
        n = int(self._st[P.NOUT])
        if not n:
            return
        for kind, clock, value in self._out[:n].tolist():
            if kind == P.OUT_SENT:
                self.sent.append((value, clock))
            elif kind == P.OUT_WDRESET:
                self.watchdog_resets.append(clock)
            else:
                self.port_log[kind].append((clock, value))
        self._st[P.NOUT] = 0

    def read_sfr(self, addr: int) -> int:
        """What an instruction reading SFR ``addr`` would read now (``Chip.read_sfr``)."""
        self._fresh = False
        if addr in P.READS and addr not in self.cpu._rd:
            v = int(P.read(self._mem[2], self._mem[4], self._st, addr, self.cpu.cycles))
            self._st[P.TOUCHED] = 0
            return v
        return self.cpu.rd(addr)

    def awake(self) -> bool:
        if self._fresh:
            return bool(self._st[P.AWAKE_AT_END])
        return bool(P.awake(self._mem[2], self._mem[4], self._st))

    def tx_done(self) -> int:
        st = self._st
        return int(st[P.TXBUSY]) if st[P.TIAT] < P.NEVER else P.NEVER

    def next_event(self) -> int:
        if self._fresh:
            return int(self._st[P.NEXT_AT_END])
        return int(P.next_event(self._mem[2], self._mem[4], self._st, self._ev,
                                self.cpu.cycles, self.cpu.pc, self._ms))


def new_chip(code: bytes, limit: int | None = None) -> Chip | CompiledChip:
    """The compiled chip where numba compiles it, else the Python one."""
    return CompiledChip(code, limit=limit) if COMPILED else Chip(code, limit=limit)


_warm = False  # warm_up() has run in this process


def fresh_cache() -> bool:
    """Whether the compiled core and chip are yet to be compiled in this process (their
    cache on disk was flushed at import: a fresh clone, or a change to their sources)."""
    return not _warm and bool(FRESH or F.FRESH or P.FRESH)


def warm_up() -> None:
    """Load the compiled chip now (numba's cache, or a compilation the first time), so
    that no board's first byte waits for it."""
    chip = CompiledChip(bytes.fromhex("80FE"), limit=2)  # SJMP $
    chip.pulse(10, C.P3, 2)
    chip.run_until(100)
    chip.run_awake(150)
    chip.next_event()
    chip.awake()
    chip.pulses(200, 100, 2, C.P3, 3)
    global _warm
    _warm = True


FRESH = P.follow_sources(globals(), __name__)  # the cache on disk, against every file's source

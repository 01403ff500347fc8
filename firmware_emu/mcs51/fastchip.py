"""The compiled chip: :class:`chip.Chip` with its event loop and peripherals compiled
beside the core, so that a board's wake-ups run without the interpreter.

:func:`run_until` is ``Chip.run_until`` in numba: the next event, sleep in idle mode up
to it, interrupts taken as ``Cpu.step`` takes them, the instructions on the compiled
path (``fast.run``), whose reads and writes of the chip's SFRs go to the compiled
peripherals (``periph``), the events due.  It returns to Python only when the clock
reaches the target, when its output is to be handed on (``out`` nearly full), when a
Python read hook must give a value (board II's compass on P1), and at a fault.

:class:`CompiledChip` has ``Chip``'s interface (the boards use either);
:func:`new_chip` gives it where numba compiles, ``Chip`` elsewhere.  A Python write
hook on a compiled chip's core is refused: its compiled path cannot call one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.kernel import COMPILED, njit

from . import cpu as C
from . import fast as F
from . import periph as P
from .chip import CLOCK_HZ, Chip
from .cpu import Cpu, CpuFault

DONE, FULL, ASKED, FAULTED = 0, 1, 2, 3
OUT_ROWS = 4096
EV_ROWS = 1024


@njit(cache=True)
def run_until(code: np.ndarray, iram: np.ndarray, sfr: np.ndarray, xram: np.ndarray,
              pins: np.ndarray, hooks: np.ndarray, length: np.ndarray, clocks: np.ndarray,
              lvl: np.ndarray, st: np.ndarray, ev: np.ndarray, out: np.ndarray, pc: int,
              cycles: int, hold: bool, target: int, limit: int, awake: bool, ms: int
              ) -> tuple[int, int, bool, int]:
    """Run the firmware (or sleep in idle) until clock ``target``; (pc, cycles, hold,
    why): DONE, or FULL (``out`` to be emptied), ASKED (``st[ASK]`` to be given), FAULTED
    (``st[FAULT]``), each before the instruction concerned.  ``awake``: DONE as soon as
    the firmware sleeps (in idle, no interrupt waiting) or has written a byte to SBUF.
    At DONE, what ``awake`` and ``next_event`` (``ms``: its step while awake) would say
    is in ``st`` (AWAKE_AT_END, NEXT_AT_END): the runner asks both after every run."""
    room = out.shape[0] - 8
    sent = st[P.NSENT]
    while cycles < target:
        if awake and (st[P.NSENT] != sent or (st[P.IDLE] and P.pending(sfr, pins, st) < 0)):
            break
        if st[P.NOUT] >= room:
            return pc, cycles, hold, FULL
        if st[P.DIRTY]:
            st[P.DIRTY] = 0
            st[P.NEXT] = P._next_event(sfr, pins, st, ev, pc)
        if st[P.FAULT]:
            return pc, cycles, hold, FAULTED
        stop = min(st[P.NEXT], target)
        if st[P.IDLE] and P.pending(sfr, pins, st) < 0:  # asleep: on to the next event
            cycles = max(cycles, stop)
        else:
            while cycles < min(st[P.NEXT], target) and not st[P.DIRTY] and not st[P.IDLE]:
                if st[P.NOUT] >= room:
                    return pc, cycles, hold, FULL
                # the instructions, the interrupts, the registers' changes to the next event
                pc, cycles, why = F.run(code, iram, sfr, xram, pins, hooks, length, clocks,
                                        lvl, st, ev, out, pc, cycles, target, limit,
                                        F.HOLD if hold else 0, True)
                st[P.GIVEN] = -1
                hold = (why & F.HOLD) != 0
                if st[P.FAULT]:
                    return pc, cycles, hold, FAULTED
                if why & F.SLOW:
                    if st[P.ASK] >= 0:
                        return pc, cycles, hold, ASKED
                    P._fault(st, P.F_OFF_CODE if pc >= limit else P.F_ILLEGAL, pc)
                    return pc, cycles, hold, FAULTED
        if cycles >= st[P.NEXT]:
            if P.events_due(sfr, pins, st, ev, out, lvl, cycles, pc):
                pc = 0  # the watchdog's reset
                hold = False
            st[P.DIRTY] = 1
    st[P.AWAKE_AT_END] = P.awake(sfr, pins, st)
    st[P.NEXT_AT_END] = P.next_event(sfr, pins, st, ev, cycles, pc, ms)
    return pc, cycles, hold, DONE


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
            cpu.pc, cpu.cycles, cpu._hold, why = run_until(
                m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], cpu._lvl, st, self._ev,
                self._out, cpu.pc, cpu.cycles, cpu._hold, target, cpu.limit, awake,
                self._ms)
            self._drain()
            if why == DONE:
                self._fresh = True  # awake() and next_event() known, until an event is pushed
                return
            if why == ASKED:
                addr = int(st[P.ASK])
                st[P.ASK] = -1
                st[P.GIVEN_V] = cpu._rd[addr]()
                st[P.GIVEN] = addr
            elif why == FAULTED:
                raise CpuFault(P.FAULTS[int(st[P.FAULT])], pc=int(st[P.FAULTPC]))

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

    def tx_event(self) -> int:
        return int(self._st[P.TIAT])

    def next_event(self) -> int:
        if self._fresh:
            return int(self._st[P.NEXT_AT_END])
        return int(P.next_event(self._mem[2], self._mem[4], self._st, self._ev,
                                self.cpu.cycles, self.cpu.pc, self._ms))


def new_chip(code: bytes, limit: int | None = None) -> Chip | CompiledChip:
    """The compiled chip where numba compiles it, else the Python one."""
    return CompiledChip(code, limit=limit) if COMPILED else Chip(code, limit=limit)


def fresh_cache() -> bool:
    """Whether the compiled core and chip are yet to be compiled in this process (their
    cache on disk was flushed at import: a fresh clone, or a change to their sources)."""
    return bool(FRESH or F.FRESH or P.FRESH)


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


FRESH = P.follow_sources(globals(), __name__)  # the cache on disk, against every file's source

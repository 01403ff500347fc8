"""The core's instructions compiled by numba: the fast path of ``fastcpu.FastCpu``.

:func:`run` executes MCS-51 instructions on the very memory the Python core holds (numpy
views of its ``bytearray`` objects, so that neither copies anything) until the clock
reaches ``stop``, or until the next instruction is one the compiled path leaves to the
Python core, which then runs that one instruction and hands back:

- an instruction that reads or writes an SFR a peripheral has claimed (``hooks``: bit 0 a
  read hook, bit 1 a write hook; IE and IP always, since a write to them holds off the
  next interrupt): timers, the serial port, the ports' latches, PCON, the watchdog's
  registers;
- opcode 0xA5 and code past the image (both faults, raised by the Python core with its
  message).

Interrupts are never taken here: the caller enters only when none is to be taken, and
what could change that returns to it: a peripheral's register goes through the Python
core; RETI (it ends an interrupt level) and a bit instruction on EA (where the chip lets
it, ``EA_FAST``) run here, then the one instruction after them, which runs held, as on
the chip, and ``run`` returns.  The interrupt levels are ``lvl`` (the level served, -1
none; how many are nested; the levels they interrupted), shared with the Python core.
So the compiled path is the Python core's semantics, the
instruction set and the DS89C420's clocks (``isa``), with no
decision of its own; the tests hold the two to the same state after every random
sequence that the Python core is checked with against s51.

Where numba cannot be imported, or with ``HIL_NO_JIT=1``, ``COMPILED`` is false and a
``Cpu`` runs on the Python core alone (``run`` would run uncompiled, far slower than
the Python core's own dispatch).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from protocols.jit import COMPILED, njit_borrowed

from . import periph as P
from .isa import CONDITIONAL, CYCLES, INTERRUPT_CYCLES, LENGTH
from .regs import AC, ACC, CY, DPH, DPL, OV, P2, PSW, SP, B

#: run()'s reasons for returning, flags: the clock reached ``stop`` (0), the next
#: instruction is the Python core's; EA was written (the core calls ``on_ea``); the next
#: instruction runs held (no interrupt before it: after RETI or a write to IE)
STOPPED, SLOW, EA_WRITTEN, HOLD, TOUCHED, FULL = 0, 1, 2, 4, 8, 16
#: hooks[] bits: a read hook, a write hook; EA_FAST on IE: a bit instruction on EA runs
#: here, and the core calls ``on_ea`` after it
READ, WRITE, EA_FAST, CHIP_READ, CHIP_WRITE = 1, 2, 4, 8, 16

#: run()'s MODE bits, beside HOLD: the compiled chip's loop; return once the firmware
#: sleeps or has sent a byte
CHIP, AWAKE = 32, 64
#: the trace's event kinds (``trace.EVENT_KINDS`` names them), and tn[]: events in tr, the
#: instructions run (the ring's position), the PC of the one running
T_CALL, T_RET, T_IRQ, T_RETI, T_SFR = range(5)
NEV, NRING, AT = range(3)
#: reg[]: what run() starts from and ends at
PC, CLOCK, STOP, LIMIT, MODE, MS, SPMAX = range(7)
N_REG = 7
_PSW, _ACC, _B, _SP, _DPL, _DPH, _P2 = (PSW - 0x80, ACC - 0x80, B - 0x80, SP - 0x80,
                                        DPL - 0x80, DPH - 0x80, P2 - 0x80)
_LENGTH = np.frombuffer(bytes(LENGTH), dtype=np.uint8)
_CYCLES = np.frombuffer(bytes(CYCLES), dtype=np.uint8)
_CONDITIONAL = np.frombuffer(CONDITIONAL, dtype=np.uint8)
#: a signed integer from a memory byte (numba's int() keeps a uint8 unsigned, and mixing
#: unsigned with signed integers gives floats)
_i: Callable[[Any], int] = np.int64  # type: ignore[assignment]


@njit_borrowed()
def _parity(v: int) -> int:
    v ^= v >> 4
    v ^= v >> 2
    v ^= v >> 1
    return v & 1


@njit_borrowed()
def _rd(iram: np.ndarray, sfr: np.ndarray, pins: np.ndarray, hooks: np.ndarray,
        st: np.ndarray, addr: int, now: int) -> int:
    if addr < 0x80:
        return _i(iram[addr])
    if addr == st[P.GIVEN]:  # what a Python read hook gave for this instruction
        st[P.TOUCHED] = 1
        return _i(st[P.GIVEN_V])
    if _i(hooks[addr]) & CHIP_READ:
        return P.read(sfr, pins, st, addr, now)
    if addr == 0xD0:
        return (_i(sfr[_PSW]) & 0xFE) | _parity(_i(sfr[_ACC]))
    if addr == 0x80 or addr == 0x90 or addr == 0xA0 or addr == 0xB0:
        return _i(sfr[addr - 0x80]) & _i(pins[addr])
    return _i(sfr[addr - 0x80])


@njit_borrowed()
def _latch(iram: np.ndarray, sfr: np.ndarray, pins: np.ndarray, hooks: np.ndarray,
           st: np.ndarray, addr: int, now: int) -> int:
    if addr == 0x80 or addr == 0x90 or addr == 0xA0 or addr == 0xB0:
        return _i(sfr[addr - 0x80])
    return _rd(iram, sfr, pins, hooks, st, addr, now)


@njit_borrowed()
def _wr(iram: np.ndarray, sfr: np.ndarray, pins: np.ndarray, hooks: np.ndarray,
        st: np.ndarray, out: np.ndarray, tr: np.ndarray, tn: np.ndarray, addr: int,
        now: int, pc: int, v: int) -> None:
    if addr < 0x80:
        iram[addr] = v
        return
    if _i(hooks[addr]) & CHIP_WRITE:
        v = P.write(sfr, pins, st, out, addr, v, now, pc)
    sfr[addr - 0x80] = v
    if tr.shape[0] > 1:  # the trace: the instruction's PC (tn[AT]), what the SFR holds
        _event(tr, tn, now, T_SFR, tn[AT], addr, _i(sfr[addr - 0x80]))


@njit_borrowed()
def _event(tr: np.ndarray, tn: np.ndarray, clock: int, kind: int, pc: int, a: int, b: int
           ) -> None:
    n = tn[NEV]
    tr[n, 0] = clock
    tr[n, 1] = kind
    tr[n, 2] = pc
    tr[n, 3] = a
    tr[n, 4] = b
    tn[NEV] = n + 1


@njit_borrowed()
def _bit_byte(bit: int) -> int:
    return 0x20 + (bit >> 3) if bit < 0x80 else bit & 0xF8


@njit_borrowed()
def _push(iram: np.ndarray, sfr: np.ndarray, v: int) -> None:
    sp = (_i(sfr[_SP]) + 1) & 0xFF
    sfr[_SP] = sp
    iram[sp] = v


@njit_borrowed()
def _pop(iram: np.ndarray, sfr: np.ndarray) -> int:
    sp = _i(sfr[_SP])
    v = _i(iram[sp])
    sfr[_SP] = (sp - 1) & 0xFF
    return v


@njit_borrowed()
def _rel(code: np.ndarray, pc_next: int, at: int) -> int:
    d = _i(code[at & 0xFFFF])
    if d & 0x80:
        d -= 256
    return (pc_next + d) & 0xFFFF


@njit_borrowed()
def _hooked(hooks: np.ndarray, st: np.ndarray, addr: int, how: int) -> bool:
    """Whether the instruction is the Python core's: a Python hook on ``addr`` (a read
    hook's value not yet given, ``st[GIVEN]``; the SFR is put in ``st[ASK]``)."""
    if addr < 0x80 or not _i(hooks[addr]) & how or addr == st[P.GIVEN]:
        return False
    st[P.ASK] = addr
    return True


@njit_borrowed()
def _ret(reg: np.ndarray, pc: int, cycles: int, why: int) -> int:
    reg[PC] = pc
    reg[CLOCK] = cycles
    return why


@njit_borrowed()
def run(mem: tuple[np.ndarray, ...], chip_arrays: tuple[np.ndarray, ...], reg: np.ndarray
        ) -> int:
    """``mem``: the core's memory (code, iram, sfr, xram, pins, hooks), coverage (hits,
    taken: ``Cpu.enable_coverage``) and the trace (tr, ring, tn: ``trace.new_arrays``;
    the chip's loop only), each one element or row long while off; ``chip_arrays``:
    the interrupt levels and the chip's state, events and output (lvl, st, ev, out);
    ``reg``: PC, CLOCK, STOP, LIMIT, MODE, MS, SPMAX (below; SPMAX the highest SP an
    instruction has left, raised here: the stack's high-water mark).  Returns ``why``;
    the PC and the clock it stopped at are in ``reg``.

    Instructions from ``pc`` until ``cycles`` reaches ``stop`` (STOPPED) or the next
    instruction is the Python core's (SLOW, not executed), or the instruction held after
    RETI or EA has run.  HOLD in MODE: the first instruction runs held.  ``why`` has HOLD
    where the held instruction is still to run, EA_WRITTEN where EA was written.

    CHIP in MODE: the chip's loop (``chip.Chip``), whose state ``st``, events ``ev`` and
    output ``out`` are: ``Chip.run_until(stop)`` compiled: its next event, sleep in idle
    mode up to it, interrupts taken as ``Cpu.step`` takes them, the instructions (those
    on the chip's registers through ``periph``), the events due.  It returns at ``stop``
    (and, with AWAKE in MODE, as soon as the firmware sleeps or has written a byte to SBUF),
    with FULL where ``out`` is to be emptied first, SLOW before an instruction a Python
    read hook must give a value for (``st[ASK]``) or a fault of the core's, and at a
    fault of the chip's (``st[FAULT]``).  At the end, what ``awake`` and ``next_event``
    (``ms``: its step while awake) would say is in ``st`` (AWAKE_AT_END, NEXT_AT_END).
    One function, so that numba compiles the instruction set once (a compiled caller
    would take its code in and optimise it again)."""
    code, iram, sfr, xram, pins, hooks, hits, taken, tr, ring, tn = mem
    cov = hits.shape[0] > 1  # coverage: every instruction counted, every branch taken
    tracing = tr.shape[0] > 1  # the trace's events (tr), the last instructions (ring)
    troom = tr.shape[0] - 8
    lvl, st, ev, out = chip_arrays
    pc, cycles, stop, limit, ms = reg[PC], reg[CLOCK], reg[STOP], reg[LIMIT], reg[MS]
    mode = reg[MODE]
    chip, awake = (mode & CHIP) != 0, (mode & AWAKE) != 0
    why = mode & HOLD  # EA_WRITTEN, HOLD: set by RETI and EA, the held instruction to run next
    room = out.shape[0] - 8
    sent = st[P.NSENT]
    lim = stop
    while True:
        if chip:  # the chip's loop: its next event, idle mode, the events due
            if cycles >= stop or (awake and (st[P.NSENT] != sent or (
                    st[P.IDLE] and P.pending(sfr, pins, st) < 0))):
                break
            if st[P.NOUT] >= room or (tracing and tn[NEV] >= troom):
                return _ret(reg, pc, cycles, why | FULL)
            if st[P.DIRTY]:
                st[P.DIRTY] = 0
                st[P.NEXT] = P._next_event(sfr, pins, st, ev, pc)
            if st[P.FAULT]:
                return _ret(reg, pc, cycles, why)
            lim = min(st[P.NEXT], stop)
            if st[P.IDLE] and P.pending(sfr, pins, st) < 0:  # asleep: on to the next event
                cycles = max(cycles, lim)
        while cycles < lim:
            held = why & HOLD  # this instruction is the held one: return after it
            why &= ~HOLD
            if chip and not held and st[P.IRQ] != -1:
                p = P.pending(sfr, pins, st)
                if p >= 0 and (p >> 16) > lvl[0]:  # Cpu.step's interrupt: an LCALL's clocks
                    _push(iram, sfr, pc & 0xFF)
                    _push(iram, sfr, pc >> 8)
                    depth = _i(lvl[1]) + 1
                    lvl[1] = depth
                    lvl[1 + depth] = lvl[0]
                    lvl[0] = p >> 16
                    if tracing:
                        _event(tr, tn, cycles, T_IRQ, pc, p & 0xFFFF, 0)
                    pc = p & 0xFFFF
                    P.vectored(sfr, st, pc)
                    cycles += INTERRUPT_CYCLES
                    continue
            if pc >= limit:
                return _ret(reg, pc, cycles, why | SLOW | held)
            op = _i(code[pc])
            if tracing:
                tn[AT] = pc
            a1 = _i(code[(pc + 1) & 0xFFFF])
            a2 = _i(code[(pc + 2) & 0xFFFF])
            nxt = (pc + _i(_LENGTH[op])) & 0xFFFF
            lo = op & 0x0F
            hi = op >> 4
            psw = _i(sfr[_PSW])
            rb = psw & 0x18
            acc = _i(sfr[_ACC])
            if lo >= 4 and (hi <= 0x6 or hi == 0x9 or hi == 0xB or hi >= 0xE):
                # the columns: #data (4), direct (5), @R0/@R1 (6, 7), R0-R7 (8-F); a direct
                # byte is read (ADD .. MOV A), read and written (INC, DEC: its latch), or
                # only written (MOV direct, A)
                if lo == 5:
                    how = WRITE if hi == 0xF else (READ | WRITE if hi <= 0x1 else READ)
                    if _hooked(hooks, st, a1, how):
                        return _ret(reg, pc, cycles, why | SLOW | held)
                if lo == 4:
                    x = a1
                elif lo == 5:
                    x = 0 if hi == 0xF else (
                        _latch(iram, sfr, pins, hooks, st, a1, cycles) if hi <= 0x1
                        else _rd(iram, sfr, pins, hooks, st, a1, cycles))
                elif lo < 8:
                    x = _i(iram[_i(iram[rb + (lo & 1)])])
                else:
                    x = _i(iram[rb + (lo & 7)])
                if hi == 0x0 or hi == 0x1:  # INC, DEC: A, direct (its latch), @Ri, Rn
                    if lo == 4:
                        x = acc
                    v = (x + 1) & 0xFF if hi == 0 else (x - 1) & 0xFF
                    if lo == 4:
                        sfr[_ACC] = v
                    elif lo == 5:
                        _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, v)
                    elif lo < 8:
                        iram[_i(iram[rb + (lo & 1)])] = v
                    else:
                        iram[rb + (lo & 7)] = v
                elif hi == 0x2 or hi == 0x3:  # ADD, ADDC
                    c = 1 if hi == 0x3 and psw & CY else 0
                    r = acc + x + c
                    psw &= ~(CY | AC | OV) & 0xFF
                    if r > 0xFF:
                        psw |= CY
                    if (acc & 0x0F) + (x & 0x0F) + c > 0x0F:
                        psw |= AC
                    if (~(acc ^ x) & (acc ^ r)) & 0x80:
                        psw |= OV
                    sfr[_PSW] = psw
                    sfr[_ACC] = r & 0xFF
                elif hi == 0x4:
                    sfr[_ACC] = acc | x
                elif hi == 0x5:
                    sfr[_ACC] = acc & x
                elif hi == 0x6:
                    sfr[_ACC] = acc ^ x
                elif hi == 0x9:  # SUBB
                    c = 1 if psw & CY else 0
                    r = acc - x - c
                    psw &= ~(CY | AC | OV) & 0xFF
                    if r < 0:
                        psw |= CY
                    if (acc & 0x0F) - (x & 0x0F) - c < 0:
                        psw |= AC
                    if ((acc ^ x) & (acc ^ r)) & 0x80:
                        psw |= OV
                    sfr[_PSW] = psw
                    sfr[_ACC] = r & 0xFF
                elif hi == 0xB:  # CJNE
                    if lo == 4 or lo == 5:
                        y = x
                        x = acc
                    else:
                        y = a1
                    sfr[_PSW] = (psw | CY) if x < y else (psw & ~CY & 0xFF)
                    if x != y:
                        nxt = _rel(code, nxt, pc + 2)
                elif hi == 0xE:  # MOV A, src / CLR A (E4)
                    sfr[_ACC] = 0 if lo == 4 else x
                elif hi == 0xF:  # MOV dst, A / CPL A (F4)
                    if lo == 4:
                        sfr[_ACC] = acc ^ 0xFF
                    elif lo == 5:
                        _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, acc)
                    elif lo < 8:
                        iram[_i(iram[rb + (lo & 1)])] = acc
                    else:
                        iram[rb + (lo & 7)] = acc
            elif op == 0x00:  # NOP
                pass
            elif lo == 0x01:  # AJMP, ACALL
                if hi & 1:
                    _push(iram, sfr, nxt & 0xFF)
                    _push(iram, sfr, nxt >> 8)
                nxt = (nxt & 0xF800) | (op >> 5) << 8 | a1
            elif op == 0x02 or op == 0x12:  # LJMP, LCALL
                if op == 0x12:
                    _push(iram, sfr, nxt & 0xFF)
                    _push(iram, sfr, nxt >> 8)
                nxt = a1 << 8 | a2
            elif op == 0x22 or op == 0x32:  # RET, RETI
                h = _pop(iram, sfr)
                nxt = h << 8 | _pop(iram, sfr)
                if op == 0x32:  # the level it interrupted; the next instruction runs held
                    depth = _i(lvl[1])
                    lvl[0] = lvl[1 + depth] if depth > 0 else -1
                    lvl[1] = depth - 1 if depth > 0 else 0
                    why |= HOLD
            elif op == 0x03:  # RR
                sfr[_ACC] = (acc >> 1 | acc << 7) & 0xFF
            elif op == 0x13:  # RRC
                c = 1 if psw & CY else 0
                sfr[_PSW] = (psw | CY) if acc & 1 else (psw & ~CY & 0xFF)
                sfr[_ACC] = acc >> 1 | c << 7
            elif op == 0x23:  # RL
                sfr[_ACC] = (acc << 1 | acc >> 7) & 0xFF
            elif op == 0x33:  # RLC
                c = 1 if psw & CY else 0
                sfr[_PSW] = (psw | CY) if acc >> 7 else (psw & ~CY & 0xFF)
                sfr[_ACC] = (acc << 1 | c) & 0xFF
            elif op == 0x10 or op == 0x20 or op == 0x30 or op == 0x72 or op == 0xA0 \
                    or op == 0x82 or op == 0xB0 or op == 0x92 or op == 0xA2 or op == 0xB2 \
                    or op == 0xC2 or op == 0xD2:  # the bit instructions
                byte = _bit_byte(a1)
                m = 1 << (a1 & 7)
                reads = op == 0x20 or op == 0x30 or op == 0x72 or op == 0xA0 or op == 0x82 \
                    or op == 0xB0 or op == 0xA2  # only reads the bit (a port: its pin)
                ea = byte == 0xA8 and (a1 & 7) == 7 and (_i(hooks[0xA8]) & EA_FAST) != 0 \
                    and not reads
                if ea:
                    why |= EA_WRITTEN | HOLD
                elif _hooked(hooks, st, byte, READ if reads else READ | WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                if op == 0x10:  # JBC: the latch
                    v = _latch(iram, sfr, pins, hooks, st, byte, cycles)
                    if v & m:
                        _wr(iram, sfr, pins, hooks, st, out, tr, tn, byte, cycles, nxt,
                            v & ~m & 0xFF)
                        nxt = _rel(code, nxt, pc + 2)
                elif op == 0x20 or op == 0x30:  # JB, JNB
                    b = 1 if _rd(iram, sfr, pins, hooks, st, byte, cycles) & m else 0
                    if b == (1 if op == 0x20 else 0):
                        nxt = _rel(code, nxt, pc + 2)
                elif op == 0x72 or op == 0xA0 or op == 0x82 or op == 0xB0 or op == 0xA2:
                    b = 1 if _rd(iram, sfr, pins, hooks, st, byte, cycles) & m else 0
                    c = 1 if psw & CY else 0
                    if op == 0xA0 or op == 0xB0:
                        b ^= 1
                    if op == 0x72 or op == 0xA0:
                        c |= b
                    elif op == 0x82 or op == 0xB0:
                        c &= b
                    else:
                        c = b
                    sfr[_PSW] = (psw | CY) if c else (psw & ~CY & 0xFF)
                else:  # MOV bit,C  CPL bit  CLR bit  SETB bit: read-modify-write
                    old = _latch(iram, sfr, pins, hooks, st, byte, cycles)
                    if op == 0x92:
                        v = (old | m) if psw & CY else (old & ~m & 0xFF)
                    elif op == 0xB2:
                        v = old ^ m
                    elif op == 0xC2:
                        v = old & ~m & 0xFF
                    else:
                        v = old | m
                    _wr(iram, sfr, pins, hooks, st, out, tr, tn, byte, cycles, nxt, v)
            elif op == 0x40 or op == 0x50:  # JC, JNC
                if (1 if psw & CY else 0) == (1 if op == 0x40 else 0):
                    nxt = _rel(code, nxt, pc + 1)
            elif op == 0x60 or op == 0x70:  # JZ, JNZ
                if (acc == 0) == (op == 0x60):
                    nxt = _rel(code, nxt, pc + 1)
            elif op == 0x80:  # SJMP
                nxt = _rel(code, nxt, pc + 1)
            elif op in (0x42, 0x43, 0x52, 0x53, 0x62, 0x63):  # ORL/ANL/XRL direct, A or #data
                if _hooked(hooks, st, a1, READ | WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                y = acc if lo == 2 else a2
                v = _latch(iram, sfr, pins, hooks, st, a1, cycles)
                if hi == 4:
                    v |= y
                elif hi == 5:
                    v &= y
                else:
                    v ^= y
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, v)
            elif op == 0x73:  # JMP @A+DPTR
                nxt = (acc + (_i(sfr[_DPH]) << 8 | _i(sfr[_DPL]))) & 0xFFFF
            elif op == 0x74:
                sfr[_ACC] = a1
            elif op == 0x75:  # MOV direct, #data
                if _hooked(hooks, st, a1, WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, a2)
            elif op == 0x76 or op == 0x77:
                iram[_i(iram[rb + (op & 1)])] = a1
            elif 0x78 <= op <= 0x7F:
                iram[rb + (op & 7)] = a1
            elif op == 0x83:  # MOVC A, @A+PC
                sfr[_ACC] = code[(acc + nxt) & 0xFFFF]
            elif op == 0x93:  # MOVC A, @A+DPTR
                sfr[_ACC] = code[(acc + (_i(sfr[_DPH]) << 8 | _i(sfr[_DPL]))) & 0xFFFF]
            elif op == 0x84:  # DIV
                b = _i(sfr[_B])
                psw &= ~(CY | OV) & 0xFF
                if b == 0:
                    psw |= OV
                else:
                    sfr[_ACC] = acc // b
                    sfr[_B] = acc % b
                sfr[_PSW] = psw
            elif op == 0xA4:  # MUL
                r = acc * _i(sfr[_B])
                psw &= ~(CY | OV) & 0xFF
                if r > 0xFF:
                    psw |= OV
                sfr[_PSW] = psw
                sfr[_ACC] = r & 0xFF
                sfr[_B] = r >> 8
            elif op == 0x85:  # MOV direct2, direct1 (the source first in the code)
                if _hooked(hooks, st, a1, READ) or _hooked(hooks, st, a2, WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a2, cycles, nxt,
                    _rd(iram, sfr, pins, hooks, st, a1, cycles))
            elif 0x86 <= op <= 0x8F:  # MOV direct, @Ri / Rn
                if _hooked(hooks, st, a1, WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                v = _i(iram[_i(iram[rb + (op & 1)])]) if op < 0x88 else _i(iram[rb + (op & 7)])
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, v)
            elif op == 0x90:  # MOV DPTR, #data16
                sfr[_DPH] = a1
                sfr[_DPL] = a2
            elif op == 0xA3:  # INC DPTR
                d = ((_i(sfr[_DPH]) << 8 | _i(sfr[_DPL])) + 1) & 0xFFFF
                sfr[_DPH] = d >> 8
                sfr[_DPL] = d & 0xFF
            elif 0xA6 <= op <= 0xAF:  # MOV @Ri / Rn, direct
                if _hooked(hooks, st, a1, READ):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                v = _rd(iram, sfr, pins, hooks, st, a1, cycles)
                if op < 0xA8:
                    iram[_i(iram[rb + (op & 1)])] = v
                else:
                    iram[rb + (op & 7)] = v
            elif op == 0xB3:  # CPL C
                sfr[_PSW] = psw ^ CY
            elif op == 0xC3 or op == 0xD3:  # CLR C, SETB C
                sfr[_PSW] = (psw | CY) if op == 0xD3 else (psw & ~CY & 0xFF)
            elif op == 0xC0:  # PUSH direct: SP first, so PUSH SP pushes the new SP
                if _hooked(hooks, st, a1, READ):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                sp = (_i(sfr[_SP]) + 1) & 0xFF
                sfr[_SP] = sp
                iram[sp] = _rd(iram, sfr, pins, hooks, st, a1, cycles)
            elif op == 0xD0:  # POP direct
                if _hooked(hooks, st, a1, WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, _pop(iram, sfr))
            elif op == 0xC4:  # SWAP
                sfr[_ACC] = (acc << 4 | acc >> 4) & 0xFF
            elif 0xC5 <= op <= 0xCF:  # XCH A, direct / @Ri / Rn
                if op == 0xC5:
                    if _hooked(hooks, st, a1, READ | WRITE):
                        return _ret(reg, pc, cycles, why | SLOW | held)
                    v = _rd(iram, sfr, pins, hooks, st, a1, cycles)
                    _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, acc)
                elif op < 0xC8:
                    p = _i(iram[rb + (op & 1)])
                    v = _i(iram[p])
                    iram[p] = acc
                else:
                    v = _i(iram[rb + (op & 7)])
                    iram[rb + (op & 7)] = acc
                sfr[_ACC] = v
            elif op == 0xD4:  # DA A
                v = acc
                if (v & 0x0F) > 9 or psw & AC:
                    v += 6
                if (v & 0x1F0) > 0x90 or psw & CY or v > 0xFF:
                    v += 0x60
                if v > 0xFF:
                    psw |= CY
                sfr[_PSW] = psw
                sfr[_ACC] = v & 0xFF
            elif op == 0xD5:  # DJNZ direct: the latch
                if _hooked(hooks, st, a1, READ | WRITE):
                    return _ret(reg, pc, cycles, why | SLOW | held)
                v = (_latch(iram, sfr, pins, hooks, st, a1, cycles) - 1) & 0xFF
                _wr(iram, sfr, pins, hooks, st, out, tr, tn, a1, cycles, nxt, v)
                if v:
                    nxt = _rel(code, nxt, pc + 2)
            elif op == 0xD6 or op == 0xD7:  # XCHD A, @Ri
                p = _i(iram[rb + (op & 1)])
                m = _i(iram[p])
                iram[p] = (m & 0xF0) | (acc & 0x0F)
                sfr[_ACC] = (acc & 0xF0) | (m & 0x0F)
            elif 0xD8 <= op <= 0xDF:  # DJNZ Rn
                r = rb + (op & 7)
                v = (_i(iram[r]) - 1) & 0xFF
                iram[r] = v
                if v:
                    nxt = _rel(code, nxt, pc + 1)
            elif op == 0xE0:  # MOVX A, @DPTR
                sfr[_ACC] = xram[_i(sfr[_DPH]) << 8 | _i(sfr[_DPL])]
            elif op == 0xE2 or op == 0xE3:
                sfr[_ACC] = xram[_i(sfr[_P2]) << 8 | _i(iram[rb + (op & 1)])]
            elif op == 0xF0:
                xram[_i(sfr[_DPH]) << 8 | _i(sfr[_DPL])] = acc
            elif op == 0xF2 or op == 0xF3:
                xram[_i(sfr[_P2]) << 8 | _i(iram[rb + (op & 1)])] = acc
            else:  # 0xA5: the Python core's
                return _ret(reg, pc, cycles, why | SLOW | held)
            sp = _i(sfr[_SP])
            if sp > reg[SPMAX]:  # the stack's high-water mark (an interrupt's pushes too)
                reg[SPMAX] = sp
            if cov:
                hits[pc] += 1
                if _CONDITIONAL[op] and nxt != (pc + _i(_LENGTH[op])) & 0xFFFF:
                    taken[pc] += 1
            if tracing:
                k = tn[NRING] % ring.shape[0]
                ring[k, 0] = cycles
                ring[k, 1] = pc
                tn[NRING] += 1
                if op == 0x12 or (lo == 1 and hi & 1):  # LCALL, ACALL
                    _event(tr, tn, cycles, T_CALL, pc, nxt, 0)
                elif op == 0x22:
                    _event(tr, tn, cycles, T_RET, pc, nxt, 0)
                elif op == 0x32:
                    _event(tr, tn, cycles, T_RETI, pc, nxt, 0)
            pc = nxt
            cycles += _i(_CYCLES[op])
            if st[P.TOUCHED]:  # the chip's registers
                st[P.TOUCHED] = 0
                if st[P.HOLDREQ]:  # IE or IP written: the next instruction runs held
                    st[P.HOLDREQ] = 0
                    why |= HOLD
                if not chip:
                    return _ret(reg, pc, cycles, why | TOUCHED)
                st[P.GIVEN] = -1  # a Python hook's value serves one instruction
                if st[P.FAULT]:
                    return _ret(reg, pc, cycles, why)
                if st[P.IDLE] or st[P.NOUT] >= room:
                    break  # asleep, or the output to be handed on: the chip's loop
                if st[P.DIRTY]:  # the next event may have moved
                    st[P.DIRTY] = 0
                    st[P.NEXT] = P._next_event(sfr, pins, st, ev, pc)
                    if st[P.FAULT]:
                        return _ret(reg, pc, cycles, why)
                    lim = min(stop, st[P.NEXT])
            elif held and not chip:
                return _ret(reg, pc, cycles, why)
            if tracing and tn[NEV] >= troom:  # the trace to be emptied first
                return _ret(reg, pc, cycles, why | FULL)
        if not chip:
            return _ret(reg, pc, cycles, why)
        if cycles >= st[P.NEXT]:
            if P.events_due(sfr, pins, st, ev, out, lvl, cycles, pc):
                pc = 0  # the watchdog's reset
                why &= ~HOLD
            st[P.DIRTY] = 1
    # what awake() and next_event() say now (the runner asks both after every run)
    st[P.AWAKE_AT_END] = P.awake(sfr, pins, st)
    st[P.NEXT_AT_END] = P.next_event(sfr, pins, st, ev, cycles, pc, ms)
    return _ret(reg, pc, cycles, why)


FRESH = P.follow_sources(globals(), __name__)  # the cache on disk, against every file's source


def warm_up() -> None:
    """Load :func:`run` now (numba's cache, or a compilation the first time), so that no
    board's first byte waits for it."""
    z = np.zeros(0x10000, dtype=np.uint8)
    r = np.zeros(256, dtype=np.uint8)
    reg = np.zeros(N_REG, dtype=np.int64)
    reg[LIMIT] = 0x10000
    off = np.zeros(1, dtype=np.uint32)  # coverage off, and the trace (trace.no_arrays)
    run((z, r, np.zeros(128, dtype=np.uint8), z, r, r, off, off,
         np.zeros((1, 5), dtype=np.int64), np.zeros((1, 2), dtype=np.int64),
         np.zeros(3, dtype=np.int64)),
        (np.zeros(4, dtype=np.int64), P.new_state(), np.zeros((1, 5), dtype=np.int64),
         np.zeros((1, 3), dtype=np.int64)), reg)


__all__ = ["CHIP_READ", "CHIP_WRITE", "COMPILED", "EA_FAST", "EA_WRITTEN", "FULL", "HOLD", "READ",
           "SLOW", "STOPPED", "TOUCHED", "WRITE", "run", "warm_up", "AWAKE", "CHIP", "CLOCK",
           "LIMIT", "MODE", "MS", "N_REG", "PC", "SPMAX", "STOP"]


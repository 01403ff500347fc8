"""The DS89C420's peripherals on arrays, compiled by numba: :class:`chip.Chip`'s
semantics for the compiled chip (``fastchip``), so that a board's wake-ups (an encoder
edge, a PWM timer, a byte) run without the interpreter.

Every function here is the method of ``chip.Chip`` of the same name, on the chip's state
in one int64 array ``st`` (the indices below) instead of attributes, the SFRs and pins
being the core's own memory, ``now`` the core's clock where the method reads
``cpu.cycles`` and ``pc`` the core's PC where the method reports a fault.  A fault sets
``st[FAULT]`` (the codes below, their messages in ``FAULTS``) and returns; the compiled
chip raises it as ``CpuFault``.  What the Python chip appends to its lists goes to
``out`` (rows of kind, clock, value) for the compiled chip to hand on.  The tests hold
the two chips to the same bytes, pins and memory on both boards' firmware.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from protocols.jit import cache_follows, njit

from . import chip as K
from . import cpu as C

_i: Callable[[Any], int] = np.int64  # type: ignore[assignment]

# st[]: the chip's state
(T0V, T0AT, T1V, T1AT, T2AT, RXBUF, TXBUSY, TIAT, IDLE, WDNEXT, WDRESET, TAAA, TA55, IRQ,
 DIRTY, NEXT, OVERRUNS, SEQ, NEV, NOUT, FAULT, FAULTPC, ASK, GIVEN, GIVEN_V, TOUCHED,
 HOLDREQ, NSENT, AWAKE_AT_END, NEXT_AT_END) = range(30)
ST_SIZE = 32
UNKNOWN = -2  # st[IRQ]: the poll is to be made again (the Python chip's ``_irq = None``)
NEVER = K.NEVER
# out[] rows' kinds: a byte sent (value, start clock), a watchdog reset; a port's latch
# written is the port's address as the kind
OUT_SENT, OUT_WDRESET = 0, 1
# events' kinds
EV_PIN, EV_PULSE, EV_RX = 0, 1, 2
# st[FAULT]
F_MODE3_T0, F_MODE3_T1, F_POWER_DOWN, F_NO_BAUD, F_OFF_CODE, F_ILLEGAL = 1, 2, 3, 4, 5, 6
FAULTS = {F_MODE3_T0: "timer 0 mode 3 is not modelled",
          F_MODE3_T1: "timer 1 mode 3 is not modelled",
          F_POWER_DOWN: "power-down mode: only a reset would end it",
          F_NO_BAUD: "SBUF written with no baud-rate source running (timer 1 or 2)",
          F_OFF_CODE: "ran off the end of the code",
          F_ILLEGAL: "opcode 0xA5 is not an MCS-51 instruction"}

_TCON, _TMOD, _CKCON, _T2CON, _SCON = (C.TCON - 0x80, C.TMOD - 0x80, K.CKCON - 0x80,
                                       C.T2CON - 0x80, C.SCON - 0x80)
_IE, _IP, _PCON, _WDCON, _EIE, _EIP0 = (C.IE - 0x80, C.IP - 0x80, C.PCON - 0x80,
                                        K.WDCON - 0x80, K.EIE - 0x80, K.EIP0 - 0x80)
_TH0, _TH1, _TL2, _TH2, _RCAP2L, _RCAP2H = (C.TH0 - 0x80, C.TH1 - 0x80, C.TL2 - 0x80,
                                            C.TH2 - 0x80, C.RCAP2L - 0x80, C.RCAP2H - 0x80)
TF1, TR1, TF0, TR0, IE1, IT1, IE0, IT0 = K.TF1, K.TR1, K.TF0, K.TR0, K.IE1, K.IT1, K.IE0, K.IT0
REN, TI, RI = K.REN, K.TI, K.RI
TF2, EXF2, RCLK, TCLK, TR2 = K.TF2, K.EXF2, K.RCLK, K.TCLK, K.TR2
EA, IDL, PD, SMOD = K.EA, K.IDL, K.PD, K.SMOD
RWT, EWT, WTRF, WDIF, POR, WD_PROTECTED, EWDI = (K.RWT, K.EWT, K.WTRF, K.WDIF, K.POR,
                                                 K.WD_PROTECTED, K.EWDI)
WD_RESET_CLOCKS, TA_WINDOW, WD_VECTOR, WD_REQ = (K.WD_RESET_CLOCKS, K.TA_WINDOW, K.WD_VECTOR,
                                                 K.WD_REQ)
P3 = C.P3
#: the SFRs the chip reads and writes (the Python chip's hooks)
READS = (C.TL0, C.TH0, C.TL1, C.TH1, C.TL2, C.TH2, C.TCON, C.T2CON, C.SBUF, K.WDCON)
WRITES = (C.TL0, C.TH0, C.TL1, C.TH1, C.TL2, C.TH2, C.TCON, C.TMOD, K.CKCON, C.T2CON,
          C.RCAP2L, C.RCAP2H, C.IE, C.IP, C.SCON, C.SBUF, C.PCON, *C.PORTS, K.EIE, K.EIP0,
          K.TA, K.WDCON)


#: the files of the compiled core and chip, whose compiled functions call each other's
SOURCES = ("cpu.py", "chip.py", "periph.py", "fast.py", "fastchip.py")


def follow_sources(namespace: dict[str, Any], name: str) -> bool:
    """The compiled functions of a module (its ``globals()``) compiled afresh once any of
    ``SOURCES`` changed (``sim.kernel.cache_follows``); whether they will be."""
    here = Path(__file__).parent
    return cache_follows(namespace, [str(here / n) for n in SOURCES], name)


def new_state() -> np.ndarray:
    st = np.zeros(ST_SIZE, dtype=np.int64)
    st[TIAT] = st[WDRESET] = NEVER
    st[TAAA] = st[TA55] = -NEVER
    st[IRQ] = UNKNOWN
    st[DIRTY] = 1
    st[ASK] = st[GIVEN] = -1
    return st


@njit(cache=True)
def _fault(st: np.ndarray, code: int, pc: int) -> None:
    if st[FAULT] == 0:
        st[FAULT] = code
        st[FAULTPC] = pc


# -- timers 0 and 1 --------------------------------------------------------------------
@njit(cache=True)
def _mode(sfr: np.ndarray, n: int) -> int:
    return (_i(sfr[_TMOD]) >> (4 * n)) & 0x03


@njit(cache=True)
def _wrap(mode: int) -> int:
    return 0x2000 if mode == 0 else (0x10000 if mode == 1 else 0x100)


@njit(cache=True)
def _counts_clocks(sfr: np.ndarray, pins: np.ndarray, n: int) -> bool:
    tmod = _i(sfr[_TMOD]) >> (4 * n)
    if not _i(sfr[_TCON]) & (TR0 if n == 0 else TR1):
        return False
    if tmod & 0x04:
        return False
    if tmod & 0x08:
        return (_i(pins[P3]) & (0x04 if n == 0 else 0x08)) != 0
    return True


@njit(cache=True)
def _prescale(sfr: np.ndarray, n: int) -> int:
    return 4 if _i(sfr[_CKCON]) & (0x08 if n == 0 else 0x10) else 12


@njit(cache=True)
def _th(n: int) -> int:
    return _TH0 if n == 0 else _TH1


@njit(cache=True)
def _sync(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, now: int) -> None:
    mode = _mode(sfr, n)
    if mode != 3:
        v = st[T0V + 2 * n]
        if _counts_clocks(sfr, pins, n):
            p = _prescale(sfr, n)
            v += now // p - st[T0AT + 2 * n] // p
        wrap = _wrap(mode)
        if v >= wrap:
            sfr[_TCON] = _i(sfr[_TCON]) | (TF0 if n == 0 else TF1)
            st[IRQ] = UNKNOWN
            if mode == 2:
                th = _i(sfr[_th(n)])
                v = th + (v - 0x100) % (0x100 - th)
            else:
                v %= wrap
        st[T0V + 2 * n] = v
    st[T0AT + 2 * n] = now


@njit(cache=True)
def _overflow_at(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, pc: int) -> int:
    if not _i(sfr[_IE]) & (0x02 if n == 0 else 0x08) or not _counts_clocks(sfr, pins, n):
        return NEVER
    mode = _mode(sfr, n)
    if mode == 3:
        _fault(st, F_MODE3_T0 if n == 0 else F_MODE3_T1, pc)
        return NEVER
    p = _prescale(sfr, n)
    return _i((st[T0AT + 2 * n] // p + _wrap(mode) - st[T0V + 2 * n]) * p)


@njit(cache=True)
def _overflow(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, pc: int) -> None:
    at = _overflow_at(sfr, pins, st, n, pc)
    st[T0V + 2 * n] = _i(sfr[_th(n)]) if _mode(sfr, n) == 2 else 0
    st[T0AT + 2 * n] = at
    sfr[_TCON] = _i(sfr[_TCON]) | (TF0 if n == 0 else TF1)
    st[IRQ] = UNKNOWN


@njit(cache=True)
def _regs(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, now: int
          ) -> tuple[int, int]:
    _sync(sfr, pins, st, n, now)
    mode = _mode(sfr, n)
    v = st[T0V + 2 * n]
    if mode == 0:
        return v >> 5 & 0xFF, v & 0x1F
    if mode == 2:
        return _i(sfr[_th(n)]), v & 0xFF
    return v >> 8 & 0xFF, v & 0xFF


@njit(cache=True)
def _write_timer(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, reg: int, v: int,
                 now: int) -> None:
    n = 0 if reg == C.TL0 or reg == C.TH0 else 1
    th, tl = _regs(sfr, pins, st, n, now)
    if reg == C.TL0 or reg == C.TL1:
        tl = v
    else:
        th = v
    mode = _mode(sfr, n)
    st[T0V + 2 * n] = ((th << 5) | (tl & 0x1F)) if mode == 0 else (tl if mode == 2
                                                                    else th << 8 | tl)
    st[T0AT + 2 * n] = now
    st[DIRTY] = 1


# -- timer 2 ---------------------------------------------------------------------------
@njit(cache=True)
def _t2_baud(sfr: np.ndarray) -> bool:
    return (_i(sfr[_T2CON]) & (RCLK | TCLK)) != 0


@njit(cache=True)
def _t2_prescale(sfr: np.ndarray) -> int:
    if _t2_baud(sfr):
        return 2
    return 4 if _i(sfr[_CKCON]) & 0x20 else 12


@njit(cache=True)
def _t2_value(sfr: np.ndarray) -> int:
    return _i(sfr[_TH2]) << 8 | _i(sfr[_TL2])


@njit(cache=True)
def _t2_overflow_at(sfr: np.ndarray, st: np.ndarray) -> int:
    if not _i(sfr[_IE]) & 0x20 or not _i(sfr[_T2CON]) & TR2 or _t2_baud(sfr):
        return NEVER
    p = _t2_prescale(sfr)
    return _i((st[T2AT] // p + 0x10000 - _t2_value(sfr)) * p)


@njit(cache=True)
def _t2_sync(sfr: np.ndarray, st: np.ndarray, now: int) -> None:
    if _i(sfr[_T2CON]) & TR2:
        p = _t2_prescale(sfr)
        v = _t2_value(sfr) + now // p - st[T2AT] // p
        if v > 0xFFFF:
            cap = _i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])
            v = cap + (v - 0x10000) % (0x10000 - cap)
            if not _t2_baud(sfr):
                sfr[_T2CON] = _i(sfr[_T2CON]) | TF2
                st[IRQ] = UNKNOWN
        sfr[_TH2] = v >> 8 & 0xFF
        sfr[_TL2] = v & 0xFF
    st[T2AT] = now


@njit(cache=True)
def _t2_overflow(sfr: np.ndarray, st: np.ndarray) -> None:
    at = _t2_overflow_at(sfr, st)
    cap = _i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])
    sfr[_TH2] = cap >> 8
    sfr[_TL2] = cap & 0xFF
    st[T2AT] = at
    if not _t2_baud(sfr):
        sfr[_T2CON] = _i(sfr[_T2CON]) | TF2
        st[IRQ] = UNKNOWN


# -- serial port -----------------------------------------------------------------------
@njit(cache=True)
def bit_clocks(sfr: np.ndarray) -> int:
    """Clocks per bit of the rate the firmware set up, 0 if no source runs."""
    if _t2_baud(sfr):
        if not _i(sfr[_T2CON]) & TR2:
            return 0
        return 32 * (0x10000 - (_i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])))
    tmod = _i(sfr[_TMOD]) >> 4
    if not _i(sfr[_TCON]) & TR1 or tmod & 0x04:
        return 0
    mode = tmod & 0x03
    if mode == 2:
        per = 0x100 - _i(sfr[_TH1])
    elif mode == 1:
        per = 0x10000
    elif mode == 0:
        per = 0x2000
    else:
        return 0
    div = 16 if _i(sfr[_PCON]) & SMOD else 32
    return div * per * _prescale(sfr, 1)


@njit(cache=True)
def _out(out: np.ndarray, st: np.ndarray, kind: int, clock: int, value: int) -> None:
    k = st[NOUT]
    out[k, 0] = kind
    out[k, 1] = clock
    out[k, 2] = value
    st[NOUT] = k + 1


@njit(cache=True)
def _write_sbuf(sfr: np.ndarray, st: np.ndarray, out: np.ndarray, v: int, now: int,
                pc: int) -> None:
    bit = bit_clocks(sfr)
    if bit == 0:
        _fault(st, F_NO_BAUD, pc)
        return
    edge = -(-now // bit) * bit
    start = max(edge, st[TXBUSY])
    _out(out, st, OUT_SENT, start, v)
    st[NSENT] += 1
    st[TXBUSY] = start + 10 * bit
    st[TIAT] = start + 9 * bit
    st[DIRTY] = 1


@njit(cache=True)
def _rx(sfr: np.ndarray, st: np.ndarray, byte: int) -> None:
    scon = _i(sfr[_SCON])
    if not scon & REN:
        return
    if scon & RI:
        st[OVERRUNS] += 1
        return
    st[RXBUF] = byte
    sfr[_SCON] = scon | RI
    st[IRQ] = UNKNOWN


# -- the watchdog ----------------------------------------------------------------------
@njit(cache=True)
def _wd_interval(sfr: np.ndarray) -> int:
    return 1 << (17 + 3 * (_i(sfr[_CKCON]) >> 6))


@njit(cache=True)
def _wd_event_at(sfr: np.ndarray, st: np.ndarray) -> int:
    if _i(sfr[_WDCON]) & EWT or _i(sfr[_EIE]) & EWDI:
        return _i(min(st[WDNEXT], st[WDRESET]))
    return _i(st[WDRESET])


@njit(cache=True)
def _wd_sync(sfr: np.ndarray, st: np.ndarray, now: int) -> None:
    if st[WDNEXT] > now:
        return
    interval = _wd_interval(sfr)
    first = st[WDNEXT]
    st[WDNEXT] += ((now - first) // interval + 1) * interval
    wdcon = _i(sfr[_WDCON])
    sfr[_WDCON] = wdcon | WDIF
    if wdcon & EWT and st[WDRESET] == NEVER:
        st[WDRESET] = first + WD_RESET_CLOCKS
    st[IRQ] = UNKNOWN


@njit(cache=True)
def _write_ta(st: np.ndarray, v: int, now: int) -> None:
    if v == 0xAA:
        st[TAAA] = now
        st[TA55] = -NEVER
    elif v == 0x55 and now - st[TAAA] <= TA_WINDOW:
        st[TA55] = now
    else:
        st[TAAA] = -NEVER
        st[TA55] = -NEVER


@njit(cache=True)
def _write_wdcon(sfr: np.ndarray, st: np.ndarray, v: int, now: int) -> int:
    _wd_sync(sfr, st, now)
    old = _i(sfr[_WDCON])
    if now - st[TA55] > TA_WINDOW:
        v = (v & ~WD_PROTECTED & 0xFF) | (old & WD_PROTECTED)
    elif v & RWT:
        st[WDNEXT] = now + _wd_interval(sfr)
        st[WDRESET] = NEVER
        v &= ~RWT & 0xFF
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN
    return v


@njit(cache=True)
def power_on(sfr: np.ndarray, st: np.ndarray, at: int) -> None:
    sfr[_CKCON] = 0x01
    st[WDNEXT] = at + _wd_interval(sfr)


@njit(cache=True)
def _watchdog_reset(sfr: np.ndarray, st: np.ndarray, out: np.ndarray, lvl: np.ndarray,
                    at: int) -> None:
    """The chip's registers as after power-on (the core's, as ``Cpu.reset(ram=False)``:
    the caller sets the PC to 0 and drops the held instruction), RAM kept."""
    keep = _i(sfr[_WDCON]) & (EWT | POR)
    sfr[:] = 0
    for p in C.PORTS:
        sfr[p - 0x80] = 0xFF
    sfr[C.SP - 0x80] = 0x07
    lvl[0] = -1
    lvl[1] = 0
    lvl[2] = -1
    lvl[3] = -1
    sfr[_WDCON] = keep | WTRF
    _out(out, st, OUT_WDRESET, at, 0)
    st[T0V] = 0
    st[T0AT] = at
    st[T1V] = 0
    st[T1AT] = at
    st[T2AT] = at
    st[TXBUSY] = 0
    st[TIAT] = NEVER
    st[IDLE] = 0
    st[WDRESET] = NEVER
    st[TAAA] = -NEVER
    st[TA55] = -NEVER
    power_on(sfr, st, at)
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


# -- pins and interrupts ---------------------------------------------------------------
@njit(cache=True)
def _pin(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, port: int, bit: int,
         level: int, now: int, pc: int) -> None:
    old = _i(pins[port]) >> bit & 1
    if port == P3 and old != level:
        tmod = _i(sfr[_TMOD])
        for n in range(2):
            if tmod >> (4 * n) & 0x0C:
                _sync(sfr, pins, st, n, now)
    pins[port] = (_i(pins[port]) | 1 << bit) if level else (_i(pins[port]) & ~(1 << bit) & 0xFF)
    if port != P3 or old == level:
        return
    tcon = _i(sfr[_TCON])
    if (bit == 2 or bit == 3) and old == 1 and level == 0:
        it = IT0 if bit == 2 else IT1
        if tcon & it:
            sfr[_TCON] = _i(sfr[_TCON]) | (IE0 if bit == 2 else IE1)
    if (bit == 4 or bit == 5) and old == 1 and level == 0:
        n = bit - 4
        tmod = _i(sfr[_TMOD]) >> (4 * n)
        if tmod & 0x04 and tcon & (TR0 if n == 0 else TR1):
            mode = _mode(sfr, n)
            if mode == 3:
                _fault(st, F_MODE3_T0 if n == 0 else F_MODE3_T1, pc)
                return
            v = st[T0V + 2 * n] + 1
            if v >= _wrap(mode):
                v = _i(sfr[_th(n)]) if mode == 2 else 0
                sfr[_TCON] = _i(sfr[_TCON]) | (TF0 if n == 0 else TF1)
            st[T0V + 2 * n] = v
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


@njit(cache=True)
def _requests(sfr: np.ndarray, pins: np.ndarray) -> int:
    tcon, scon, t2con = _i(sfr[_TCON]), _i(sfr[_SCON]), _i(sfr[_T2CON])
    p3 = _i(pins[P3])
    r = 0
    if tcon & IE0 or (not tcon & IT0 and not p3 & 0x04):
        r |= 0x01
    if tcon & TF0:
        r |= 0x02
    if tcon & IE1 or (not tcon & IT1 and not p3 & 0x08):
        r |= 0x04
    if tcon & TF1:
        r |= 0x08
    if scon & (RI | TI):
        r |= 0x10
    if t2con & (TF2 | EXF2):
        r |= 0x20
    if _i(sfr[_WDCON]) & WDIF:
        r |= WD_REQ
    return r


@njit(cache=True)
def _poll(sfr: np.ndarray, pins: np.ndarray) -> int:
    """The highest pending enabled request as vector | priority << 16, -1 none."""
    ie = _i(sfr[_IE])
    if not ie & EA:
        return -1
    if _i(sfr[_EIE]) & EWDI:
        ie |= WD_REQ
    req = _requests(sfr, pins) & ie
    if not req:
        return -1
    ip = _i(sfr[_IP]) | (WD_REQ if _i(sfr[_EIP0]) & EWDI else 0)
    best, best_prio = -1, -1
    for vector, m in ((0x03, 0x01), (0x0B, 0x02), (0x13, 0x04), (0x1B, 0x08), (0x23, 0x10),
                      (0x2B, 0x20), (WD_VECTOR, WD_REQ)):
        if req & m:
            prio = 1 if ip & m else 0
            if best < 0 or prio > best_prio:
                best, best_prio = vector, prio
    return best | best_prio << 16


@njit(cache=True, inline="always")
def pending(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray) -> int:
    """``Chip._pending``: -1, or vector | priority << 16; it ends idle mode."""
    if st[IRQ] == UNKNOWN:
        st[IRQ] = _poll(sfr, pins)
    best = _i(st[IRQ])
    if best >= 0 and st[IDLE]:
        st[IDLE] = 0
        sfr[_PCON] = _i(sfr[_PCON]) & ~IDL & 0xFF
    return best


@njit(cache=True, inline="always")
def vectored(sfr: np.ndarray, st: np.ndarray, vector: int) -> None:
    clear = IE0 if vector == 0x03 else (TF0 if vector == 0x0B else (
        IE1 if vector == 0x13 else (TF1 if vector == 0x1B else 0)))
    if clear:
        sfr[_TCON] = _i(sfr[_TCON]) & ~clear & 0xFF
    st[IRQ] = UNKNOWN


@njit(cache=True)
def _control(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, reg: int, v: int,
             now: int) -> None:
    if reg == C.IE and not (_i(sfr[_IE]) ^ v) & ~EA & 0xFF:
        st[IRQ] = UNKNOWN
        return
    if reg == C.TCON or reg == C.TMOD or reg == K.CKCON or reg == C.IE:
        _sync(sfr, pins, st, 0, now)
        _sync(sfr, pins, st, 1, now)
    if reg == C.T2CON or reg == K.CKCON or reg == C.RCAP2L or reg == C.RCAP2H or reg == C.IE:
        _t2_sync(sfr, st, now)
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


# -- the core's way in -----------------------------------------------------------------
@njit(cache=True, inline="always")
def read(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, addr: int, now: int) -> int:
    """A read of a chip SFR by an instruction at clock ``now``."""
    st[TOUCHED] = 1
    if addr == C.TL0 or addr == C.TH0 or addr == C.TL1 or addr == C.TH1:
        th, tl = _regs(sfr, pins, st, 0 if addr == C.TL0 or addr == C.TH0 else 1, now)
        return tl if addr == C.TL0 or addr == C.TL1 else th
    if addr == C.TL2 or addr == C.TH2 or addr == C.T2CON:
        _t2_sync(sfr, st, now)
        return _i(sfr[addr - 0x80])
    if addr == C.TCON:
        _sync(sfr, pins, st, 0, now)
        _sync(sfr, pins, st, 1, now)
        return _i(sfr[_TCON])
    if addr == C.SBUF:
        return _i(st[RXBUF])
    if addr == K.WDCON:
        _wd_sync(sfr, st, now)
        return _i(sfr[_WDCON])
    return _i(sfr[addr - 0x80])


@njit(cache=True, inline="always")
def write(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, out: np.ndarray, addr: int,
          v: int, now: int, pc: int) -> int:
    """A write to a chip SFR at clock ``now``, before the store: what the register takes."""
    st[TOUCHED] = 1
    if addr == C.TL0 or addr == C.TH0 or addr == C.TL1 or addr == C.TH1:
        _write_timer(sfr, pins, st, addr, v, now)
    elif addr == C.TL2 or addr == C.TH2:
        _t2_sync(sfr, st, now)
        sfr[addr - 0x80] = v
        st[DIRTY] = 1
    elif addr == C.SBUF:
        _write_sbuf(sfr, st, out, v, now, pc)
    elif addr == C.PCON:
        if v & PD:
            _fault(st, F_POWER_DOWN, pc)
        elif v & IDL:
            st[IDLE] = 1
    elif addr == C.P0 or addr == C.P1 or addr == C.P2 or addr == C.P3:
        _out(out, st, addr, now, v)
    elif addr == K.TA:
        _write_ta(st, v, now)
    elif addr == K.WDCON:
        return _write_wdcon(sfr, st, v, now)
    else:  # TCON TMOD CKCON T2CON RCAP2L RCAP2H IE IP SCON EIE EIP0
        _control(sfr, pins, st, addr, v, now)
        if addr == C.IE or addr == C.IP:
            st[HOLDREQ] = 1
    return v


# -- time ------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _next_event(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, ev: np.ndarray,
                pc: int) -> int:
    nxt = ev[0, 0] if st[NEV] else NEVER
    nxt = min(nxt, _overflow_at(sfr, pins, st, 0, pc), _overflow_at(sfr, pins, st, 1, pc))
    return _i(min(nxt, _t2_overflow_at(sfr, st), st[TIAT], _wd_event_at(sfr, st)))


@njit(cache=True)
def next_event(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, ev: np.ndarray,
               now: int, pc: int, ms: int) -> int:
    """``Chip.next_event``: the next event, and within ``ms`` clocks while awake."""
    st[DIRTY] = 0
    st[NEXT] = _next_event(sfr, pins, st, ev, pc)
    if st[IDLE] and pending(sfr, pins, st) < 0:
        return _i(st[NEXT])
    return _i(min(st[NEXT], now + ms))


@njit(cache=True)
def awake(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray) -> bool:
    return not st[IDLE] or pending(sfr, pins, st) >= 0


# -- the events' queue: a binary heap of rows (clock, seq, kind, a, b) ------------------
@njit(cache=True)
def _before(ev: np.ndarray, i: int, j: int) -> bool:
    return bool(ev[i, 0] < ev[j, 0] or (ev[i, 0] == ev[j, 0] and ev[i, 1] < ev[j, 1]))


@njit(cache=True)
def _swap(ev: np.ndarray, i: int, j: int) -> None:
    for k in range(5):
        t = ev[i, k]
        ev[i, k] = ev[j, k]
        ev[j, k] = t


@njit(cache=True)
def push(ev: np.ndarray, st: np.ndarray, at: int, kind: int, a: int, b: int) -> None:
    """An event (the caller has made room: ``st[NEV] < len(ev)``)."""
    st[SEQ] += 1
    i = st[NEV]
    st[NEV] = i + 1
    ev[i, 0] = at
    ev[i, 1] = st[SEQ]
    ev[i, 2] = kind
    ev[i, 3] = a
    ev[i, 4] = b
    while i > 0:
        parent = (i - 1) >> 1
        if not _before(ev, i, parent):
            break
        _swap(ev, i, parent)
        i = parent
    st[DIRTY] = 1


@njit(cache=True)
def push_pulses(ev: np.ndarray, st: np.ndarray, start: int, span: int, n: int,
                port: int, bit: int) -> None:
    """``n`` pulses spread evenly over ``span`` clocks from ``start`` (room made)."""
    for k in range(n):
        push(ev, st, start + (k + 1) * span // (n + 1), EV_PULSE, port << 8 | bit, 0)


@njit(cache=True)
def _pop(ev: np.ndarray, st: np.ndarray) -> None:
    last = st[NEV] - 1
    st[NEV] = last
    if last == 0:
        return
    for k in range(5):
        ev[0, k] = ev[last, k]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= last:
            break
        if c + 1 < last and _before(ev, c + 1, c):
            c += 1
        if not _before(ev, c, i):
            break
        _swap(ev, i, c)
        i = c


@njit(cache=True)
def events_due(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, ev: np.ndarray,
               out: np.ndarray, lvl: np.ndarray, now: int, pc: int) -> bool:
    """``Chip._events_due``; True where the watchdog reset the chip (the caller starts
    its core at 0 again)."""
    if _wd_event_at(sfr, st) <= now:
        _wd_sync(sfr, st, now)
        if st[WDRESET] <= now:
            _watchdog_reset(sfr, st, out, lvl, st[WDRESET])
            return True
    for n in range(2):
        while _overflow_at(sfr, pins, st, n, pc) <= now:
            _overflow(sfr, pins, st, n, pc)
    while _t2_overflow_at(sfr, st) <= now:
        _t2_overflow(sfr, st)
    if st[TIAT] <= now:
        st[TIAT] = NEVER
        sfr[_SCON] = _i(sfr[_SCON]) | TI
        st[IRQ] = UNKNOWN
    while st[NEV] and ev[0, 0] <= now:
        kind, a, b = ev[0, 2], ev[0, 3], ev[0, 4]
        _pop(ev, st)
        if kind == EV_PIN:
            _pin(sfr, pins, st, a >> 8, a & 7, b, now, pc)
        elif kind == EV_PULSE:
            _pin(sfr, pins, st, a >> 8, a & 7, 0, now, pc)
            _pin(sfr, pins, st, a >> 8, a & 7, 1, now, pc)
        else:
            _rx(sfr, st, a)
    return False


FRESH = follow_sources(globals(), __name__)  # the cache on disk, against every file's source

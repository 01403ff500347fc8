"""The DS89C420's peripherals, written once, on the chip's state in arrays, compiled by
numba: timers 0-2, the serial port, INT0/INT1, the interrupt poll, idle, the watchdog,
and the chip's queue of events (``chip`` describes their behaviour).

The state is one int64 array ``st`` (the indices below); the SFRs and pins are the
core's own memory; ``now`` is the core's clock and ``pc`` its PC, for a fault.  A fault
sets ``st[FAULT]`` (``regs.FAULTS`` holds the texts) and returns; the chip raises it as
``CpuFault``.  What the chip hands to the world (a byte sent, a port's latch written, a
watchdog reset) goes to ``out`` as rows of (kind, clock, value).  The compiled core
(``fast.run``) calls these functions itself; the Python core reaches them through the
chip's hooks on the SFRs in ``READS`` and ``WRITES``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from protocols.jit import cache_follows, njit_borrowed

from . import regs as R

_i: Callable[[Any], int] = np.int64  # type: ignore[assignment]

# st[]: the chip's state
(T0V, T0AT, T1V, T1AT, T2AT, RXBUF, TXBUSY, TIAT, IDLE, WDNEXT, WDRESET, TAAA, TA55, IRQ,
 DIRTY, NEXT, OVERRUNS, SEQ, NEV, NOUT, FAULT, FAULTPC, ASK, GIVEN, GIVEN_V, TOUCHED,
 HOLDREQ, NSENT, AWAKE_AT_END, NEXT_AT_END) = range(30)
ST_SIZE = 32
UNKNOWN = -2  # st[IRQ]: the poll is to be made again
# out[] rows' kinds: a byte sent (value, start clock), a watchdog reset; a port's latch
# written is the port's address as the kind
OUT_SENT, OUT_WDRESET = 0, 1
# events' kinds
EV_PIN, EV_PULSE, EV_RX = 0, 1, 2

_TCON, _TMOD, _CKCON, _T2CON, _SCON = (R.TCON - 0x80, R.TMOD - 0x80, R.CKCON - 0x80,
                                       R.T2CON - 0x80, R.SCON - 0x80)
_IE, _IP, _PCON, _WDCON, _EIE, _EIP0 = (R.IE - 0x80, R.IP - 0x80, R.PCON - 0x80,
                                        R.WDCON - 0x80, R.EIE - 0x80, R.EIP0 - 0x80)
_TH0, _TH1, _TL2, _TH2, _RCAP2L, _RCAP2H = (R.TH0 - 0x80, R.TH1 - 0x80, R.TL2 - 0x80,
                                            R.TH2 - 0x80, R.RCAP2L - 0x80, R.RCAP2H - 0x80)
_VECTORS = np.array([v for v, _m, _c in R.SOURCES], dtype=np.int64)
_MASKS = np.array([m for _v, m, _c in R.SOURCES], dtype=np.int64)
_CLEARS = np.array([c for _v, _m, c in R.SOURCES], dtype=np.int64)
#: the SFRs the chip reads and writes (the Python core's hooks, the compiled core's claim)
READS = (R.TL0, R.TH0, R.TL1, R.TH1, R.TL2, R.TH2, R.TCON, R.T2CON, R.SBUF, R.WDCON)
WRITES = (R.TL0, R.TH0, R.TL1, R.TH1, R.TL2, R.TH2, R.TCON, R.TMOD, R.CKCON, R.T2CON,
          R.RCAP2L, R.RCAP2H, R.IE, R.IP, R.SCON, R.SBUF, R.PCON, *R.PORTS, R.EIE, R.EIP0,
          R.TA, R.WDCON)


#: the files of the compiled core and chip, whose compiled functions call each other's
FILES = ("isa.py", "regs.py", "cpu.py", "chip.py", "periph.py", "fast.py", "fastcpu.py")


def follow_sources(namespace: dict[str, Any], name: str) -> bool:
    """The compiled functions of a module (its ``globals()``) compiled afresh once any of
    ``FILES`` changed (``sim.kernel.cache_follows``); whether they will be."""
    here = Path(__file__).parent
    return cache_follows(namespace, [str(here / n) for n in FILES], name)


def new_state() -> np.ndarray:
    st = np.zeros(ST_SIZE, dtype=np.int64)
    st[TIAT] = st[WDRESET] = R.NEVER
    st[TAAA] = st[TA55] = -R.NEVER
    st[IRQ] = UNKNOWN
    st[DIRTY] = 1
    st[ASK] = st[GIVEN] = -1
    return st


@njit_borrowed()
def _fault(st: np.ndarray, code: int, pc: int) -> None:
    if st[FAULT] == 0:
        st[FAULT] = code
        st[FAULTPC] = pc


# -- timers 0 and 1 --------------------------------------------------------------------
@njit_borrowed()
def _mode(sfr: np.ndarray, n: int) -> int:
    return (_i(sfr[_TMOD]) >> (4 * n)) & 0x03


@njit_borrowed()
def _wrap(mode: int) -> int:
    return 0x2000 if mode == 0 else (0x10000 if mode == 1 else 0x100)


@njit_borrowed()
def _counts_clocks(sfr: np.ndarray, pins: np.ndarray, n: int) -> bool:
    tmod = _i(sfr[_TMOD]) >> (4 * n)
    if not _i(sfr[_TCON]) & (R.TR0 if n == 0 else R.TR1):
        return False
    if tmod & 0x04:
        return False
    if tmod & 0x08:
        return (_i(pins[R.P3]) & (0x04 if n == 0 else 0x08)) != 0
    return True


@njit_borrowed()
def _prescale(sfr: np.ndarray, n: int) -> int:
    return 4 if _i(sfr[_CKCON]) & (0x08 if n == 0 else 0x10) else 12


@njit_borrowed()
def _th(n: int) -> int:
    return _TH0 if n == 0 else _TH1


@njit_borrowed()
def _sync(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, now: int) -> None:
    mode = _mode(sfr, n)
    if mode != 3:
        v = st[T0V + 2 * n]
        if _counts_clocks(sfr, pins, n):
            p = _prescale(sfr, n)
            v += now // p - st[T0AT + 2 * n] // p
        wrap = _wrap(mode)
        if v >= wrap:
            sfr[_TCON] = _i(sfr[_TCON]) | (R.TF0 if n == 0 else R.TF1)
            st[IRQ] = UNKNOWN
            if mode == 2:
                th = _i(sfr[_th(n)])
                v = th + (v - 0x100) % (0x100 - th)
            else:
                v %= wrap
        st[T0V + 2 * n] = v
    st[T0AT + 2 * n] = now


@njit_borrowed()
def _overflow_at(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, pc: int) -> int:
    if not _i(sfr[_IE]) & (0x02 if n == 0 else 0x08) or not _counts_clocks(sfr, pins, n):
        return R.NEVER
    mode = _mode(sfr, n)
    if mode == 3:
        _fault(st, R.F_MODE3_T0 if n == 0 else R.F_MODE3_T1, pc)
        return R.NEVER
    p = _prescale(sfr, n)
    return _i((st[T0AT + 2 * n] // p + _wrap(mode) - st[T0V + 2 * n]) * p)


@njit_borrowed()
def _overflow(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, n: int, pc: int) -> None:
    at = _overflow_at(sfr, pins, st, n, pc)
    st[T0V + 2 * n] = _i(sfr[_th(n)]) if _mode(sfr, n) == 2 else 0
    st[T0AT + 2 * n] = at
    sfr[_TCON] = _i(sfr[_TCON]) | (R.TF0 if n == 0 else R.TF1)
    st[IRQ] = UNKNOWN


@njit_borrowed()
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


@njit_borrowed()
def _write_timer(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, reg: int, v: int,
                 now: int) -> None:
    n = 0 if reg == R.TL0 or reg == R.TH0 else 1
    th, tl = _regs(sfr, pins, st, n, now)
    if reg == R.TL0 or reg == R.TL1:
        tl = v
    else:
        th = v
    mode = _mode(sfr, n)
    st[T0V + 2 * n] = ((th << 5) | (tl & 0x1F)) if mode == 0 else (tl if mode == 2
                                                                    else th << 8 | tl)
    st[T0AT + 2 * n] = now
    st[DIRTY] = 1


# -- timer 2 ---------------------------------------------------------------------------
@njit_borrowed()
def _t2_baud(sfr: np.ndarray) -> bool:
    return (_i(sfr[_T2CON]) & (R.RCLK | R.TCLK)) != 0


@njit_borrowed()
def _t2_prescale(sfr: np.ndarray) -> int:
    if _t2_baud(sfr):
        return 2
    return 4 if _i(sfr[_CKCON]) & 0x20 else 12


@njit_borrowed()
def _t2_value(sfr: np.ndarray) -> int:
    return _i(sfr[_TH2]) << 8 | _i(sfr[_TL2])


@njit_borrowed()
def _t2_overflow_at(sfr: np.ndarray, st: np.ndarray) -> int:
    if not _i(sfr[_IE]) & 0x20 or not _i(sfr[_T2CON]) & R.TR2 or _t2_baud(sfr):
        return R.NEVER
    p = _t2_prescale(sfr)
    return _i((st[T2AT] // p + 0x10000 - _t2_value(sfr)) * p)


@njit_borrowed()
def _t2_sync(sfr: np.ndarray, st: np.ndarray, now: int) -> None:
    if _i(sfr[_T2CON]) & R.TR2:
        p = _t2_prescale(sfr)
        v = _t2_value(sfr) + now // p - st[T2AT] // p
        if v > 0xFFFF:
            cap = _i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])
            v = cap + (v - 0x10000) % (0x10000 - cap)
            if not _t2_baud(sfr):
                sfr[_T2CON] = _i(sfr[_T2CON]) | R.TF2
                st[IRQ] = UNKNOWN
        sfr[_TH2] = v >> 8 & 0xFF
        sfr[_TL2] = v & 0xFF
    st[T2AT] = now


@njit_borrowed()
def _t2_overflow(sfr: np.ndarray, st: np.ndarray) -> None:
    at = _t2_overflow_at(sfr, st)
    cap = _i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])
    sfr[_TH2] = cap >> 8
    sfr[_TL2] = cap & 0xFF
    st[T2AT] = at
    if not _t2_baud(sfr):
        sfr[_T2CON] = _i(sfr[_T2CON]) | R.TF2
        st[IRQ] = UNKNOWN


# -- serial port -----------------------------------------------------------------------
@njit_borrowed()
def bit_clocks(sfr: np.ndarray) -> int:
    """Clocks per bit of the rate the firmware set up, 0 if no source runs."""
    if _t2_baud(sfr):
        if not _i(sfr[_T2CON]) & R.TR2:
            return 0
        return 32 * (0x10000 - (_i(sfr[_RCAP2H]) << 8 | _i(sfr[_RCAP2L])))
    tmod = _i(sfr[_TMOD]) >> 4
    if not _i(sfr[_TCON]) & R.TR1 or tmod & 0x04:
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
    div = 16 if _i(sfr[_PCON]) & R.SMOD else 32
    return div * per * _prescale(sfr, 1)


@njit_borrowed()
def _out(out: np.ndarray, st: np.ndarray, kind: int, clock: int, value: int) -> None:
    k = st[NOUT]
    out[k, 0] = kind
    out[k, 1] = clock
    out[k, 2] = value
    st[NOUT] = k + 1


@njit_borrowed()
def _write_sbuf(sfr: np.ndarray, st: np.ndarray, out: np.ndarray, v: int, now: int,
                pc: int) -> None:
    bit = bit_clocks(sfr)
    if bit == 0:
        _fault(st, R.F_NO_BAUD, pc)
        return
    edge = -(-now // bit) * bit
    start = max(edge, st[TXBUSY])
    _out(out, st, OUT_SENT, start, v)
    st[NSENT] += 1
    st[TXBUSY] = start + 10 * bit
    st[TIAT] = start + 9 * bit
    st[DIRTY] = 1


@njit_borrowed()
def _rx(sfr: np.ndarray, st: np.ndarray, byte: int) -> None:
    scon = _i(sfr[_SCON])
    if not scon & R.REN:
        return
    if scon & R.RI:
        st[OVERRUNS] += 1
        return
    st[RXBUF] = byte
    sfr[_SCON] = scon | R.RI
    st[IRQ] = UNKNOWN


# -- the watchdog ----------------------------------------------------------------------
@njit_borrowed()
def _wd_interval(sfr: np.ndarray) -> int:
    return 1 << (17 + 3 * (_i(sfr[_CKCON]) >> 6))


@njit_borrowed()
def _wd_event_at(sfr: np.ndarray, st: np.ndarray) -> int:
    if _i(sfr[_WDCON]) & R.EWT or _i(sfr[_EIE]) & R.EWDI:
        return _i(min(st[WDNEXT], st[WDRESET]))
    return _i(st[WDRESET])


@njit_borrowed()
def _wd_sync(sfr: np.ndarray, st: np.ndarray, now: int) -> None:
    if st[WDNEXT] > now:
        return
    interval = _wd_interval(sfr)
    first = st[WDNEXT]
    st[WDNEXT] += ((now - first) // interval + 1) * interval
    wdcon = _i(sfr[_WDCON])
    sfr[_WDCON] = wdcon | R.WDIF
    if wdcon & R.EWT and st[WDRESET] == R.NEVER:
        st[WDRESET] = first + R.WD_RESET_CLOCKS
    st[IRQ] = UNKNOWN


@njit_borrowed()
def _write_ta(st: np.ndarray, v: int, now: int) -> None:
    if v == 0xAA:
        st[TAAA] = now
        st[TA55] = -R.NEVER
    elif v == 0x55 and now - st[TAAA] <= R.TA_WINDOW:
        st[TA55] = now
    else:
        st[TAAA] = -R.NEVER
        st[TA55] = -R.NEVER


@njit_borrowed()
def _write_wdcon(sfr: np.ndarray, st: np.ndarray, v: int, now: int) -> int:
    _wd_sync(sfr, st, now)
    old = _i(sfr[_WDCON])
    if now - st[TA55] > R.TA_WINDOW:
        v = (v & ~R.WD_PROTECTED & 0xFF) | (old & R.WD_PROTECTED)
    elif v & R.RWT:
        st[WDNEXT] = now + _wd_interval(sfr)
        st[WDRESET] = R.NEVER
        v &= ~R.RWT & 0xFF
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN
    return v


@njit_borrowed()
def power_on(sfr: np.ndarray, st: np.ndarray, at: int) -> None:
    sfr[_CKCON] = 0x01
    st[WDNEXT] = at + _wd_interval(sfr)


@njit_borrowed()
def _watchdog_reset(sfr: np.ndarray, st: np.ndarray, out: np.ndarray, lvl: np.ndarray,
                    at: int) -> None:
    """The chip's registers as after power-on (the core's, as ``Cpu.reset(ram=False)``:
    the caller sets the PC to 0 and drops the held instruction), RAM kept."""
    keep = _i(sfr[_WDCON]) & (R.EWT | R.POR)
    sfr[:] = 0
    for p in R.PORTS:
        sfr[p - 0x80] = 0xFF
    sfr[R.SP - 0x80] = 0x07
    lvl[0] = -1
    lvl[1] = 0
    lvl[2] = -1
    lvl[3] = -1
    sfr[_WDCON] = keep | R.WTRF
    _out(out, st, OUT_WDRESET, at, 0)
    st[T0V] = 0
    st[T0AT] = at
    st[T1V] = 0
    st[T1AT] = at
    st[T2AT] = at
    st[TXBUSY] = 0
    st[TIAT] = R.NEVER
    st[IDLE] = 0
    st[WDRESET] = R.NEVER
    st[TAAA] = -R.NEVER
    st[TA55] = -R.NEVER
    power_on(sfr, st, at)
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


# -- pins and interrupts ---------------------------------------------------------------
@njit_borrowed()
def _pin(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, port: int, bit: int,
         level: int, now: int, pc: int) -> None:
    old = _i(pins[port]) >> bit & 1
    if port == R.P3 and old != level:
        tmod = _i(sfr[_TMOD])
        for n in range(2):
            if tmod >> (4 * n) & 0x0C:
                _sync(sfr, pins, st, n, now)
    pins[port] = (_i(pins[port]) | 1 << bit) if level else (_i(pins[port]) & ~(1 << bit) & 0xFF)
    if port != R.P3 or old == level:
        return
    tcon = _i(sfr[_TCON])
    if (bit == 2 or bit == 3) and old == 1 and level == 0:
        it = R.IT0 if bit == 2 else R.IT1
        if tcon & it:
            sfr[_TCON] = _i(sfr[_TCON]) | (R.IE0 if bit == 2 else R.IE1)
    if (bit == 4 or bit == 5) and old == 1 and level == 0:
        n = bit - 4
        tmod = _i(sfr[_TMOD]) >> (4 * n)
        if tmod & 0x04 and tcon & (R.TR0 if n == 0 else R.TR1):
            mode = _mode(sfr, n)
            if mode == 3:
                _fault(st, R.F_MODE3_T0 if n == 0 else R.F_MODE3_T1, pc)
                return
            v = st[T0V + 2 * n] + 1
            if v >= _wrap(mode):
                v = _i(sfr[_th(n)]) if mode == 2 else 0
                sfr[_TCON] = _i(sfr[_TCON]) | (R.TF0 if n == 0 else R.TF1)
            st[T0V + 2 * n] = v
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


@njit_borrowed()
def _requests(sfr: np.ndarray, pins: np.ndarray) -> int:
    tcon, scon, t2con = _i(sfr[_TCON]), _i(sfr[_SCON]), _i(sfr[_T2CON])
    p3 = _i(pins[R.P3])
    r = 0
    if tcon & R.IE0 or (not tcon & R.IT0 and not p3 & 0x04):
        r |= 0x01
    if tcon & R.TF0:
        r |= 0x02
    if tcon & R.IE1 or (not tcon & R.IT1 and not p3 & 0x08):
        r |= 0x04
    if tcon & R.TF1:
        r |= 0x08
    if scon & (R.RI | R.TI):
        r |= 0x10
    if t2con & (R.TF2 | R.EXF2):
        r |= 0x20
    if _i(sfr[_WDCON]) & R.WDIF:
        r |= R.WD_REQ
    return r


@njit_borrowed()
def poll(sfr: np.ndarray, pins: np.ndarray) -> int:
    """The highest pending enabled request as vector | priority << 16, -1 none."""
    ie = _i(sfr[_IE])
    if not ie & R.EA:
        return -1
    if _i(sfr[_EIE]) & R.EWDI:
        ie |= R.WD_REQ
    req = _requests(sfr, pins) & ie
    if not req:
        return -1
    ip = _i(sfr[_IP]) | (R.WD_REQ if _i(sfr[_EIP0]) & R.EWDI else 0)
    best, best_prio = -1, -1
    for k in range(_VECTORS.shape[0]):
        vector, m = _VECTORS[k], _MASKS[k]
        if req & m:
            prio = 1 if ip & m else 0
            if best < 0 or prio > best_prio:
                best, best_prio = vector, prio
    return best | best_prio << 16


@njit_borrowed(inline="always")
def pending(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray) -> int:
    """``Chip._pending``: -1, or vector | priority << 16; it ends idle mode."""
    if st[IRQ] == UNKNOWN:
        st[IRQ] = poll(sfr, pins)
    best = _i(st[IRQ])
    if best >= 0 and st[IDLE]:
        st[IDLE] = 0
        sfr[_PCON] = _i(sfr[_PCON]) & ~R.IDL & 0xFF
    return best


@njit_borrowed(inline="always")
def vectored(sfr: np.ndarray, st: np.ndarray, vector: int) -> None:
    clear = 0
    for k in range(_VECTORS.shape[0]):
        if _VECTORS[k] == vector:
            clear = _CLEARS[k]
    if clear:
        sfr[_TCON] = _i(sfr[_TCON]) & ~clear & 0xFF
    st[IRQ] = UNKNOWN


@njit_borrowed()
def _control(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, reg: int, v: int,
             now: int) -> None:
    if reg == R.IE and not (_i(sfr[_IE]) ^ v) & ~R.EA & 0xFF:
        st[IRQ] = UNKNOWN
        return
    if reg == R.TCON or reg == R.TMOD or reg == R.CKCON or reg == R.IE:
        _sync(sfr, pins, st, 0, now)
        _sync(sfr, pins, st, 1, now)
    if reg == R.T2CON or reg == R.CKCON or reg == R.RCAP2L or reg == R.RCAP2H or reg == R.IE:
        _t2_sync(sfr, st, now)
    st[DIRTY] = 1
    st[IRQ] = UNKNOWN


# -- the core's way in -----------------------------------------------------------------
@njit_borrowed()
def read(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, addr: int, now: int) -> int:
    """A read of a chip SFR by an instruction at clock ``now``."""
    st[TOUCHED] = 1
    if addr == R.TL0 or addr == R.TH0 or addr == R.TL1 or addr == R.TH1:
        th, tl = _regs(sfr, pins, st, 0 if addr == R.TL0 or addr == R.TH0 else 1, now)
        return tl if addr == R.TL0 or addr == R.TL1 else th
    if addr == R.TL2 or addr == R.TH2 or addr == R.T2CON:
        _t2_sync(sfr, st, now)
        return _i(sfr[addr - 0x80])
    if addr == R.TCON:
        _sync(sfr, pins, st, 0, now)
        _sync(sfr, pins, st, 1, now)
        return _i(sfr[_TCON])
    if addr == R.SBUF:
        return _i(st[RXBUF])
    if addr == R.WDCON:
        _wd_sync(sfr, st, now)
        return _i(sfr[_WDCON])
    return _i(sfr[addr - 0x80])


@njit_borrowed()
def write(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, out: np.ndarray, addr: int,
          v: int, now: int, pc: int) -> int:
    """A write to a chip SFR at clock ``now``, before the store: what the register takes."""
    st[TOUCHED] = 1
    if addr == R.TL0 or addr == R.TH0 or addr == R.TL1 or addr == R.TH1:
        _write_timer(sfr, pins, st, addr, v, now)
    elif addr == R.TL2 or addr == R.TH2:
        _t2_sync(sfr, st, now)
        sfr[addr - 0x80] = v
        st[DIRTY] = 1
    elif addr == R.SBUF:
        _write_sbuf(sfr, st, out, v, now, pc)
    elif addr == R.PCON:
        if v & R.PD:
            _fault(st, R.F_POWER_DOWN, pc)
        elif v & R.IDL:
            st[IDLE] = 1
    elif addr == R.P0 or addr == R.P1 or addr == R.P2 or addr == R.P3:
        _out(out, st, addr, now, v)
    elif addr == R.TA:
        _write_ta(st, v, now)
    elif addr == R.WDCON:
        return _write_wdcon(sfr, st, v, now)
    else:  # TCON TMOD CKCON T2CON RCAP2L RCAP2H IE IP SCON EIE EIP0
        _control(sfr, pins, st, addr, v, now)
        if addr == R.IE or addr == R.IP:
            st[HOLDREQ] = 1
    return v


# -- time ------------------------------------------------------------------------------
@njit_borrowed(inline="always")
def _next_event(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, ev: np.ndarray,
                pc: int) -> int:
    nxt = ev[0, 0] if st[NEV] else R.NEVER
    nxt = min(nxt, _overflow_at(sfr, pins, st, 0, pc), _overflow_at(sfr, pins, st, 1, pc))
    return _i(min(nxt, _t2_overflow_at(sfr, st), st[TIAT], _wd_event_at(sfr, st)))


@njit_borrowed()
def next_event(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray, ev: np.ndarray,
               now: int, pc: int, ms: int) -> int:
    """``Chip.next_event``: the next event, and within ``ms`` clocks while awake."""
    st[DIRTY] = 0
    st[NEXT] = _next_event(sfr, pins, st, ev, pc)
    if st[IDLE] and pending(sfr, pins, st) < 0:
        return _i(st[NEXT])
    return _i(min(st[NEXT], now + ms))


@njit_borrowed()
def awake(sfr: np.ndarray, pins: np.ndarray, st: np.ndarray) -> bool:
    return not st[IDLE] or pending(sfr, pins, st) >= 0


# -- the events' queue: a binary heap of rows (clock, seq, kind, a, b) ------------------
@njit_borrowed()
def _before(ev: np.ndarray, i: int, j: int) -> bool:
    return bool(ev[i, 0] < ev[j, 0] or (ev[i, 0] == ev[j, 0] and ev[i, 1] < ev[j, 1]))


@njit_borrowed()
def _swap(ev: np.ndarray, i: int, j: int) -> None:
    for k in range(5):
        t = ev[i, k]
        ev[i, k] = ev[j, k]
        ev[j, k] = t


@njit_borrowed()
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


@njit_borrowed()
def push_pulses(ev: np.ndarray, st: np.ndarray, start: int, span: int, n: int,
                port: int, bit: int) -> None:
    """``n`` pulses spread evenly over ``span`` clocks from ``start`` (room made)."""
    for k in range(n):
        push(ev, st, start + (k + 1) * span // (n + 1), EV_PULSE, port << 8 | bit, 0)


@njit_borrowed()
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


@njit_borrowed()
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
        st[TIAT] = R.NEVER
        sfr[_SCON] = _i(sfr[_SCON]) | R.TI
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

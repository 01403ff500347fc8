"""The DS89C420 around the core: timers 0-2, the serial port, external interrupts, idle.

Peripherals are event-driven, not stepped: a timer keeps its count at the clock it was
last written or read and the clock it will next overflow, so a firmware asleep in idle
mode costs nothing until the next event, and the core runs instructions only up to it.

- **Timers 0 and 1**, modes 0-2 (13-bit, 16-bit, 8-bit auto-reload), counting clocks
  divided by 12 (or by 4 where CKCON's T0M/T1M say so), gated by INT0/INT1 where GATE is
  set; counting T0/T1 pin edges where C/T is set.  Mode 3 is refused (``CpuFault``).
- **Timer 2**, 16-bit auto-reload from RCAP2, and the baud-rate generator (RCLK/TCLK).
- **Serial port**, mode 1 (8 data bits, one stop bit) at the rate timer 1 (SMOD doubles
  it) or timer 2 makes.  A byte written to SBUF starts at the next bit-clock edge, or
  when the byte before it has ended; TI rises at its stop bit.  A byte arriving from the
  line is in SBUF with RI at its stop bit, if REN is set and RI is clear; otherwise it is
  lost (counted in ``overruns``).  :attr:`Chip.baud` is the rate the firmware set up.
- **INT0/INT1** on P3.2/P3.3: falling edges (IT0/IT1 set) or low levels.
- **Interrupts**: IE, IP, the six 8052 sources in their fixed order within a level.
- **Idle** (PCON.0): the core sleeps until an enabled interrupt; power-down (PCON.1) is
  a fault, since only a reset would end it.
- **Watchdog timer** (WDCON, CKCON.WD1:WD0, EIE.EWDI, EIP0.4, timed access through TA):
  free-running from reset; a timeout every 2^17, 2^20, 2^23 or 2^26 clocks sets WDIF
  (with EWDI an interrupt at 0x63); with EWT set, 512 clocks after a timeout the chip
  resets unless RWT restarted the count. RWT, EWT, WDIF and POR change only within three
  clocks of a timed-access write of 0AAh then 055h to TA. A watchdog reset keeps
  internal RAM and sets WTRF (``watchdog_resets`` counts them).

The world meets the chip through :meth:`Chip.set_pin` (a pin level from a given clock)
and :meth:`Chip.receive` (a byte on RXD, complete at a given clock); what the firmware
sends is in :attr:`Chip.sent` as (byte, start clock).
"""

from __future__ import annotations

import functools
import heapq
from dataclasses import dataclass, field

from . import cpu as C
from .cpu import Cpu, CpuFault

CLOCK_HZ = 11_059_200
CKCON = 0x8E
T2MOD = 0xC9
TA, WDCON, EIE, EIP0 = 0xC7, 0xD8, 0xE8, 0xF8

# TCON, SCON, T2CON, IE bits
TF1, TR1, TF0, TR0, IE1, IT1, IE0, IT0 = 0x80, 0x40, 0x20, 0x10, 0x08, 0x04, 0x02, 0x01
SM0, SM1, REN, TI, RI = 0x80, 0x40, 0x10, 0x02, 0x01
TF2, EXF2, RCLK, TCLK, TR2, CP_RL2 = 0x80, 0x40, 0x20, 0x10, 0x04, 0x01
EA = 0x80
IDL, PD, SMOD = 0x01, 0x02, 0x80
# WDCON bits; EIE's and EIP0's watchdog bit
RWT, EWT, WTRF, WDIF, POR = 0x01, 0x02, 0x04, 0x08, 0x40
WD_PROTECTED = RWT | EWT | WDIF | POR
EWDI = 0x10
WD_RESET_CLOCKS = 512
TA_WINDOW = 3  # clocks: 0AAh to 055h, and 055h to the protected write
WD_VECTOR, WD_REQ = 0x63, 0x100  # its request bit beside IE's (IE.6 is the DS89C420's ES1)

# (vector, IE/IP bit) in the order the chip polls them within a priority level
SOURCES = ((0x03, 0x01), (0x0B, 0x02), (0x13, 0x04), (0x1B, 0x08), (0x23, 0x10),
           (0x2B, 0x20), (WD_VECTOR, WD_REQ))
NEVER = 1 << 62


@dataclass
class _Timer:
    n: int  # 0 or 1
    value: int = 0  # the count at ``at`` (TH << 8 | TL)
    at: int = 0  # the clock of ``value``


@dataclass
class Chip:
    code: bytes
    limit: int | None = None
    clock_hz: int = CLOCK_HZ
    #: the core's compiled path (``Cpu(fast=...)``): by default where numba compiles it
    fast: bool | None = None
    cpu: Cpu = field(init=False)
    sent: list[tuple[int, int]] = field(default_factory=list)  # (byte, start clock)
    overruns: int = 0
    #: every write to a port's latch, as (clock, value): what the pins drive out
    port_log: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    #: the clocks of the watchdog's resets
    watchdog_resets: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.cpu = Cpu(self.code, limit=self.limit, fast=self.fast)
        c = self.cpu
        self._t = [_Timer(0), _Timer(1)]
        self._t2_at = 0
        self._rx_buf = 0
        self._tx_busy_until = 0  # the clock the byte being sent ends
        self._ti_at = NEVER
        self._events: list[tuple[int, int, str, int, int]] = []  # (clock, seq, kind, a, b)
        self._seq = 0
        self._dirty = True
        self._next = 0
        self._irq: tuple[tuple[int, int] | None] | None = None  # the cached poll
        self.idle = False
        self._wd_next = 0  # the clock of the watchdog's next timeout
        self._wd_reset_at = NEVER
        self._ta = (-NEVER, -NEVER)  # the clocks of TA's last 0AAh, and of its 055h after it
        for reg in (C.TL0, C.TH0, C.TL1, C.TH1):
            c.on_read(reg, functools.partial(self._read_timer, reg))
            c.on_write(reg, functools.partial(self._write_timer, reg))
        for reg in (C.TL2, C.TH2):
            c.on_read(reg, functools.partial(self._read_t2, reg))
            c.on_write(reg, functools.partial(self._write_t2, reg))
        for reg in (C.TCON, C.TMOD, CKCON, C.T2CON, C.RCAP2L, C.RCAP2H, C.IE, C.IP, C.SCON):
            c.on_write(reg, functools.partial(self._control, reg))
        c.on_read(C.TCON, self._read_tcon)
        c.on_read(C.T2CON, self._read_t2con)
        c.on_write(C.SBUF, self._write_sbuf)
        c.on_read(C.SBUF, lambda: self._rx_buf)
        c.on_write(C.PCON, self._write_pcon)
        for port in C.PORTS:
            self.port_log[port] = []
            c.on_write(port, functools.partial(self._log_port, port))
        for reg in (EIE, EIP0):
            c.on_write(reg, functools.partial(self._control, reg))
        c.on_write(TA, self._write_ta)
        c.on_write(WDCON, self._write_wdcon)
        c.on_read(WDCON, self._read_wdcon)
        self._power_on()
        c.pending = self._pending
        c.on_vector = self._vectored
        c.on_ea_write(self._ea_written)

    def _power_on(self, at: int = 0) -> None:
        """Reset values the core does not know (the chip out of reset at clock ``at``)."""
        self.cpu.sfr[CKCON - 0x80] = 0x01  # the DS89C420's reset value
        self._wd_next = at + self._wd_interval()

    def _log_port(self, port: int, v: int) -> None:
        self.port_log[port].append((self.cpu.cycles, v))

    # -- time --------------------------------------------------------------------------
    def seconds(self, clock: int) -> float:
        return clock / self.clock_hz

    def clock(self, seconds: float) -> int:
        return int(round(seconds * self.clock_hz))

    # -- the world ---------------------------------------------------------------------
    def set_pin(self, at: int, port: int, bit: int, level: int) -> None:
        """Pin ``bit`` of ``port`` driven to ``level`` from clock ``at`` (not before the
        chip's present clock)."""
        self._push(max(at, self.cpu.cycles), "pin", port << 8 | bit, level)

    def pulse(self, at: int, port: int, bit: int) -> None:
        """A low-going pulse on pin ``bit`` of ``port`` at clock ``at``: one falling edge,
        and the pin high again straight after (one event, not two: a position sensor at
        speed sends 16,000 a second)."""
        self._push(max(at, self.cpu.cycles), "pulse", port << 8 | bit, 0)

    def pulses(self, start: int, span: int, n: int, port: int, bit: int) -> None:
        """``n`` pulses spread evenly over ``span`` clocks from ``start``."""
        for k in range(n):
            self.pulse(start + (k + 1) * span // (n + 1), port, bit)

    def receive(self, byte: int, done_at: int) -> None:
        """A byte on RXD whose stop bit is at clock ``done_at``."""
        self._push(max(done_at, self.cpu.cycles), "rx", byte, 0)

    def _push(self, at: int, kind: str, a: int, b: int) -> None:
        self._seq += 1
        heapq.heappush(self._events, (at, self._seq, kind, a, b))
        self._dirty = True

    # -- running -----------------------------------------------------------------------
    def run_until(self, target: int) -> None:
        """Run the firmware (or sleep in idle) until clock ``target``."""
        cpu = self.cpu
        while cpu.cycles < target:
            if self._dirty:
                self._dirty = False
                self._next = self._next_event()
            stop = min(self._next, target)
            if self.idle and self._pending() is None:  # asleep: on to the next event
                cpu.cycles = max(cpu.cycles, stop)
            else:
                step, fast = cpu.step, cpu.run_fast
                while cpu.cycles < stop and not self._dirty and not self.idle:
                    if fast(stop):  # the compiled path, up to the next claimed SFR
                        step()
            if cpu.cycles >= self._next:
                self._events_due(cpu.cycles)
                self._dirty = True

    def read_sfr(self, addr: int) -> int:
        """What an instruction reading SFR ``addr`` would read now (a timer's count, a
        flag the watchdog has set): for a debugger, or a test."""
        return self.cpu.rd(addr)

    def run_awake(self, limit: int) -> None:
        """Run while the firmware is awake and has sent nothing, up to clock ``limit`` (in
        steps of 256 clocks)."""
        sent = len(self.sent)
        while self.awake() and len(self.sent) == sent and self.cpu.cycles < limit:
            self.run_until(min(limit, self.cpu.cycles + 256))

    def awake(self) -> bool:
        """Whether the core runs instructions now: not asleep in idle mode, or an
        interrupt waits that would wake it."""
        return not self.idle or self._pending() is not None

    def tx_done(self) -> int:
        """The clock the byte being sent leaves the line (its stop bit's end), NEVER if
        none: where the next byte may start."""
        return self._tx_busy_until if self._ti_at < NEVER else NEVER

    def next_event(self) -> int:
        """The clock by which the chip must run again without input: its next event, and
        within a millisecond while it is awake (a firmware that polls instead of sleeping
        in idle mode runs in 1 ms steps)."""
        self._dirty = False
        self._next = self._next_event()
        if self.idle and self._pending() is None:
            return self._next
        return min(self._next, self.cpu.cycles + self.clock_hz // 1000)

    def _next_event(self) -> int:
        nxt = self._events[0][0] if self._events else NEVER
        for t in self._t:
            nxt = min(nxt, self._overflow_at(t))
        nxt = min(nxt, self._t2_overflow_at(), self._ti_at, self._wd_event_at())
        return nxt

    def _events_due(self, now: int) -> None:
        if self._wd_event_at() <= now:
            self._wd_sync(now)
            if self._wd_reset_at <= now:
                self._watchdog_reset(self._wd_reset_at)
                return
        for t in self._t:
            while self._overflow_at(t) <= now:
                self._overflow(t)
        while self._t2_overflow_at() <= now:
            self._t2_overflow()
        if self._ti_at <= now:
            self._ti_at = NEVER
            self._sfr_or(C.SCON, TI)
            self._irq = None
        while self._events and self._events[0][0] <= now:
            at, _, kind, a, b = heapq.heappop(self._events)
            if kind == "pin":
                self._pin(at, a >> 8, a & 7, b)
            elif kind == "pulse":
                self._pin(at, a >> 8, a & 7, 0)
                self._pin(at, a >> 8, a & 7, 1)
            else:
                self._rx(a)

    # -- SFR helpers -------------------------------------------------------------------
    def _sfr(self, reg: int) -> int:
        return self.cpu.sfr[reg - 0x80]

    def _sfr_or(self, reg: int, m: int) -> None:
        self.cpu.sfr[reg - 0x80] |= m

    def _ea_written(self) -> None:
        self._irq = None  # which interrupt waits; the overflows to come do not change

    def _control(self, reg: int, v: int) -> None:
        """Before a control register changes: every count settled under the old value.
        An IE write that changes only EA changes which interrupt waits, nothing else."""
        if reg == C.IE and not (self.cpu.sfr[0x28] ^ v) & ~EA & 0xFF:
            self._irq = None
            return
        if reg in (C.TCON, C.TMOD, CKCON, C.IE):
            for t in self._t:
                self._sync(t)
        if reg in (C.T2CON, CKCON, C.RCAP2L, C.RCAP2H, C.IE):
            self._t2_sync()
        self._dirty = True
        self._irq = None

    # -- timers 0 and 1 ----------------------------------------------------------------
    def _mode(self, t: _Timer) -> int:
        return (self.cpu.sfr[C.TMOD - 0x80] >> (4 * t.n)) & 0x03

    def _counts_clocks(self, t: _Timer) -> bool:
        sfr = self.cpu.sfr
        tmod = sfr[C.TMOD - 0x80] >> (4 * t.n)
        if not sfr[C.TCON - 0x80] & (TR0 if t.n == 0 else TR1):
            return False
        if tmod & 0x04:  # C/T: counts T0/T1 pin edges instead
            return False
        if tmod & 0x08:  # GATE: only while INTn is high
            return bool(self.cpu.pins[C.P3] & (0x04 if t.n == 0 else 0x08))
        return True

    def _prescale(self, t: _Timer) -> int:
        return 4 if self.cpu.sfr[CKCON - 0x80] & (0x08 if t.n == 0 else 0x10) else 12

    def _ticks(self, t: _Timer, now: int) -> int:
        if not self._counts_clocks(t):
            return 0
        p = self._prescale(t)
        return now // p - t.at // p

    def _sync(self, t: _Timer) -> None:
        """Bring the count to the present clock.  Overflows nobody is interrupted for (timer
        1 as the baud clock overflows every 36 clocks) are settled here, not scheduled: TF
        set, the count wrapped or reloaded as the mode does it."""
        now = self.cpu.cycles
        mode = self._mode(t)
        if mode != 3:
            v = t.value + self._ticks(t, now)
            wrap = {0: 0x2000, 1: 0x10000, 2: 0x100}[mode]
            if v >= wrap:
                self._sfr_or(C.TCON, TF0 if t.n == 0 else TF1)
                self._irq = None
                if mode == 2:
                    th = self.cpu.sfr[(C.TH0 if t.n == 0 else C.TH1) - 0x80]
                    v = th + (v - 0x100) % (0x100 - th)
                else:
                    v %= wrap
            t.value = v
        t.at = now

    def _counter(self, t: _Timer) -> tuple[int, int]:
        """(count in the mode's own units, its wrap) at the present clock."""
        mode = self._mode(t)
        if mode == 3:
            raise CpuFault(f"timer {t.n} mode 3 is not modelled", pc=self.cpu.pc)
        return t.value, {0: 0x2000, 1: 0x10000, 2: 0x100}[mode]

    def _overflow_at(self, t: _Timer) -> int:
        """The clock of the next overflow, where the timer's interrupt is enabled (else
        NEVER: :meth:`_sync` settles it when the firmware looks).  By its own enable bit,
        not EA: firmware clears and sets EA around every look at its flags (twice a wake-up
        of the boards' main loops), and the overflows to come do not change with it."""
        if not self.cpu.sfr[0x28] & (0x02 if t.n == 0 else 0x08) or not self._counts_clocks(t):
            return NEVER
        v, wrap = self._counter(t)
        left = wrap - v
        p = self._prescale(t)
        return (t.at // p + left) * p

    def _overflow(self, t: _Timer) -> None:
        at = self._overflow_at(t)
        th = self.cpu.sfr[(C.TH0 if t.n == 0 else C.TH1) - 0x80]
        t.value = th if self._mode(t) == 2 else 0
        t.at = at
        self._sfr_or(C.TCON, TF0 if t.n == 0 else TF1)
        self._irq = None

    def _regs(self, t: _Timer) -> tuple[int, int]:
        """(TH, TL) as the firmware reads them now."""
        self._sync(t)
        mode = self._mode(t)
        if mode == 0:  # TL holds 5 bits, TH 8
            return t.value >> 5 & 0xFF, t.value & 0x1F
        if mode == 2:
            return self.cpu.sfr[(C.TH0 if t.n == 0 else C.TH1) - 0x80], t.value & 0xFF
        return t.value >> 8 & 0xFF, t.value & 0xFF

    def _read_timer(self, reg: int) -> int:
        t = self._t[0 if reg in (C.TL0, C.TH0) else 1]
        th, tl = self._regs(t)
        return tl if reg in (C.TL0, C.TL1) else th

    def _write_timer(self, reg: int, v: int) -> None:
        t = self._t[0 if reg in (C.TL0, C.TH0) else 1]
        th, tl = self._regs(t)
        if reg in (C.TL0, C.TL1):
            tl = v
        else:
            th = v
        mode = self._mode(t)
        t.value = ((th << 5) | (tl & 0x1F)) if mode == 0 else (tl if mode == 2 else
                                                               th << 8 | tl)
        t.at = self.cpu.cycles
        self._dirty = True

    def _read_tcon(self) -> int:
        for t in self._t:
            self._sync(t)  # a polled TF is as the count is now
        return self._sfr(C.TCON)

    # -- timer 2 -----------------------------------------------------------------------
    def _t2_running(self) -> bool:
        return bool(self._sfr(C.T2CON) & TR2)

    def _t2_baud(self) -> bool:
        return bool(self._sfr(C.T2CON) & (RCLK | TCLK))

    def _t2_prescale(self) -> int:
        # as a baud generator timer 2 counts clock/2; else clock/12 (or /4, CKCON.T2M)
        if self._t2_baud():
            return 2
        return 4 if self._sfr(CKCON) & 0x20 else 12

    def _t2_value(self) -> int:
        return self._sfr(C.TH2) << 8 | self._sfr(C.TL2)

    def _t2_overflow_at(self) -> int:
        """As for timers 0 and 1: scheduled only where its interrupt waits for it (a baud
        generator's overflows are never events; the rate is taken from its settings)."""
        if not self.cpu.sfr[0x28] & 0x20 or not self._t2_running() or self._t2_baud():
            return NEVER
        p = self._t2_prescale()
        return (self._t2_at // p + 0x10000 - self._t2_value()) * p

    def _t2_sync(self) -> None:
        """The count at the present clock; overflows nobody waits for settled here (TF2,
        the reload from RCAP2)."""
        now = self.cpu.cycles
        if self._t2_running():
            p = self._t2_prescale()
            v = self._t2_value() + now // p - self._t2_at // p
            if v > 0xFFFF:
                cap = self._sfr(C.RCAP2H) << 8 | self._sfr(C.RCAP2L)
                v = cap + (v - 0x10000) % (0x10000 - cap)
                if not self._t2_baud():
                    self._sfr_or(C.T2CON, TF2)
                    self._irq = None
            self.cpu.sfr[C.TH2 - 0x80], self.cpu.sfr[C.TL2 - 0x80] = v >> 8 & 0xFF, v & 0xFF
        self._t2_at = now

    def _t2_overflow(self) -> None:
        at = self._t2_overflow_at()
        cap = self._sfr(C.RCAP2H) << 8 | self._sfr(C.RCAP2L)
        self.cpu.sfr[C.TH2 - 0x80], self.cpu.sfr[C.TL2 - 0x80] = cap >> 8, cap & 0xFF
        self._t2_at = at
        if not self._t2_baud():
            self._sfr_or(C.T2CON, TF2)
            self._irq = None

    def _read_t2con(self) -> int:
        self._t2_sync()
        return self._sfr(C.T2CON)

    def _read_t2(self, reg: int) -> int:
        self._t2_sync()
        return self._sfr(reg)

    def _write_t2(self, reg: int, v: int) -> None:
        self._t2_sync()
        self.cpu.sfr[reg - 0x80] = v
        self._dirty = True

    # -- serial port -------------------------------------------------------------------
    @property
    def bit_clocks(self) -> float | None:
        """Clocks per bit of the rate the firmware set up, None if no source runs."""
        if self._t2_baud():
            if not self._t2_running():
                return None
            cap = self._sfr(C.RCAP2H) << 8 | self._sfr(C.RCAP2L)
            return 32.0 * (0x10000 - cap)  # 16 overflows at clock/2
        tmod = self._sfr(C.TMOD) >> 4
        if not self._sfr(C.TCON) & TR1 or tmod & 0x04:
            return None
        t = self._t[1]
        mode = tmod & 0x03
        p = self._prescale(t)
        per = {2: 0x100 - self.cpu.sfr[C.TH1 - 0x80], 1: 0x10000, 0: 0x2000}.get(mode)
        if per is None:
            return None
        div = 16 if self._sfr(C.PCON) & SMOD else 32
        return float(div * per * p)

    @property
    def baud(self) -> float | None:
        b = self.bit_clocks
        return None if b is None else self.clock_hz / b

    def _write_sbuf(self, v: int) -> None:
        bit = self.bit_clocks
        now = self.cpu.cycles
        if bit is None:
            raise CpuFault("SBUF written with no baud-rate source running (timer 1 or 2)",
                           pc=self.cpu.pc)
        edge = -(-now // int(bit)) * int(bit)  # the next bit-clock edge
        start = max(edge, self._tx_busy_until)
        self.sent.append((v, start))
        self._tx_busy_until = start + int(round(10 * bit))
        self._ti_at = start + int(round(9 * bit))
        self._dirty = True

    def _rx(self, byte: int) -> None:
        scon = self._sfr(C.SCON)
        if not scon & REN:
            return
        if scon & RI:
            self.overruns += 1
            return
        self._rx_buf = byte
        self._sfr_or(C.SCON, RI)
        self._irq = None

    def _write_pcon(self, v: int) -> None:
        if v & PD:
            raise CpuFault("power-down mode: only a reset would end it", pc=self.cpu.pc)
        if v & IDL:
            self.idle = True

    # -- the watchdog timer -------------------------------------------------------------
    def _wd_interval(self) -> int:
        return 1 << (17 + 3 * (self.cpu.sfr[CKCON - 0x80] >> 6))

    def _wd_event_at(self) -> int:
        """The watchdog's next moment where something waits for it: a timeout where EWT
        or its interrupt is enabled, a reset to come; else NEVER (WDIF settled when read)."""
        sfr = self.cpu.sfr
        if sfr[WDCON - 0x80] & EWT or sfr[EIE - 0x80] & EWDI:
            return min(self._wd_next, self._wd_reset_at)
        return self._wd_reset_at

    def _wd_sync(self, now: int) -> None:
        """Every timeout up to ``now``: WDIF, and with EWT the reset 512 clocks later."""
        if self._wd_next > now:
            return
        interval = self._wd_interval()
        first = self._wd_next  # timeouts nobody waited for, counted, not stepped
        self._wd_next += ((now - first) // interval + 1) * interval
        wdcon = self.cpu.sfr[WDCON - 0x80]
        self.cpu.sfr[WDCON - 0x80] = wdcon | WDIF
        if wdcon & EWT and self._wd_reset_at == NEVER:
            self._wd_reset_at = first + WD_RESET_CLOCKS
        self._irq = None

    def _read_wdcon(self) -> int:
        self._wd_sync(self.cpu.cycles)
        return self.cpu.sfr[WDCON - 0x80]

    def _write_ta(self, v: int) -> None:
        now = self.cpu.cycles
        aa, _ = self._ta
        if v == 0xAA:
            self._ta = (now, -NEVER)
        elif v == 0x55 and now - aa <= TA_WINDOW:
            self._ta = (aa, now)
        else:
            self._ta = (-NEVER, -NEVER)

    def _write_wdcon(self, v: int) -> int:
        """What WDCON takes: the protected bits only within the timed-access window; RWT
        restarts the count (and reads 0 again)."""
        now = self.cpu.cycles
        self._wd_sync(now)
        old = self.cpu.sfr[WDCON - 0x80]
        if now - self._ta[1] > TA_WINDOW:
            v = (v & ~WD_PROTECTED & 0xFF) | (old & WD_PROTECTED)
        elif v & RWT:
            self._wd_next = now + self._wd_interval()
            self._wd_reset_at = NEVER
            v &= ~RWT & 0xFF
        self._dirty = True
        self._irq = None
        return v

    def _watchdog_reset(self, at: int) -> None:
        """The chip resets at clock ``at``: registers and peripherals as after power-on,
        internal RAM kept, WTRF set, EWT kept (a firmware that hangs again is reset
        again)."""
        cpu = self.cpu
        keep = cpu.sfr[WDCON - 0x80] & (EWT | POR)
        cpu.cycles = max(cpu.cycles, at)
        cpu.reset(ram=False)
        cpu.sfr[WDCON - 0x80] = keep | WTRF
        self.watchdog_resets.append(at)
        self._t = [_Timer(0, 0, at), _Timer(1, 0, at)]
        self._t2_at = at
        self._tx_busy_until = 0
        self._ti_at = NEVER
        self.idle = False
        self._wd_reset_at = NEVER
        self._ta = (-NEVER, -NEVER)
        self._power_on(at)
        self._dirty = True
        self._irq = None

    # -- pins and interrupts -----------------------------------------------------------
    def _pin(self, at: int, port: int, bit: int, level: int) -> None:
        pins = self.cpu.pins
        old = pins[port] >> bit & 1
        if port == C.P3 and old != level:
            tmod = self.cpu.sfr[C.TMOD - 0x80]
            for t in self._t:  # GATE (INTn) and counters (Tn) see the edge at its clock
                if tmod >> (4 * t.n) & 0x0C:
                    self._sync(t)
        pins[port] = (pins[port] | 1 << bit) if level else (pins[port] & ~(1 << bit) & 0xFF)
        if port != C.P3 or old == level:
            return
        tcon = self._sfr(C.TCON)
        if bit in (2, 3) and old == 1 and level == 0:
            it, flag = (IT0, IE0) if bit == 2 else (IT1, IE1)
            if tcon & it:
                self._sfr_or(C.TCON, flag)
        if bit in (4, 5) and old == 1 and level == 0:  # T0/T1 counter inputs
            t = self._t[bit - 4]
            tmod = self._sfr(C.TMOD) >> (4 * t.n)
            if tmod & 0x04 and tcon & (TR0 if t.n == 0 else TR1):
                _, wrap = self._counter(t)
                t.value += 1
                if t.value >= wrap:
                    t.value = self.cpu.sfr[(C.TH0 if t.n == 0 else C.TH1) - 0x80] \
                        if self._mode(t) == 2 else 0
                    self._sfr_or(C.TCON, TF0 if t.n == 0 else TF1)
        self._dirty = True
        self._irq = None

    def _requests(self) -> int:
        """IE-bit mask of the sources that request now."""
        sfr = self.cpu.sfr
        tcon, scon, t2con = sfr[C.TCON - 0x80], sfr[C.SCON - 0x80], sfr[C.T2CON - 0x80]
        p3 = self.cpu.pins[C.P3]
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
        if sfr[WDCON - 0x80] & WDIF:
            r |= WD_REQ
        return r

    def _pending(self) -> tuple[int, int] | None:
        """The highest pending enabled request, recomputed only after something that can
        change it (a control write, an overflow, a pin, a byte, a vector)."""
        if self._irq is None:
            self._irq = (self._poll(),)
        best = self._irq[0]
        if best is not None and self.idle:
            self.idle = False
            self.cpu.sfr[C.PCON - 0x80] &= ~IDL & 0xFF
        return best

    def _poll(self) -> tuple[int, int] | None:
        sfr = self.cpu.sfr
        ie = sfr[C.IE - 0x80]
        if not ie & EA:
            return None
        if sfr[EIE - 0x80] & EWDI:
            ie |= WD_REQ
        req = self._requests() & ie
        if not req:
            return None
        ip = sfr[C.IP - 0x80] | (WD_REQ if sfr[EIP0 - 0x80] & EWDI else 0)
        best = None
        for vector, m in SOURCES:
            if req & m:
                prio = 1 if ip & m else 0
                if best is None or prio > best[1]:
                    best = (vector, prio)
        return best

    def _vectored(self, vector: int) -> None:
        clear = {0x03: IE0, 0x0B: TF0, 0x13: IE1, 0x1B: TF1}.get(vector)
        if clear is not None:
            self.cpu.sfr[C.TCON - 0x80] &= ~clear & 0xFF
        self._irq = None

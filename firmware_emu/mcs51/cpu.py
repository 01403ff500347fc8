"""The MCS-51 core in Python: the reference model of the DS89C420's instruction set.

Memory: 64 KiB of code, 256 bytes of internal RAM (indirect and stack), the SFRs at
direct addresses 0x80-0xFF, and 64 KiB of MOVX data (the DS89C420 has 1 KiB on chip;
the rest is what a board would wire outside).  These byte arrays, with the interrupt
levels ``_lvl``, are the one state layout: the compiled path (``fastcpu``) works on views
of the very same memory.  This module knows nothing of it.

A peripheral claims an SFR with :meth:`Cpu.on_read` / :meth:`Cpu.on_write` (a write hook
runs before the store).  Ports read their pins (``pins``), except in a read-modify-write
instruction, which reads the latch, as the hardware does.  PSW's parity bit is ACC's
parity whenever PSW is read.

``cycles`` counts clocks, as ``isa.CYCLES`` gives them.  Interrupts are taken between
instructions, never right after RETI or a write to IE or IP (one more instruction runs
first).  There are two priority levels; an interrupt costs an LCALL's clocks.  Opcode
0xA5, or code past the end of the image, raises :class:`CpuFault`.
"""

from __future__ import annotations

import operator
from collections.abc import Callable

import numpy as np

from protocols.errors import HilError

from .isa import CONDITIONAL, CYCLES, ILLEGAL, INTERRUPT_CYCLES, LENGTH
from .regs import AC, CY, DPH, DPL, F_ILLEGAL, F_OFF_CODE, FAULTS, IE, IP, OV, P2, PORTS, PSW, SP

PARITY = bytes(bin(i).count("1") & 1 for i in range(256))


class CpuFault(HilError):
    """The firmware did something no DS89C420 can go on from (an illegal opcode, code
    that runs past the image)."""

    def __init__(self, message: str, *, pc: int) -> None:
        self.pc = pc
        super().__init__(f"{message} at PC 0x{pc:04X}")


def _s8(b: int) -> int:
    return b - 256 if b & 0x80 else b


class Cpu:
    def __init__(self, code: bytes | bytearray, *, limit: int | None = None) -> None:
        """``limit``: code at or beyond it was never written (executing it is a fault)."""
        self.code = bytes(code) + b"\xff" * max(0, 0x10000 - len(code))
        self.limit = 0x10000 if limit is None else limit
        self.iram = bytearray(256)
        self.sfr = bytearray(128)  # direct addresses 0x80-0xFF
        self.xram = bytearray(0x10000)
        #: what the world drives onto each port's pins, by the port's address
        self.pins = bytearray(256)
        for p in PORTS:
            self.pins[p] = 0xFF
        self._rd: dict[int, Callable[[], int]] = {}
        self._wr: dict[int, Callable[[int], int | None]] = {}
        self.cycles = 0
        self.pc = 0
        #: the interrupt levels, shared with the compiled path: the priority being served
        #: (-1 none), how many are nested, the levels they interrupted
        self._lvl = np.array([-1, 0, -1, -1], dtype=np.int64)
        self._hold = False  # one instruction after RETI or a write to IE/IP
        #: () -> (vector, priority) of the highest pending enabled interrupt, or None
        self.pending: Callable[[], tuple[int, int] | None] = lambda: None
        self.on_vector: Callable[[int], None] = lambda vector: None
        #: coverage (``enable_coverage``): each address's instructions executed, and how
        #: often a conditional jump there was taken; None while off
        self.hits: np.ndarray | None = None
        self.taken: np.ndarray | None = None
        #: the highest SP an instruction has left since power-on (``stack_high_water``)
        self._sp_max = 0x07
        self.reset()
        self._ops = self._table()

    def reset(self, ram: bool = True) -> None:
        """Power-on (``ram``: internal RAM cleared too), or a reset that keeps RAM (the
        watchdog's)."""
        if ram:
            self.iram[:] = bytes(256)
        self._hold = False
        self.sfr[:] = bytes(128)
        for p in PORTS:
            self.sfr[p - 0x80] = 0xFF
        self.sfr[SP - 0x80] = 0x07
        self.pc = 0
        self._lvl[:] = (-1, 0, -1, -1)

    @property
    def level(self) -> int:
        """The priority of the interrupt being served, -1 none."""
        return int(self._lvl[0])

    # -- peripherals ----------------------------------------------------------------
    def on_read(self, addr: int, fn: Callable[[], int]) -> None:
        self._rd[addr] = fn

    def on_write(self, addr: int, fn: Callable[[int], int | None]) -> None:
        self._wr[addr] = fn

    # -- memory ---------------------------------------------------------------------
    @property
    def a(self) -> int:
        return self.sfr[0x60]

    def rd(self, addr: int) -> int:
        """A direct read: RAM below 0x80, else an SFR (a port reads its pins)."""
        if addr < 0x80:
            return self.iram[addr]
        fn = self._rd.get(addr)
        if fn is not None:
            return fn()
        if addr == PSW:
            return (self.sfr[0x50] & 0xFE) | PARITY[self.sfr[0x60]]
        if addr in PORTS:
            return self.sfr[addr - 0x80] & self.pins[addr]
        return self.sfr[addr - 0x80]

    def latch(self, addr: int) -> int:
        """A read-modify-write instruction's read: a port's latch, not its pins."""
        if addr in PORTS:
            return self.sfr[addr - 0x80]
        return self.rd(addr)

    def wr(self, addr: int, v: int) -> None:
        if addr < 0x80:
            self.iram[addr] = v
            return
        fn = self._wr.get(addr)
        if fn is not None:
            # before the store: a peripheral settles its state under the old value, and
            # may say what the register takes instead (bits the write cannot change)
            r = fn(v)
            if r is not None:
                v = r
        self.sfr[addr - 0x80] = v
        if addr in (IE, IP):
            self._hold = True

    def _bit_addr(self, bit: int) -> tuple[int, int]:
        if bit < 0x80:
            return 0x20 + (bit >> 3), 1 << (bit & 7)
        return bit & 0xF8, 1 << (bit & 7)

    def rbit(self, bit: int) -> int:
        a, m = self._bit_addr(bit)
        return 1 if self.rd(a) & m else 0

    def wbit(self, bit: int, v: int) -> None:
        a, m = self._bit_addr(bit)
        old = self.latch(a)
        self.wr(a, (old | m) if v else (old & ~m & 0xFF))

    @property
    def rbank(self) -> int:
        return self.sfr[0x50] & 0x18

    @property
    def dptr(self) -> int:
        return self.sfr[DPH - 0x80] << 8 | self.sfr[DPL - 0x80]

    def _set_dptr(self, v: int) -> None:
        self.sfr[DPH - 0x80] = v >> 8 & 0xFF
        self.sfr[DPL - 0x80] = v & 0xFF

    def push(self, v: int) -> None:
        sp = (self.sfr[0x01] + 1) & 0xFF
        self.sfr[0x01] = sp
        self.iram[sp] = v

    def pop(self) -> int:
        sp = self.sfr[0x01]
        v = self.iram[sp]
        self.sfr[0x01] = (sp - 1) & 0xFF
        return v

    # -- flags ----------------------------------------------------------------------
    def _cy(self) -> int:
        return 1 if self.sfr[0x50] & CY else 0

    def _set_cy(self, c: int) -> None:
        self.sfr[0x50] = (self.sfr[0x50] | CY) if c else (self.sfr[0x50] & ~CY & 0xFF)

    def _add(self, b: int, c: int) -> None:
        a = self.sfr[0x60]
        r = a + b + c
        psw = self.sfr[0x50] & ~(CY | AC | OV) & 0xFF
        if r > 0xFF:
            psw |= CY
        if (a & 0x0F) + (b & 0x0F) + c > 0x0F:
            psw |= AC
        if (~(a ^ b) & (a ^ r)) & 0x80:
            psw |= OV
        self.sfr[0x50] = psw
        self.sfr[0x60] = r & 0xFF

    def _subb(self, b: int) -> None:
        a = self.sfr[0x60]
        c = self._cy()
        r = a - b - c
        psw = self.sfr[0x50] & ~(CY | AC | OV) & 0xFF
        if r < 0:
            psw |= CY
        if (a & 0x0F) - (b & 0x0F) - c < 0:
            psw |= AC
        if ((a ^ b) & (a ^ r)) & 0x80:
            psw |= OV
        self.sfr[0x50] = psw
        self.sfr[0x60] = r & 0xFF

    @property
    def stack_high_water(self) -> int:
        """The highest SP since power-on, as instructions left it (the stack's top byte:
        an interrupt's pushes are seen at its first instruction)."""
        return self._sp_max

    def enable_coverage(self) -> None:
        """Count from now on every instruction's executions by its address, and each
        conditional jump's taken branches (``coverage`` reads them)."""
        if self.hits is None:
            self.hits = np.zeros(0x10000, dtype=np.uint32)
            self.taken = np.zeros(0x10000, dtype=np.uint32)

    # -- execution ------------------------------------------------------------------
    def step(self) -> int:
        """Run one instruction (or enter one interrupt); its clocks."""
        if self._hold:
            self._hold = False
        else:
            p = self.pending()
            if p is not None and p[1] > self.level:
                vector, prio = p
                self.push(self.pc & 0xFF)
                self.push(self.pc >> 8)
                lvl = self._lvl
                lvl[1] += 1
                lvl[1 + lvl[1]] = lvl[0]
                lvl[0] = prio
                self.pc = vector
                self.on_vector(vector)
                self.cycles += INTERRUPT_CYCLES
                return INTERRUPT_CYCLES
        pc = self.pc
        if pc >= self.limit:
            raise CpuFault(FAULTS[F_OFF_CODE], pc=pc)
        op = self.code[pc]
        self.pc = (pc + LENGTH[op]) & 0xFFFF
        self._ops[op](op, pc)
        if self.sfr[0x01] > self._sp_max:  # the stack's high-water mark
            self._sp_max = self.sfr[0x01]
        if self.hits is not None:
            self.hits[pc] += 1
            if CONDITIONAL[op] and self.pc != (pc + LENGTH[op]) & 0xFFFF:
                self.taken[pc] += 1  # type: ignore[index]
        n = CYCLES[op]
        self.cycles += n
        return n

    def run(self, until_cycles: int) -> None:
        while self.cycles < until_cycles:
            self.step()

    def _arg(self, pc: int, k: int) -> int:
        return self.code[(pc + k) & 0xFFFF]

    def _rel(self, pc: int, k: int) -> None:
        self.pc = (self.pc + _s8(self.code[(pc + k) & 0xFFFF])) & 0xFFFF

    def _table(self) -> list[Callable[[int, int], None]]:  # noqa: C901 - an opcode table
        ops: list[Callable[[int, int], None]] = [self._illegal] * 256
        s = self

        # source operands by the low nibble: #data, direct, @R0, @R1, R0-R7
        def src(op: int, pc: int) -> int:
            lo = op & 0x0F
            if lo == 4:
                return s._arg(pc, 1)
            if lo == 5:
                return s.rd(s._arg(pc, 1))
            if lo in (6, 7):
                return s.iram[s.iram[s.rbank + (lo & 1)]]
            return s.iram[s.rbank + (lo & 7)]

        # destinations of INC/DEC/XCH/MOV A-forms by the low nibble
        def get_dst(op: int, pc: int, rmw: bool = True) -> int:
            lo = op & 0x0F
            if lo == 4:
                return s.sfr[0x60]
            if lo == 5:
                a = s._arg(pc, 1)
                return s.latch(a) if rmw else s.rd(a)
            if lo in (6, 7):
                return s.iram[s.iram[s.rbank + (lo & 1)]]
            return s.iram[s.rbank + (lo & 7)]

        def put_dst(op: int, pc: int, v: int) -> None:
            lo = op & 0x0F
            if lo == 4:
                s.sfr[0x60] = v
            elif lo == 5:
                s.wr(s._arg(pc, 1), v)
            elif lo in (6, 7):
                s.iram[s.iram[s.rbank + (lo & 1)]] = v
            else:
                s.iram[s.rbank + (lo & 7)] = v

        def acall(op: int, pc: int) -> None:
            s.push(s.pc & 0xFF)
            s.push(s.pc >> 8)
            s.pc = (s.pc & 0xF800) | (op >> 5) << 8 | s._arg(pc, 1)

        def lcall(op: int, pc: int) -> None:
            s.push(s.pc & 0xFF)
            s.push(s.pc >> 8)
            s.pc = s._arg(pc, 1) << 8 | s._arg(pc, 2)

        def ret(op: int, pc: int) -> None:
            hi = s.pop()
            s.pc = hi << 8 | s.pop()

        def reti(op: int, pc: int) -> None:
            ret(op, pc)
            lvl = s._lvl
            if lvl[1] > 0:
                lvl[0] = lvl[1 + lvl[1]]
                lvl[1] -= 1
            else:
                lvl[0] = -1
            s._hold = True

        def rotate(left: bool, carry: bool) -> Callable[[int, int], None]:  # RR RRC RL RLC
            def f(op: int, pc: int) -> None:
                a = s.sfr[0x60]
                c = s._cy() if carry else (a >> 7 if left else a & 1)
                if carry:
                    s._set_cy(a >> 7 if left else a & 1)
                s.sfr[0x60] = ((a << 1 | c) if left else (a >> 1 | c << 7)) & 0xFF
            return f

        def jbc(op: int, pc: int) -> None:  # read-modify-write: the latch
            a, m = s._bit_addr(s._arg(pc, 1))
            v = s.latch(a)
            if v & m:
                s.wr(a, v & ~m & 0xFF)
                s._rel(pc, 2)

        def jump_if(test: Callable[[int], object], k: int) -> Callable[[int, int], None]:
            """A relative jump by the instruction's byte ``k`` where ``test(pc)`` holds."""
            def f(op: int, pc: int) -> None:
                if test(pc):
                    s._rel(pc, k)
            return f

        def logic(fn: Callable[[int, int], int]) -> Callable[[int, int], None]:
            def a_form(op: int, pc: int) -> None:
                s.sfr[0x60] = fn(s.sfr[0x60], src(op, pc))
            return a_form

        def logic_dir(fn: Callable[[int, int], int], imm: bool) -> Callable[[int, int], None]:
            def f(op: int, pc: int) -> None:  # the direct byte's latch, with A or #data
                a = s._arg(pc, 1)
                s.wr(a, fn(s.latch(a), s._arg(pc, 2) if imm else s.sfr[0x60]))
            return f

        def bit_c(fn: Callable[[int, int], int]) -> Callable[[int, int], None]:
            def f(op: int, pc: int) -> None:  # ORL/ANL C, bit (0x72, 0x82) or C, /bit
                b = s.rbit(s._arg(pc, 1)) ^ (1 if op in (0xA0, 0xB0) else 0)
                s._set_cy(fn(s._cy(), b))
            return f

        def div(op: int, pc: int) -> None:
            a, b = s.sfr[0x60], s.sfr[0x70]
            psw = s.sfr[0x50] & ~(CY | OV) & 0xFF
            if b == 0:
                psw |= OV  # A and B are undefined: left as they were
            else:
                s.sfr[0x60], s.sfr[0x70] = a // b, a % b
            s.sfr[0x50] = psw

        def mul(op: int, pc: int) -> None:
            r = s.sfr[0x60] * s.sfr[0x70]
            psw = s.sfr[0x50] & ~(CY | OV) & 0xFF
            if r > 0xFF:
                psw |= OV
            s.sfr[0x50] = psw
            s.sfr[0x60], s.sfr[0x70] = r & 0xFF, r >> 8

        def cpl_bit(op: int, pc: int) -> None:
            a, m = s._bit_addr(s._arg(pc, 1))
            s.wr(a, s.latch(a) ^ m)

        def cjne(op: int, pc: int) -> None:
            lo = op & 0x0F
            if lo == 4:
                x, y = s.sfr[0x60], s._arg(pc, 1)
            elif lo == 5:
                x, y = s.sfr[0x60], s.rd(s._arg(pc, 1))
            elif lo in (6, 7):
                x, y = s.iram[s.iram[s.rbank + (lo & 1)]], s._arg(pc, 1)
            else:
                x, y = s.iram[s.rbank + (lo & 7)], s._arg(pc, 1)
            s._set_cy(1 if x < y else 0)
            if x != y:
                s._rel(pc, 2)

        def push_(op: int, pc: int) -> None:  # SP first: PUSH SP pushes the new SP
            sp = (s.sfr[0x01] + 1) & 0xFF
            s.sfr[0x01] = sp
            s.iram[sp] = s.rd(s._arg(pc, 1))

        def xch(op: int, pc: int) -> None:
            v = get_dst(op, pc, rmw=False)
            put_dst(op, pc, s.sfr[0x60])
            s.sfr[0x60] = v

        def xchd(op: int, pc: int) -> None:
            p = s.iram[s.rbank + (op & 1)]
            m, a = s.iram[p], s.sfr[0x60]
            s.iram[p] = (m & 0xF0) | (a & 0x0F)
            s.sfr[0x60] = (a & 0xF0) | (m & 0x0F)

        def da(op: int, pc: int) -> None:
            a = s.sfr[0x60]
            psw = s.sfr[0x50]
            if (a & 0x0F) > 9 or psw & AC:
                a += 6
            if (a & 0x1F0) > 0x90 or psw & CY or a > 0xFF:
                a += 0x60
            if a > 0xFF:
                psw |= CY
            s.sfr[0x50] = psw
            s.sfr[0x60] = a & 0xFF

        def djnz(op: int, pc: int) -> None:
            if op == 0xD5:
                a = s._arg(pc, 1)
                v = (s.latch(a) - 1) & 0xFF
                s.wr(a, v)
                if v:
                    s._rel(pc, 2)
            else:
                r = s.rbank + (op & 7)
                v = (s.iram[r] - 1) & 0xFF
                s.iram[r] = v
                if v:
                    s._rel(pc, 1)

        def ajmp(op: int, pc: int) -> None:
            s.pc = (s.pc & 0xF800) | (op >> 5) << 8 | s._arg(pc, 1)

        for hi in range(0, 0x100, 0x20):
            ops[hi | 0x01] = ajmp
            ops[hi | 0x11] = acall
        for lo in range(4, 16):  # the A, direct, @Ri and Rn columns
            ops[0x00 | lo] = lambda op, pc: put_dst(op, pc, (get_dst(op, pc) + 1) & 0xFF)
            ops[0x10 | lo] = lambda op, pc: put_dst(op, pc, (get_dst(op, pc) - 1) & 0xFF)
            ops[0x20 | lo] = lambda op, pc: s._add(src(op, pc), 0)
            ops[0x30 | lo] = lambda op, pc: s._add(src(op, pc), s._cy())
            ops[0x40 | lo] = logic(operator.or_)
            ops[0x50 | lo] = logic(operator.and_)
            ops[0x60 | lo] = logic(operator.xor)
            ops[0x90 | lo] = lambda op, pc: s._subb(src(op, pc))
            ops[0xB0 | lo] = cjne
            ops[0xC0 | lo] = xch
            ops[0xE0 | lo] = lambda op, pc: s.sfr.__setitem__(0x60, src(op, pc))
            ops[0xF0 | lo] = lambda op, pc: put_dst(op, pc, s.sfr[0x60])
        for r in range(8):
            ops[0x78 | r] = lambda op, pc: s.iram.__setitem__(s.rbank + (op & 7), s._arg(pc, 1))
            ops[0x88 | r] = lambda op, pc: s.wr(s._arg(pc, 1), s.iram[s.rbank + (op & 7)])
            ops[0xA8 | r] = lambda op, pc: s.iram.__setitem__(s.rbank + (op & 7),
                                                              s.rd(s._arg(pc, 1)))
            ops[0xD8 | r] = djnz
        # the rest, one opcode each (isa.TABLE names them), and the columns' exceptions
        put = s.sfr.__setitem__  # put(0x60, v): A = v; put(0x50, v): PSW = v
        for op, fn in {
            0x00: lambda op, pc: None,  # NOP
            0x02: lambda op, pc: setattr(s, "pc", s._arg(pc, 1) << 8 | s._arg(pc, 2)),
            0x03: rotate(False, False), 0x13: rotate(False, True),
            0x23: rotate(True, False), 0x33: rotate(True, True),
            0x10: jbc, 0x12: lcall, 0x22: ret, 0x32: reti,
            0x20: jump_if(lambda pc: s.rbit(s._arg(pc, 1)), 2),
            0x30: jump_if(lambda pc: not s.rbit(s._arg(pc, 1)), 2),
            0x40: jump_if(lambda pc: s._cy(), 1), 0x50: jump_if(lambda pc: not s._cy(), 1),
            0x60: jump_if(lambda pc: s.sfr[0x60] == 0, 1),
            0x70: jump_if(lambda pc: s.sfr[0x60] != 0, 1), 0x80: jump_if(lambda pc: True, 1),
            0x42: logic_dir(operator.or_, False), 0x43: logic_dir(operator.or_, True),
            0x52: logic_dir(operator.and_, False), 0x53: logic_dir(operator.and_, True),
            0x62: logic_dir(operator.xor, False), 0x63: logic_dir(operator.xor, True),
            0x72: bit_c(operator.or_), 0xA0: bit_c(operator.or_),
            0x82: bit_c(operator.and_), 0xB0: bit_c(operator.and_),
            0x73: lambda op, pc: setattr(s, "pc", (s.sfr[0x60] + s.dptr) & 0xFFFF),
            0x74: lambda op, pc: put(0x60, s._arg(pc, 1)),
            0x75: lambda op, pc: s.wr(s._arg(pc, 1), s._arg(pc, 2)),
            0x76: lambda op, pc: s.iram.__setitem__(s.iram[s.rbank + (op & 1)], s._arg(pc, 1)),
            0x83: lambda op, pc: put(0x60, s.code[(s.sfr[0x60] + s.pc) & 0xFFFF]),
            0x84: div,
            0x85: lambda op, pc: s.wr(s._arg(pc, 2), s.rd(s._arg(pc, 1))),
            0x86: lambda op, pc: s.wr(s._arg(pc, 1), s.iram[s.iram[s.rbank + (op & 1)]]),
            0x90: lambda op, pc: s._set_dptr(s._arg(pc, 1) << 8 | s._arg(pc, 2)),
            0x92: lambda op, pc: s.wbit(s._arg(pc, 1), s._cy()),
            0x93: lambda op, pc: put(0x60, s.code[(s.sfr[0x60] + s.dptr) & 0xFFFF]),
            0xA2: lambda op, pc: s._set_cy(s.rbit(s._arg(pc, 1))),
            0xA3: lambda op, pc: s._set_dptr((s.dptr + 1) & 0xFFFF),
            0xA4: mul,
            0xA6: lambda op, pc: s.iram.__setitem__(s.iram[s.rbank + (op & 1)],
                                                    s.rd(s._arg(pc, 1))),
            0xB2: cpl_bit, 0xB3: lambda op, pc: put(0x50, s.sfr[0x50] ^ CY),
            0xC0: push_, 0xC2: lambda op, pc: s.wbit(s._arg(pc, 1), 0),
            0xC3: lambda op, pc: s._set_cy(0),
            0xC4: lambda op, pc: put(0x60, (s.sfr[0x60] << 4 | s.sfr[0x60] >> 4) & 0xFF),
            0xD0: lambda op, pc: s.wr(s._arg(pc, 1), s.pop()),
            0xD2: lambda op, pc: s.wbit(s._arg(pc, 1), 1), 0xD3: lambda op, pc: s._set_cy(1),
            0xD4: da, 0xD5: djnz, 0xD6: xchd,
            0xE0: lambda op, pc: put(0x60, s.xram[s.dptr]),
            0xE2: lambda op, pc: put(0x60, s.xram[s.sfr[P2 - 0x80] << 8
                                                  | s.iram[s.rbank + (op & 1)]]),
            0xE4: lambda op, pc: put(0x60, 0),
            0xF0: lambda op, pc: s.xram.__setitem__(s.dptr, s.sfr[0x60]),
            0xF2: lambda op, pc: s.xram.__setitem__(s.sfr[P2 - 0x80] << 8
                                                    | s.iram[s.rbank + (op & 1)],
                                                    s.sfr[0x60]),
            0xF4: lambda op, pc: put(0x60, s.sfr[0x60] ^ 0xFF),
        }.items():
            ops[op] = fn
        for op in (0x77, 0x87, 0xA7, 0xD7, 0xE3, 0xF3):  # the @R1 twins of the @R0 forms
            ops[op] = ops[op - 1]
        ops[ILLEGAL] = self._illegal
        return ops

    def _illegal(self, op: int, pc: int) -> None:
        self.pc = pc
        raise CpuFault(FAULTS[F_ILLEGAL], pc=pc)

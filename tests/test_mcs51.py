"""The 8051 core (firmware_emu/mcs51): Intel HEX images, the instruction set by hand-made
programs whose results the MCS-51 manual gives, and random sequences against s51."""

from __future__ import annotations

import hashlib
import json
import random
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware_emu.mcs51 import cpu as C
from firmware_emu.mcs51 import isa, regs
from firmware_emu.mcs51 import reference as R
from firmware_emu.mcs51.ihex import ImageError, dumps, load, parse

DIGESTS = Path(__file__).parent / "data" / "mcs51_s51_digests.json"


def run(prog: list[int], *, setup=None) -> C.Cpu:  # noqa: ANN001
    """Run ``prog`` to its end (an SJMP $ after it)."""
    code = bytes(prog) + b"\x80\xfe"
    cpu = C.Cpu(code, limit=len(code))
    if setup:
        setup(cpu)
    while cpu.pc != len(prog):
        cpu.step()
        assert cpu.cycles < 100_000
    return cpu


# -- Intel HEX -------------------------------------------------------------------------
GOOD = ":0300000002000AF1\n:02000A0080FE76\n:00000001FF\n"


def test_an_image_loads_with_its_ranges_and_erased_flash_elsewhere(tmp_path):
    img = parse(GOOD, "good.ihx")
    assert img.code[0:3] == bytes([0x02, 0x00, 0x0A]) and img.code[0x0A:0x0C] == b"\x80\xfe"
    assert img.ranges == [(0, 3), (0x0A, 0x0C)] and img.size == 5
    assert img.code[3] == 0xFF and img.covers(0x0B) and not img.covers(0x05)
    f = tmp_path / "g.ihx"
    f.write_text(dumps(img.code, img.ranges))
    assert load(f).code == img.code


@pytest.mark.parametrize("text,words", [
    (GOOD.replace("F1\n", "F2\n", 1), "line 1: bad checksum F2 (the record's bytes give F1)"),
    (GOOD.replace(":02000A", ":02000G", 1), "line 2: a character that is not hexadecimal"),
    (GOOD.replace(":00000001FF\n", ""), "no end-of-file record"),
    (GOOD + ":0100000000FF\n", "line 4: a record after the end-of-file record"),
    (":02FFFF00000000\n:00000001FF\n", "beyond the 64 KiB code space"),
    (":0100000001FE\n:0100000002FD\n:00000001FF\n", "0x0000 written twice"),
    (":00000001FF\n", "an empty image"),
    ("hello\n", "line 1: not an Intel HEX record"),
    (":0300000002000A\n:00000001FF\n", "line 1: record length 7 bytes, its count says 8"),
])
def test_a_broken_image_is_refused_with_its_line(text, words):
    with pytest.raises(ImageError) as e:
        parse(text, "fw.ihx")
    assert words in str(e.value) and str(e.value).startswith("fw.ihx")


def test_a_binary_or_missing_file_is_one_clear_error(tmp_path):
    f = tmp_path / "fw.bin"
    f.write_bytes(b"\x7fELF\x00\xff")
    with pytest.raises(ImageError, match="not ASCII"):
        load(f)
    with pytest.raises(ImageError, match="cannot read"):
        load(tmp_path / "none.ihx")


# -- the instruction set by hand -------------------------------------------------------
def test_add_sets_carry_auxiliary_carry_and_overflow():
    cpu = run([0x74, 0x7F, 0x24, 0x01])  # MOV A,#7F; ADD A,#1 -> 80, AC OV
    assert cpu.a == 0x80 and cpu.rd(regs.PSW) & (regs.CY | regs.AC | regs.OV) == regs.AC | regs.OV
    cpu = run([0x74, 0xFF, 0x24, 0x01])  # FF + 1 -> 00, CY AC, no OV
    assert cpu.a == 0 and cpu.rd(regs.PSW) & (regs.CY | regs.AC | regs.OV) == regs.CY | regs.AC
    cpu = run([0xD3, 0x74, 0x00, 0x94, 0x01])  # SETB C; 0 - 1 - 1 = FE, borrow
    assert cpu.a == 0xFE and cpu.rd(regs.PSW) & regs.CY


def test_da_mul_div_and_the_parity_flag():
    cpu = run([0x74, 0x56, 0x24, 0x67, 0xD4])  # BCD 56 + 67 = 123: A=23, CY
    assert cpu.a == 0x23 and cpu.rd(regs.PSW) & regs.CY
    cpu = run([0x74, 0x50, 0x75, 0xF0, 0xA0, 0xA4])  # 0x50 * 0xA0 = 0x3200
    assert (cpu.a, cpu.sfr[regs.B - 0x80]) == (0x00, 0x32) and cpu.rd(regs.PSW) & regs.OV
    cpu = run([0x74, 251, 0x75, 0xF0, 18, 0x84])  # 251 / 18 = 13 r 17
    assert (cpu.a, cpu.sfr[regs.B - 0x80]) == (13, 17) and not cpu.rd(regs.PSW) & regs.OV
    cpu = run([0x74, 7, 0x75, 0xF0, 0, 0x84])  # by zero: OV, A and B as they were
    assert (cpu.a, cpu.sfr[regs.B - 0x80]) == (7, 0) and cpu.rd(regs.PSW) & regs.OV
    # P is ACC's parity, whatever was written to PSW
    cpu = run([0x74, 0x01, 0x75, 0xD0, 0x00])
    assert cpu.rd(regs.PSW) & 1 == 1


def test_a_bit_write_to_rs0_switches_the_register_bank():
    # R0 of bank 0 = 0x11, of bank 1 = 0x88; PSW = bank 1; CLR PSW.3; MOV A,R0 -> 0x11
    cpu = run([0x75, 0x00, 0x11, 0x75, 0x08, 0x88, 0x75, 0xD0, 0x08, 0xC2, 0xD3, 0xE8])
    assert cpu.a == 0x11


def test_the_stack_wraps_and_push_sp_pushes_the_new_sp():
    cpu = run([0x75, 0x81, 0xFF, 0x74, 0x42, 0xC0, 0xE0])  # SP=FF; PUSH ACC -> RAM 0
    assert cpu.sfr[regs.SP - 0x80] == 0x00 and cpu.iram[0] == 0x42
    cpu = run([0xC0, 0x81])  # SP 07: PUSH SP -> RAM 08 holds 08
    assert cpu.iram[8] == 8 and cpu.sfr[regs.SP - 0x80] == 8


def test_calls_returns_and_relative_jumps():
    # LCALL 0x0010 (at 0x10: INC A; RET); JNZ +1 over INC R7; CJNE A,#1,+1 over INC R6
    prog = [0x12, 0x00, 0x10, 0x70, 0x01, 0x0F, 0xB4, 0x01, 0x01, 0x0E, 0x02, 0x00, 0x14]
    prog += [0x00] * (0x10 - len(prog)) + [0x04, 0x22, 0x00, 0x00]
    code = bytes(prog) + b"\x80\xfe"
    cpu = C.Cpu(code, limit=len(code))
    while cpu.pc != 0x14:
        cpu.step()
    assert cpu.a == 1 and cpu.iram[7] == 0 and cpu.iram[6] == 1 and cpu.sfr[1] == 7
    assert cpu.iram[8:10] == bytes([0x03, 0x00])  # the return address, low byte first


def test_a_port_reads_its_pins_and_read_modify_write_its_latch():
    def setup(cpu):  # noqa: ANN001, ANN202
        cpu.pins[regs.P1] = 0x0F  # the world pulls the upper four pins low
    cpu = run([0xE5, 0x90, 0xF5, 0x30, 0x63, 0x90, 0x01], setup=setup)  # MOV 30,P1; XRL P1,#1
    assert cpu.iram[0x30] == 0x0F and cpu.sfr[regs.P1 - 0x80] == 0xFE


def test_interrupts_by_priority_and_never_straight_after_reti():
    """A low interrupt L1, then a high one H while L1 is served (it nests), and a low one
    L2 raised meanwhile, which waits for L1's RETI and one more instruction of main."""
    # vectors: 0x03 INC R7; RETI   0x13 INC R6; RETI   0x1B INC R5; RETI   main at 0x30
    prog = [0x02, 0x00, 0x30, 0x0F, 0x32] + [0x00] * 14 + [0x0E, 0x32] + [0x00] * 6
    prog += [0x0D, 0x32] + [0x00] * (0x30 - 0x1D) + [0x00, 0x00, 0x00, 0x00]
    code = bytes(prog) + b"\x80\xfe"
    cpu = C.Cpu(code, limit=len(code))
    entered: list[tuple[int, int]] = []

    def pending():  # noqa: ANN202
        raised = [(0x03, 0)] + ([(0x13, 1), (0x1B, 0)] if entered else [])
        waiting = [r for r in raised if r[0] not in {v for v, _ in entered}]
        return max(waiting, key=lambda r: r[1]) if waiting else None

    def on_vector(v):  # noqa: ANN001, ANN202
        sp = cpu.sfr[regs.SP - 0x80]
        entered.append((v, cpu.iram[sp] << 8 | cpu.iram[sp - 1]))
    cpu.pending, cpu.on_vector = pending, on_vector
    while cpu.pc != 0x34:
        cpu.step()
    assert entered == [(0x03, 0x0000), (0x13, 0x0003), (0x1B, 0x0030)]
    assert (cpu.iram[7], cpu.iram[6], cpu.iram[5]) == (1, 1, 1) and cpu.level == -1


def test_an_illegal_opcode_and_running_off_the_code_are_faults():
    cpu = C.Cpu(bytes([0x00, 0xA5]), limit=2)
    cpu.step()
    with pytest.raises(C.CpuFault, match="0xA5 is not an MCS-51 instruction at PC 0x0001"):
        cpu.step()
    cpu = C.Cpu(bytes([0x00]), limit=1)
    cpu.step()
    with pytest.raises(C.CpuFault, match="ran off the end of the code at PC 0x0001"):
        cpu.step()


def test_the_core_counts_each_instruction_s_clocks_from_the_table():
    """The core adds ``isa.CYCLES`` per instruction, the same taken or not."""
    # NOP; MOV A,#1; MOV B,#3; MUL AB; DIV AB; CJNE A,#0,+0 (not taken); JZ +0 (taken)
    prog = [0x00, 0x74, 0x01, 0x75, 0xF0, 0x03, 0xA4, 0x84, 0xB4, 0x00, 0x00, 0xE4, 0x60,
            0x00]
    cpu = run(prog)
    ops = [0x00, 0x74, 0x75, 0xA4, 0x84, 0xB4, 0xE4, 0x60]
    assert cpu.cycles == sum(isa.CYCLES[op] for op in ops)


#: Where the DS89C420's one-clock core and the DS80C320's four-clock core (s51's DS320
#: model) take different machine cycles: RET and RETI, MUL and DIV, INC DPTR, and MOVX
#: (the DS89C420's stretch-free external access).  Only these opcodes' clocks rest on
#: the table alone; the clocks themselves are not restated here.
NOT_AS_THE_DS80C320 = {0x22, 0x32, 0x84, 0xA3, 0xA4, 0xE0, 0xE2, 0xE3, 0xF0, 0xF2, 0xF3}


def _clock_mismatches(cycles: bytes | bytearray, ds320: dict[int, int]) -> list[str]:
    rows = {r[0]: r for r in isa.TABLE}
    return [f"0x{op:02X} {rows[op][1]} {rows[op][2]}: table {cycles[op]}, s51 DS320 {n}"
            for op, n in sorted(ds320.items())
            if op not in NOT_AS_THE_DS80C320 and cycles[op] != n]


@pytest.fixture(scope="module")
def s51_ds320_cycles() -> dict[int, int]:
    if not R.s51_available():
        pytest.skip("s51 (Debian's sdcc-ucsim) not installed")
    return R.s51_machine_cycles("DS320")


def test_the_clock_table_agrees_with_s51_s_dallas_model(s51_ds320_cycles):
    """An independent source for CYCLES: s51's DS80C320 model counts machine cycles as
    the DS89C420 does for every opcode but the eleven named above (244 of 255 rows)."""
    assert len(s51_ds320_cycles) == 255
    assert _clock_mismatches(isa.CYCLES, s51_ds320_cycles) == []
    # the exceptions are real differences, not rows the comparison could pass anyway
    assert all(isa.CYCLES[op] != s51_ds320_cycles[op] for op in NOT_AS_THE_DS80C320)


def test_a_wrong_clock_count_in_the_table_is_caught(s51_ds320_cycles):
    """Negative control: one row's clocks off by one (LCALL 4 -> 5) fails the check."""
    wrong = bytearray(isa.CYCLES)
    wrong[0x12] += 1
    assert _clock_mismatches(wrong, s51_ds320_cycles) == [
        f"0x12 LCALL addr16: table {wrong[0x12]}, s51 DS320 {s51_ds320_cycles[0x12]}"]


_KIND_RE = {"direct": r"0x[0-9a-f]+( <\w+>)?", "#data": "#0x[0-9a-f]+",
            "#data16": "#0x[0-9a-f]+", "bit": r"0x[0-9a-f]+( <[\w.]+>)?",
            "/bit": r"/0x[0-9a-f]+( <[\w.]+>)?", "rel": r"0x[0-9a-f]+( <[\w.]+>)?",
            "addr11": r"0x[0-9a-f]+( <[\w.]+>)?", "addr16": r"0x[0-9a-f]+( <[\w.]+>)?"}


@pytest.fixture(scope="module")
def s51_disassembly(tmp_path_factory) -> dict[int, tuple[int, str, str]]:  # noqa: ANN001
    """opcode -> (bytes, mnemonic, operands) as s51 disassembles each opcode."""
    if not R.s51_available():
        pytest.skip("s51 (Debian's sdcc-ucsim) not installed")
    d = tmp_path_factory.mktemp("dis")
    code = bytearray(0x400)
    for op in range(256):
        code[op * 4] = op
    (d / "all.ihx").write_text(dumps(bytes(code), [(0, len(code))]))
    (d / "cmds").write_text(f'load "{d / "all.ihx"}"\ndc 0 0x3ff\nquit\n')
    out = subprocess.run(["s51", "-t", "C52", "-q", "-b", "-C", str(d / "cmds")],
                         stdin=subprocess.DEVNULL, capture_output=True, text=True,
                         timeout=60).stdout
    seen = {}
    for line in out.splitlines():
        m = re.match(r"0x([0-9a-f]{4})\s+\??\s*((?:[0-9a-f]{2} )+)\s*(\S+)\s*(.*)", line)
        if m and int(m.group(1), 16) % 4 == 0:
            seen[int(m.group(1), 16) // 4] = (len(m.group(2).split()), m.group(3),
                                              m.group(4).strip())
    assert sorted(seen) == list(range(256)), sorted(set(range(256)) - set(seen))
    return seen


def _disagreements(seen: dict[int, tuple[int, str, str]],
                   table: tuple[tuple[int, str, str, int], ...]) -> list[tuple]:
    """The rows of ``table`` whose mnemonic, length or operands s51 disassembles
    otherwise (the length from the operands, as ``isa`` derives it)."""
    wrong: list[tuple] = []
    for op, mnemonic, operands, _clocks in table:
        n, theirs_m, theirs_o = seen[op]
        if op == isa.ILLEGAL:
            if theirs_m != "-":
                wrong.append((hex(op), seen[op]))
            continue
        ours = [o for o in operands.split(",") if o]
        theirs = [o for o in re.split(r",(?![^<]*>)", theirs_o) if o]
        length = 1 + sum(2 if o in ("addr16", "#data16") else 1 for o in ours
                         if o in _KIND_RE)
        ok = (n == length and theirs_m == mnemonic and len(ours) == len(theirs) and all(
            re.fullmatch(_KIND_RE.get(a, re.escape(a)), b)
            for a, b in zip(ours, theirs, strict=True)))
        if not ok:
            wrong.append((hex(op), mnemonic, operands, seen[op]))
    return wrong


def test_the_instruction_table_agrees_with_s51_s_disassembler(s51_disassembly):
    """Every opcode's mnemonic, length and operands as s51 disassembles them: a source
    for the table's rows independent of ours (s51 models no DS89C420: the clocks are
    checked by nothing but the data sheet they came from)."""
    assert _disagreements(s51_disassembly, isa.TABLE) == []
    assert all(isa.LENGTH[op] == s51_disassembly[op][0] for op in range(256))


@pytest.mark.parametrize("row", [(0x75, "MOV", "direct,#data16", 2),  # a length
                                 (0x93, "MOVX", "A,@A+DPTR", 3),  # a mnemonic
                                 (0xB6, "CJNE", "@R1,#data,rel", 4),  # an operand
                                 (0x85, "MOV", "direct", 3)])  # an operand dropped
def test_a_wrong_row_in_the_table_is_found(s51_disassembly, row):  # noqa: ANN001
    table = tuple(row if r[0] == row[0] else r for r in isa.TABLE)
    assert [w[0] for w in _disagreements(s51_disassembly, table)] == [hex(row[0])]


# -- against s51 -----------------------------------------------------------------------
def _digest(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def _check(seeds: list[int], fast: bool = False) -> set[int]:
    golden = json.loads(DIGESTS.read_text())
    by_seed = {g["seed"]: g for g in golden["batches"]}
    drawn: set[int] = set()
    for seed in seeds:
        g = by_seed[seed]
        batch = R.make_batch(random.Random(seed), g["n"])
        ours = R.run_ours(batch, fast=fast)
        assert _digest(ours) == g["sha256"], (seed, fast, "differs from s51's run of it")
        drawn |= {op for s in batch.sequences for op in s}
    return drawn


def test_random_sequences_agree_with_s51():
    """600 sequences on the Python core against s51's dumps (their digests committed;
    s51 0.6.4); the compiled path's test runs all of them, and --slow all on this one."""
    golden = json.loads(DIGESTS.read_text())
    _check([g["seed"] for g in golden["batches"][:3]])


def test_the_compiled_path_agrees_with_s51_on_ten_thousand_sequences_with_every_opcode():
    from firmware_emu.mcs51 import fast
    if not fast.COMPILED:
        pytest.skip("numba is not in use (HIL_NO_JIT)")
    golden = json.loads(DIGESTS.read_text())
    assert sum(g["n"] for g in golden["batches"]) >= 10_000
    drawn = _check([g["seed"] for g in golden["batches"]], fast=True)
    assert drawn == set(R.OPCODES), sorted(set(R.OPCODES) - drawn)


@pytest.mark.slow
def test_ten_thousand_random_sequences_with_every_opcode_agree_with_s51():
    golden = json.loads(DIGESTS.read_text())
    seeds = [g["seed"] for g in golden["batches"]]
    assert sum(g["n"] for g in golden["batches"]) >= 10_000
    drawn = _check(seeds)
    assert drawn == set(R.OPCODES), sorted(set(R.OPCODES) - drawn)


@pytest.mark.skipif(not R.s51_available(), reason="s51 (Debian's sdcc-ucsim) not installed")
def test_s51_itself_still_gives_the_committed_digests():
    golden = json.loads(DIGESTS.read_text())
    for g in golden["batches"][:3]:
        batch = R.make_batch(random.Random(g["seed"]), g["n"])
        ref = R.run_s51(batch)
        assert _digest(ref) == g["sha256"], R.first_difference(R.run_ours(batch), ref)


# -- the chip: timers, serial port, idle -----------------------------------------------
FW = Path(__file__).parent / "data" / "mcs51"


def _new_chip(kind: str, code: bytes, limit: int):  # noqa: ANN202
    """The chip on the Python core, or on the compiled one (skipped where numba is not in
    use)."""
    from firmware_emu.mcs51 import fast
    from firmware_emu.mcs51.chip import Chip
    if kind == "python":
        return Chip(code, limit=limit, compiled=False)
    if not fast.COMPILED:
        pytest.skip("numba is not in use (HIL_NO_JIT)")
    return Chip(code, limit=limit, compiled=True)


@pytest.fixture(params=["python", "compiled"])
def kind(request) -> str:  # noqa: ANN001
    """Each chip test on both chips: the Python one and the compiled one."""
    return str(request.param)


def _chip(name: str, kind: str = "python"):  # noqa: ANN202
    img = load(FW / f"{name}.ihx")
    return _new_chip(kind, bytes(img.code), img.end)


def test_timer0_interrupts_every_millisecond_and_the_core_sleeps_between(kind):
    chip = _chip("tick", kind)
    chip.run_until(chip.clock(0.0505))
    toggles = [t for t, _ in chip.port_log[regs.P1]]
    assert len(toggles) == 50
    gaps = [b - a for a, b in zip(toggles, toggles[1:], strict=False)]
    # 922 ticks of 12 clocks, the reload written a few instructions into the ISR
    assert all(abs(g - 922 * 12) <= 24 for g in gaps), sorted(set(gaps))
    assert sum(gaps) / len(gaps) == pytest.approx(922 * 12, abs=1)


def test_the_uart_runs_at_the_rate_the_firmware_set_and_paces_its_bytes(kind):
    chip = _chip("echo", kind)
    chip.run_until(chip.clock(0.001))
    assert chip.baud == pytest.approx(9600)
    bit = chip.bit_clocks
    t = chip.clock(0.002)
    for k, b in enumerate(b"ABCDEFGH"):  # back to back, as a master would send a frame
        chip.receive(b, t + int((k + 1) * 10 * bit))
    chip.run_until(chip.clock(0.03))
    assert bytes(b for b, _ in chip.sent) == b"BCDEFGHI" and chip.overruns == 0
    starts = [s for _, s in chip.sent]
    # never before the byte it answers is complete; then 10 bit times apart, no faster
    assert starts[0] >= t + 10 * bit
    assert [b - a for a, b in zip(starts, starts[1:], strict=False)] == [int(10 * bit)] * 7


def test_bytes_the_firmware_does_not_read_in_time_are_overruns(kind):
    chip = _chip("echo", kind)
    chip.run_until(chip.clock(0.001))
    chip.cpu.sfr[regs.IE - 0x80] = 0  # the firmware's interrupts off: nobody reads SBUF
    t = chip.clock(0.002)
    for k in range(3):
        chip.receive(0x41 + k, t + k * 100)
    chip.run_until(chip.clock(0.004))
    assert chip.overruns == 2


# -- board II's firmware -----------------------------------------------------------------
class _World:
    """A robot moving at constant speed: compass turning, both axes counting; with
    ``outages``, a compass not ready (its port shows garbage) at 2.00-2.05 s and the
    position sensor off the floor (its counts frozen) at 3.0-3.1 s."""

    def __init__(self, outages: bool = False) -> None:
        self.outages = outages

    def compass(self, t):  # noqa: ANN001, ANN201
        if self.outages and 2.0 < t < 2.05:
            return 0x0ABC, True
        return int(900 + t * 100) % 3600, False

    def position_counts(self, t):  # noqa: ANN001, ANN201
        lost = self.outages and 3.0 < t < 3.1
        if self.outages and t > 3.0:
            t = 3.0 if t < 3.1 else t - 0.1
        return int(t * 5000), int(-t * 2000), lost


def _ask(board, req: int, t: float) -> list[tuple[bytes, float]]:  # noqa: ANN001
    """One request at t; the reply's bytes as the runner would collect them."""
    out = board.receive(bytes([req]), [t])
    now = t
    for _ in range(100):
        d = board.next_deadline()
        if d is None or d > t + 0.03:
            break
        now = max(now, d)
        out += board.handle_timer(now)
    return out


def test_board2_firmware_answers_as_the_icd_and_the_behavioural_board_do():
    from firmware_emu.board2 import Board2Core
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.build import image_path
    from protocols import icd

    fw = FirmwareBoard2(load(image_path("board2")), _World(), 0.0, 9600)
    ref = Board2Core(_World())
    T = icd.t_byte(9600)
    t = 0.01
    turnarounds = []
    for req in b"VAHPAZAPxA" + bytes([0x00, 0xFF]) + b"A" * 5:
        out = _ask(fw, req, t)
        want = ref.receive(bytes([req]), [t])[0][0]
        got = b"".join(b for b, _ in out)
        assert got == want, (chr(req), t, got.hex(" "), want.hex(" "))
        starts = [s for _, s in out]
        assert all(b - a == pytest.approx(T, abs=1e-7) for a, b in zip(starts, starts[1:],
                                                                          strict=False))
        turnarounds.append(starts[0] - t)
        t = starts[-1] + T + 0.005
    # the firmware's own turnaround: under the ICD's 1 ms, never negative
    assert 0 < min(turnarounds) and max(turnarounds) < icd.FW_LATENCY_LIMIT_S
    assert fw.fault is None


def test_board2_firmware_holds_the_last_good_heading_and_freezes_on_pos_lost():
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.build import image_path
    from protocols import board2

    fw = FirmwareBoard2(load(image_path("board2")), _World(outages=True), 0.0, 9600)

    def a(t: float) -> board2.Reply:
        return board2.Reply.decode(b"".join(b for b, _ in _ask(fw, ord("A"), t)))
    before = a(1.99)
    during = a(2.02)
    assert during.hdg_invalid == 1 and during.hdg == before.hdg != 0x0ABC
    assert a(2.5).hdg_invalid == 0
    lost, still = a(3.03), a(3.08)
    assert lost.pos_lost == still.pos_lost == 1 and (lost.x, lost.y) == (still.x, still.y)
    assert a(3.2).pos_lost == 0


@pytest.mark.skipif(__import__("shutil").which("sdcc") is None,
                    reason="sdcc (Debian's package) not installed")
def test_the_committed_images_are_what_the_sources_build_to():
    from firmware_emu.mcs51.build import main
    assert main(["--check"]) == 0


# -- board I's firmware ------------------------------------------------------------------
class _Drive:
    """Wheels turning at constant speed; the bridges as the firmware's pins set them."""

    def __init__(self) -> None:
        self.bridges: list[tuple[float, tuple[int, ...]]] = []

    def set_bridges(self, t, *state):  # noqa: ANN001, ANN002, ANN201
        self.bridges.append((t, state))

    def wheel_counts(self, t):  # noqa: ANN001, ANN201
        return int(t * 300), int(t * 310)


def _command(board, frame: bytes, t: float, settle: float = 0.009):  # noqa: ANN001, ANN202
    from protocols import icd
    T = icd.t_byte(9600)
    times = [t + (k + 1) * T for k in range(len(frame))]
    out = board.receive(frame, times)
    for _ in range(300):
        d = board.next_deadline()
        if d is None or d > times[-1] + settle:
            break
        out += board.handle_timer(max(d, times[-1]))
    return b"".join(b for b, _ in out), [s for _, s in out], times[-1]


def _board1():  # noqa: ANN202
    from firmware_emu.mcs51.boards import FirmwareBoard1
    from firmware_emu.mcs51.build import image_path
    drive = _Drive()
    return FirmwareBoard1(load(image_path("board1")), drive, 0.0, 9600), drive


def test_board1_firmware_answers_latches_and_drives_as_the_icd_says():
    from protocols import icd
    from protocols.board1 import Command, Reply

    fw, drive = _board1()
    t = 0.01
    seen = []
    zero_at = (0, 0)  # the world's counts at the last ZERO
    for seq, kw in enumerate([dict(dir1=1, pwm1=128, pwm2=128), dict(dir1=1, pwm1=200, pwm2=60),
                              dict(zero=1), dict(dir1=1, dir2=1, pwm1=255, pwm2=10),
                              dict(brake=1, pwm1=90, pwm2=90)]):
        raw, starts, done = _command(fw, Command(seq=seq, **kw).encode(), t)
        r = Reply.decode(raw)
        assert r.seq == seq and r.cerr == 0 and r.wdt == 0
        assert 0 < starts[0] - done < icd.FW_LATENCY_LIMIT_S  # its own turnaround
        assert all(b - a == pytest.approx(icd.t_byte(9600), abs=1e-7)
                   for a, b in zip(starts, starts[1:], strict=False))
        # latched at the command's stop bit, from the last ZERO: ENC1 = -left (mirrored)
        world = (-int(done * 300), int(done * 310))
        if kw.get("zero"):
            zero_at = world
        want = (world[0] - zero_at[0], world[1] - zero_at[1])
        assert abs(((r.enc1 - want[0] + 0x8000) & 0xFFFF) - 0x8000) <= 1, (r, want)
        assert abs(((r.enc2 - want[1] + 0x8000) & 0xFFFF) - 0x8000) <= 1, (r, want)
        seen.append(drive.bridges[-1][1])
        t = done + 0.02
    # the bridges as measured from the pins, a period after each command
    assert seen[0][:3] == (1, 0, 0) and abs(seen[0][3] - 128) <= 2 and abs(seen[0][4] - 128) <= 2
    assert abs(seen[1][3] - 200) <= 2 and abs(seen[1][4] - 60) <= 2
    assert seen[2][3:] == (0, 0)
    assert seen[3][:2] == (1, 1) and seen[3][3] == 255 and abs(seen[3][4] - 10) <= 2
    assert seen[4][2] == 1 and seen[4][3:] == (0, 0)
    assert fw.fault is None


def test_board1_firmware_watchdog_bad_checksum_and_partial_timeout():
    from protocols.board1 import Command, Reply

    fw, drive = _board1()
    _, _, done = _command(fw, Command(seq=1, dir1=1, pwm1=90, pwm2=90).encode(), 0.01)
    _, _, done = _command(fw, Command(seq=2).encode(), done + 0.085)  # 85 ms: no trip
    _, _, done = _command(fw, Command(seq=3, dir1=1, pwm1=90, pwm2=90).encode(), done + 0.01)
    for _ in range(100):  # 125 ms of quiet: the watchdog stops the motors
        d = fw.next_deadline()
        if d is None or d > done + 0.125:
            break
        fw.handle_timer(d)
    assert drive.bridges[-1][1][3:] == (0, 0)
    raw, _, done = _command(fw, Command(seq=4).encode(), done + 0.125)
    assert Reply.decode(raw).wdt == 1
    raw, _, done = _command(fw, Command(seq=5).encode(), done + 0.01)
    assert Reply.decode(raw).wdt == 0
    bad = bytearray(Command(seq=6).encode())
    bad[4] ^= 0x5A
    raw, _, done = _command(fw, bytes(bad), done + 0.01)
    assert raw == b""
    raw, _, done = _command(fw, Command(seq=7).encode(), done + 0.01)
    assert Reply.decode(raw).cerr == 1
    frame = Command(seq=8).encode()
    fw.receive(frame[:2], [done + 0.005, done + 0.006])
    raw, _, done = _command(fw, frame[2:], done + 0.014)  # 8 ms gap: dropped
    assert raw == b""
    raw, _, done = _command(fw, Command(seq=9).encode(), done + 0.01)
    assert Reply.decode(raw).cerr == 1


def test_while_board1_firmware_sends_it_runs_once_a_byte_where_the_line_frees():
    """Each reply byte is known a byte time before its write is due: the chip runs where
    the byte before it leaves the line (just after the WirePort's wake-up that writes it),
    once a byte, and nothing is said about a late byte."""
    from firmware_emu.mcs51.boards import AFTER_WRITE_S, SPIN_S, FirmwareBoard1
    from firmware_emu.mcs51.build import image_path
    from protocols import icd
    from protocols.board1 import REPLY_LEN, Command

    said: list[str] = []
    fw = FirmwareBoard1(load(image_path("board1")), _Drive(), 0.0, 9600, log=said.append)
    T = icd.t_byte(9600)
    frame = Command(seq=1, dir1=1, pwm1=90, pwm2=90).encode()
    times = [0.01 + (k + 1) * T for k in range(len(frame))]
    starts = [s for _, s in fw.receive(frame, times)]
    assert len(starts) == 1  # the first byte; its transmit interrupt writes the next
    wakes, on_line = 0, []
    while len(starts) < REPLY_LEN:
        d = fw.next_deadline()
        assert d is not None and d < times[-1] + 0.02
        new = [s for _, s in fw.handle_timer(d)]
        wakes += 1
        if new:
            on_line.append(d - starts[-1])
            # the WirePort writes a byte at its stop bit (its wake-up SPIN_S before): this
            # one's write is due a byte time after it became known
            assert new[0] + T - SPIN_S - d > 0.99 * T
        starts += new
    # where the byte before leaves the line, or sooner where another wake-up (the bridges'
    # check) ran the chip past its transmit interrupt
    at_free = T - SPIN_S + AFTER_WRITE_S
    assert max(on_line) == pytest.approx(at_free, abs=2e-7)
    assert sum(x == pytest.approx(at_free, abs=2e-7) for x in on_line) >= REPLY_LEN - 2
    assert wakes <= REPLY_LEN + 1  # a byte a wake-up, and the bridges' check among them
    assert said == []


class _CountingDrive(_Drive):
    def __init__(self) -> None:
        super().__init__()
        self.asked: list[float] = []

    def wheel_counts(self, t):  # noqa: ANN001, ANN201
        self.asked.append(t)
        return super().wheel_counts(t)


def test_board1_firmware_asks_the_world_every_5_ms_between_commands_and_at_each():
    """Between bytes from the line the pins follow the world every ``WORLD_EVERY_S`` (not
    at every wake-up); a command's byte asks it at that byte, so the latch is exact."""
    from firmware_emu.mcs51.boards import WORLD_EVERY_S, FirmwareBoard1
    from firmware_emu.mcs51.build import image_path
    from protocols.board1 import Command, Reply

    drive = _CountingDrive()
    fw = FirmwareBoard1(load(image_path("board1")), drive, 0.0, 9600)
    _, _, done = _command(fw, Command(seq=1, dir1=1, pwm1=200, pwm2=200).encode(), 0.01)
    n, t = len(drive.asked), done
    wakes = 0
    while t < done + 0.1:  # 100 ms of PWM, no bytes
        d = fw.next_deadline()
        assert d is not None
        fw.handle_timer(d)
        t, wakes = d, wakes + 1
    quiet = drive.asked[n:]
    assert wakes > len(quiet)  # asked at some wake-ups only
    assert len(quiet) <= 0.1 / WORLD_EVERY_S + 1
    assert all(b - a >= WORLD_EVERY_S for a, b in zip(quiet, quiet[1:], strict=False))
    raw, _, done = _command(fw, Command(seq=2).encode(), t + 0.0013)
    assert any(a == pytest.approx(done) for a in drive.asked)  # at the command's last byte
    r = Reply.decode(raw)
    assert abs(((r.enc2 - int(done * 310) + 0x8000) & 0xFFFF) - 0x8000) <= 1


def _serve_board1(image, script, per_byte: bool = False):  # noqa: ANN001, ANN202
    """Board I's firmware behind the runner in virtual time, the master writing ``script``
    ((pause, bytes), ...): the bytes it sent back with their stamps, the bridges as the
    world saw them, what the board said, its receive calls' byte times."""
    import asyncio

    from firmware_emu.mcs51.boards import FirmwareBoard1
    from firmware_emu.runner import BoardRunner
    from protocols.link import Clock, memory_pair, run
    from protocols.link.wire import WirePort

    said: list[str] = []
    calls: list[list[float]] = []

    class Board(FirmwareBoard1):
        def receive(self, data, times):  # noqa: ANN001, ANN202
            calls.append(times)
            return super().receive(data, times)

    async def main():  # noqa: ANN202
        drive = _Drive()
        fw = Board(image, drive, Clock.now(), 9600, log=said.append)
        fw._per_byte = per_byte
        emu, user = memory_pair()
        task = asyncio.ensure_future(BoardRunner("b1", fw, WirePort(emu, 9600)).run())
        got: list[tuple[int, float]] = []

        async def read() -> None:
            while True:
                data, t = await user.read()
                got.extend((b, t) for b in data)
        reader = asyncio.ensure_future(read())
        for pause, data in script:
            await Clock().sleep(pause)
            user.write(data)
        await Clock().sleep(0.05)
        task.cancel()
        reader.cancel()
        return got, drive.bridges, fw
    got, bridges, fw = run(main, virtual=True)
    return got, bridges, said, calls, fw


def _master_script():  # noqa: ANN202
    from protocols.board1 import Command
    cmds = [Command(seq=k, dir1=1, pwm1=60 + 10 * k, pwm2=200 - 10 * k).encode()
            for k in range(6)]
    bad = bytearray(cmds[2])
    bad[3] ^= 0x10
    return [(0.01, cmds[0]), (0.02, cmds[1]), (0.02, bytes(bad)), (0.02, b"\x00" + cmds[3]),
            (0.02, cmds[4][:3]), (0.008, cmds[4][3:]),  # a gap: the partial is dropped
            (0.02, cmds[5] + cmds[0])]  # two back to back


def test_board1_firmware_takes_a_command_at_its_last_byte_as_it_takes_it_byte_by_byte():
    """The bytes before a command's last go onto the chip's queue early (one wake-up a
    command): the same replies at the same times, the same bridges, as with a wake-up at
    every byte, bad checksum, stray byte, partial frame and back-to-back commands included."""
    from firmware_emu.mcs51.build import image_path
    from protocols.board1 import REPLY_LEN
    image = load(image_path("board1"))
    script = _master_script()
    ahead = _serve_board1(image, script)
    each = _serve_board1(image, script, per_byte=True)
    assert len(ahead[0]) == 5 * REPLY_LEN and ahead[0] == each[0]
    # the pins are the same; the bridges as measured a few ms after each command too (at
    # every byte the board looks more often, mid-command, and sees more transients)
    def at(log, t):  # noqa: ANN001, ANN202
        return [state for u, state in log if u <= t][-1:]
    looks = [times[-1] + 0.004 for times in ahead[3]] + [1.0]
    assert [at(ahead[1], t) for t in looks] == [at(each[1], t) for t in looks]
    assert len({tuple(at(ahead[1], t)) for t in looks}) == 4  # 4 settings, the last twice
    assert ahead[2] == each[2] == []
    assert len(ahead[3]) < len(each[3]) / 2  # a quiet batch and the last byte: in use
    assert not ahead[4]._per_byte


def test_a_board1_firmware_that_answers_mid_frame_is_woken_at_every_byte_from_then_on():
    """A firmware that answers bytes before a command's last (here one that echoes every
    byte + 1) is found out at the first command, said once, and served byte by byte."""
    from protocols import icd

    got, _, said, calls, fw = _serve_board1(load(FW / "echo.ihx"), _master_script())
    sent = b"".join(d for _, d in _master_script())
    assert bytes(b for b, _ in got) == bytes((b + 1) & 0xFF for b in sent)
    assert fw._per_byte
    assert "board I firmware answered before a command's last byte: woken at every byte " \
           "from now on" in said
    # from the second command on, each echo starts within the firmware's latency of the
    # byte it answers (its stop bit): none late
    n0 = len(_master_script()[0][1])
    rx = [t for times in calls for t in times]
    T = icd.t_byte(9600)
    lag = [t - T - r for (_, t), r in zip(got[n0:], rx[n0:], strict=True)]
    assert len(lag) >= 30 and 0 <= min(lag) and max(lag) < icd.FW_LATENCY_LIMIT_S


def test_a_host_stall_during_a_reply_is_not_taken_for_an_answer_mid_frame():
    """A reply known late (the host stalled) while the next command's first bytes are
    held: late, said once, and the board stays at one wake-up a command, since the late
    byte started before any held byte came."""
    from firmware_emu.mcs51.boards import FirmwareBoard1
    from firmware_emu.mcs51.build import image_path
    from protocols import icd
    from protocols.board1 import Command

    said: list[str] = []
    fw = FirmwareBoard1(load(image_path("board1")), _Drive(), 0.0, 9600, log=said.append)
    T = icd.t_byte(9600)
    first = [0.01 + (i + 1) * T for i in range(5)]
    assert len(fw.receive(Command(seq=1, pwm1=90, pwm2=90).encode(), first)) == 1
    held = [first[-1] + 0.004 + (i + 1) * T for i in range(2)]
    assert fw.receive(Command(seq=2, pwm1=90, pwm2=90).encode()[:2], held) == []
    rest = fw.handle_timer(held[-1] + 0.005)  # the stall: the reply's bytes known late
    assert len(rest) >= 5 and rest[0][1] < held[0]
    assert any("sent late" in line for line in said)
    assert not fw._per_byte and not any("woken at every byte" in line for line in said)


def test_a_firmware_uart_at_another_rate_than_the_line_is_said_once():
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.build import image_path

    said: list[str] = []
    fw = FirmwareBoard2(load(image_path("board2")), _World(), 0.0, 19200, log=said.append)
    _ask(fw, ord("V"), 0.01)
    _ask(fw, ord("V"), 0.05)
    assert said == ["board II firmware's UART runs at 9600 baud; the line is 19200: each "
                    "UART reads what it samples of the other's frames (framing errors, other "
                    "bytes)"]


def test_a_firmware_that_runs_off_its_code_stops_with_the_pc_and_falls_silent():
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.ihex import parse

    said: list[str] = []
    img = parse(":0300000002000AF1\n:01000A0000F5\n:00000001FF\n")  # LJMP 0x0A; NOP; (end)
    fw = FirmwareBoard2(img, _World(), 0.0, 9600, log=said.append)
    assert fw.receive(b"A", [0.01]) == [] and fw.next_deadline() is None
    assert said == ["board II firmware stopped: ran off the end of the code at PC 0x000B"]


@pytest.mark.parametrize("mode", ["", "coverage", "trace"])
@pytest.mark.parametrize("board", ["board1", "board2"])
def test_the_compiled_chip_runs_the_boards_firmware_as_the_python_chip_does(board, mode):
    """The chip on the Python core and on the compiled one (its loop compiled too;
    board II's compass port a Python read hook, given to it as board II's is): the same
    bytes at the same clocks, the same pin writes, the same memory, after commands,
    requests and encoder pulses.  With coverage on, the same count of every instruction
    and of every branch taken, and nothing else changed; with a trace on both, nothing
    changed and the same events at the same clocks, and the same last instructions."""
    from firmware_emu.mcs51.trace import Trace
    coverage = mode == "coverage"
    from firmware_emu.mcs51 import fast
    from firmware_emu.mcs51.chip import Chip
    from protocols import board1
    if not fast.COMPILED:
        pytest.skip("numba is not in use (HIL_NO_JIT)")
    img = load(Path(__file__).resolve().parents[1] / "firmware_emu" / "firmware"
               / f"{board}.ihx")
    code = bytes(img.code)
    chips = [Chip(code, limit=img.end, compiled=False,
                  trace=Trace() if mode == "trace" else None),
             Chip(code, limit=img.end, compiled=True,
                  trace=Trace() if mode == "trace" else None)]
    for chip in chips:
        cpu = chip.cpu
        if coverage:
            cpu.enable_coverage()
        # the compass's two bytes as the clock runs (P2.0 selects the high one)
        cpu.on_read(regs.P1, lambda cpu=cpu: (cpu.cycles >> (12 if cpu.sfr[0x20] & 1 else 4))
                    & 0x7F)
        chip.run_until(chip.clock(0.005))
        bit = chip.bit_clocks
        assert bit is not None
        for k in range(8):  # a request every 20 ms, the encoders counting between
            t = chip.clock(0.01 + 0.02 * k)
            frame = (board1.Command(k, dir1=1, pwm1=30 * k, pwm2=200 - 20 * k).encode()
                     if board == "board1" else b"AHPZ"[k % 4:k % 4 + 1])
            for i, b in enumerate(frame):
                chip.receive(b, t + int((i + 1) * 10 * bit))
            for j in range(30):
                chip.pulse(t + 4000 + 5000 * j, regs.P3, 2 + (j & 1))
            chip.pulses(t + 2000, 150_000, 25, regs.P3, 3 - (k & 1))
        chip.run_until(chip.clock(0.2))
    python, compiled = chips
    assert compiled.compiled and not python.compiled
    assert len(python.sent) > 8 and python.port_log[regs.P0 if board == "board1" else regs.P2]
    for other in (compiled,):
        assert other.sent == python.sent
        assert other.port_log == python.port_log
        assert (other.cpu.iram, other.cpu.sfr, other.cpu.xram, other.cpu.pc) == (
            python.cpu.iram, python.cpu.sfr, python.cpu.xram, python.cpu.pc)
        assert other.cpu.cycles == python.cpu.cycles
        assert other.cpu.stack_high_water == python.cpu.stack_high_water > 0x2B
        if coverage:
            assert python.cpu.hits.sum() > 1000 and python.cpu.taken.sum() > 100
            assert (other.cpu.hits == python.cpu.hits).all()
            assert (other.cpu.taken == python.cpu.taken).all()
        else:
            assert other.cpu.hits is None and python.cpu.hits is None
    if mode == "trace":
        kinds = {e[1] for e in python.trace.events}
        assert kinds >= {"irq", "reti", "sfr", "rx", "tx"}, kinds
        assert [e[3] for e in python.trace.events if e[1] == "tx"] == [b for b, _ in
                                                                       python.sent]
        assert len(python.trace.ring) == 64 and python.trace.ring[-1][1] != 0
        assert compiled.trace.seen == python.trace.seen > 1000
        def core_and_uart(trace):  # noqa: ANN001, ANN202 - the UART's bytes come as drained
            events = list(trace.events)
            return ([e for e in events if e[1] not in ("rx", "tx")],
                    sorted(e for e in events if e[1] in ("rx", "tx")))
        assert core_and_uart(compiled.trace) == core_and_uart(python.trace)
        assert list(compiled.trace.ring) == list(python.trace.ring)


def test_an_interrupt_waits_one_instruction_after_ie_is_written_on_both_chips(kind):
    """INT0's request is pending when IE enables it: the instruction after the write
    runs first (the ISR copies 30h: 1), as after RETI; and on both chips."""
    code = bytearray(0x40)
    code[0:3] = bytes.fromhex("020010")  # LJMP 10h
    code[3:7] = bytes.fromhex("853031 32")  # INT0: MOV 31h,30h; RETI
    # IT0; 60 clocks' wait (INT0's edge comes); IE = EA | EX0; INC 30h
    code[0x10:0x1D] = bytes.fromhex("D288 7F14 DFFE 75A881 0530 80FE")
    chip = _new_chip(kind, bytes(code), len(code))
    chip.pulse(30, regs.P3, 2)
    chip.run_until(2000)
    assert chip.cpu.iram[0x31] == 1 and chip.cpu.iram[0x30] == 1


FAULTS = {  # a program whose fault each chip says alike, with the PC
    "timer mode 3": "758903 D28C 80FE",  # TMOD = 3; SETB TR0
    "power-down": "758702 80FE",  # PCON = PD
    "no baud rate": "759941 80FE",  # SBUF written, no timer running
    "off the code": "00 00",
    "illegal opcode": "00 A5",
}


@pytest.mark.parametrize("what", sorted(FAULTS))
def test_both_chips_stop_at_the_same_fault_with_the_same_words(what):
    from firmware_emu.mcs51.cpu import CpuFault
    said = []
    for kind in ("python", "compiled"):
        code = bytes.fromhex(FAULTS[what])
        chip = _new_chip(kind, code, len(code))
        if what == "timer mode 3":
            chip.cpu.sfr[regs.IE - 0x80] = 0x82  # the timer's interrupt on: its overflow looked for
        with pytest.raises(CpuFault) as e:
            chip.run_until(1000)
        said.append(str(e.value))
    assert said[0] == said[1], said


# -- the DS89C420's watchdog timer -------------------------------------------------------
TA_OPEN = bytes.fromhex("75C7AA 75C755")  # MOV TA,#0AAh; MOV TA,#55h: the timed access


def _wd_chip(main: bytes, isr: bytes = b"", kind: str = "python"):  # noqa: ANN202
    code = bytearray(0x80)
    code[:len(main)] = main
    code[0x63:0x63 + len(isr)] = isr
    return _new_chip(kind, bytes(code), len(code))


def test_a_firmware_that_stops_kicking_the_watchdog_is_reset_and_keeps_its_ram(kind):
    from firmware_emu.mcs51.regs import CLOCK_HZ, WTRF
    # EWT through the timed access, count the starts in RAM, then hang
    chip = _wd_chip(TA_OPEN + bytes.fromhex("43D802 0530 80FE"), kind=kind)
    chip.run_until(CLOCK_HZ // 10)  # 100 ms: the 2^17-clock watchdog times out 8 times
    first = (1 << 17) + 512
    assert chip.watchdog_resets[:2] == [first, 2 * first]
    assert chip.cpu.iram[0x30] == len(chip.watchdog_resets) + 1  # RAM kept over a reset
    assert chip.cpu.sfr[0xD8 - 0x80] & WTRF


def test_a_firmware_that_kicks_the_watchdog_runs_on_and_its_bits_need_the_timed_access(kind):
    from firmware_emu.mcs51.regs import CLOCK_HZ, EWT, WDIF
    kick = TA_OPEN + bytes.fromhex("43D801")  # ORL WDCON,#01h: RWT
    wait = bytes.fromhex("7F00 DFFE")  # MOV R7,#0; DJNZ R7,$: 770 clocks between kicks
    chip = _wd_chip(TA_OPEN + bytes.fromhex("43D802") + kick + wait + bytes.fromhex("80F1"),
                    kind=kind)
    chip.run_until(CLOCK_HZ // 5)  # 17 timeouts' worth
    assert chip.watchdog_resets == [] and chip.cpu.sfr[0xD8 - 0x80] & EWT
    # without the sequence (or with a gap in it) EWT does not change; WDIF still comes
    for main in (bytes.fromhex("43D802 80FE"),
                 bytes.fromhex("75C7AA 00 75C755 43D802 80FE")):  # a NOP between: too late
        chip = _wd_chip(main + bytes(8) + bytes.fromhex("E5D8"), kind=kind)
        chip.run_until(CLOCK_HZ // 5)
        assert chip.watchdog_resets == []
        assert not chip.cpu.sfr[0xD8 - 0x80] & EWT and chip.read_sfr(0xD8) & WDIF


def test_the_watchdog_interrupt_comes_every_timeout_where_ewdi_is_set(kind):
    from firmware_emu.mcs51.regs import CLOCK_HZ
    main = bytes.fromhex("75E810 D2AF 80FE")  # EIE = EWDI; SETB EA; SJMP $
    isr = bytes.fromhex("0531") + TA_OPEN + bytes.fromhex("53D8F7 32")  # count; clear WDIF
    chip = _wd_chip(main, isr, kind)
    chip.run_until(CLOCK_HZ // 10)
    assert chip.cpu.iram[0x31] == CLOCK_HZ // 10 // (1 << 17)  # 8 timeouts in 100 ms
    assert chip.watchdog_resets == []


# -- a firmware UART at another rate than the line ----------------------------------------
BURST = bytes([0x55, 0x0F, 0xF0, 0x41, 0xC3, 0x99, 0x7E, 0x01])


def _burst_image(rate: str) -> tuple[bytes, int]:
    """A firmware that sends ``BURST`` once, polling TI, then spins: its UART at 4800
    (TH1 = 0xFA), 9600 (0xFD) or 19200 (0xFD with SMOD)."""
    th1 = {"4800": 0xFA, "9600": 0xFD, "19200": 0xFD}[rate]
    third = [0x43, 0x87, 0x80] if rate == "19200" else [0x75, 0x8B, th1]  # ORL PCON / TL1
    code = bytearray(0x40)
    prog = [0x75, 0x89, 0x20,  # MOV TMOD,#20h: timer 1, 8-bit auto-reload
            0x75, 0x8D, th1,  # MOV TH1,#th1
            *third,
            0x75, 0x98, 0x50,  # MOV SCON,#50h: mode 1, receiver on
            0xD2, 0x8E,  # SETB TR1
            0x90, 0x00, 0x30,  # MOV DPTR,#0030h
            0xE4, 0x93,  # loop: CLR A; MOVC A,@A+DPTR
            0x60, 0xFE,  # JZ $: the end of the table, spin
            0xF5, 0x99,  # MOV SBUF,A
            0x30, 0x99, 0xFD,  # JNB TI,$
            0xC2, 0x99,  # CLR TI
            0xA3,  # INC DPTR
            0x80, 0xF2]  # SJMP loop
    code[:len(prog)] = bytes(prog)
    code[0x30:0x30 + len(BURST) + 1] = BURST + b"\x00"
    return bytes(code), 0x30 + len(BURST) + 1


def _line_oracle(frames: list[tuple[int, int]], bit: int, rx_bit: int) -> tuple[bytes, int]:
    """A receiver at ``rx_bit`` clocks a bit, clock by clock over the line's level: the
    bytes it reads and its framing errors (an oracle that shares no code with uart)."""
    end = max(at for _, at in frames) + 10 * bit + 20 * rx_bit
    line = np.ones(end, dtype=np.int8)
    for b, at in frames:
        bits = [0, *((b >> i) & 1 for i in range(8)), 1]
        for k, v in enumerate(bits):
            line[at + k * bit:at + (k + 1) * bit] = v
    out, errors, c = bytearray(), 0, 1
    while c < end - 10 * rx_bit:
        if not (line[c] == 0 and line[c - 1] == 1):
            c += 1
            continue
        s = [int(line[c + (2 * k + 1) * rx_bit // 2]) for k in range(10)]
        if s[0]:
            c += 1
            continue
        stop = c + 19 * rx_bit // 2
        c = stop + 1
        if s[9]:
            out.append(sum(s[1 + i] << i for i in range(8)))
        else:
            errors += 1
            while c < end and line[c] == 0:
                c += 1
    return bytes(out), errors


@pytest.mark.parametrize("rate", ["4800", "19200", "9600"])
def test_a_uart_at_another_rate_puts_on_the_line_what_a_9600_receiver_samples(rate):
    """4800 and 19200 against a 9600 line: the bytes the master gets are what a 9600
    receiver samples of the firmware's own frames (framing errors, other bytes), as a
    clock-by-clock oracle reads them; it is said once. At 9600: the bytes themselves."""
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.chip import Chip
    from firmware_emu.mcs51.ihex import parse

    code, end = _burst_image(rate)
    img = parse(dumps(code, [(0, end)]))
    said: list[str] = []
    fw = FirmwareBoard2(img, _World(), 0.0, 9600, log=said.append)
    out: list[tuple[bytes, float]] = []
    t = 0.0
    while t < 0.05:
        t += 0.0005
        out += fw.handle_timer(t)
    got = b"".join(b for b, _ in out)
    # the firmware's own frames: the same image on a chip of its own (nothing on its pins)
    alone = Chip(code, limit=end)
    alone.run_until(alone.clock(0.05))
    frames = list(alone.sent)
    assert bytes(b for b, _ in frames) == BURST
    bit = int(alone.bit_clocks or 0)
    assert bit == {"4800": 2304, "9600": 1152, "19200": 576}[rate]
    if rate == "9600":
        assert got == BURST and fw.framing_errors == 0 and not said
        assert [s for _, s in out] == [fw.time(at) for _, at in frames]
        return
    want, errors = _line_oracle(frames, bit, 1152)
    assert got == want and fw.framing_errors == errors, (got.hex(" "), want.hex(" "))
    assert got != BURST
    assert len(said) == 1 and f"UART runs at {rate} baud; the line is 9600" in said[0]
    assert f"a 9600-baud receiver dropped {errors} of its frames" in fw.status(0.05)


# -- symbols ------------------------------------------------------------------------------
def test_the_committed_symbols_are_the_images_and_name_functions_and_lines():
    from firmware_emu.mcs51 import symbols
    from firmware_emu.mcs51.build import image_path
    for board in ("board1", "board2"):
        img = load(image_path(board))
        sym, why = symbols.for_image(image_path(board), bytes(img.code[:img.end]))
        assert sym is not None and why == "", why
        names = [n for _, n in sym.functions]
        assert "main" in names and "serial_isr" in names
        main_at = dict((n, a) for a, n in sym.functions)["main"]
        assert sym.where(main_at).endswith("in main") and sym.where(main_at).startswith(
            "main.c:")
    img = load(image_path("board1"))
    b1, _ = symbols.for_image(image_path("board1"), bytes(img.code[:img.end]))
    assert b1 is not None and b1.variables["enc1"][0] == "data" and b1.variables["enc1"][2] == 2


def test_a_firmware_fault_names_the_c_function_and_line(tmp_path):
    """Board I's own firmware with its INT0 handler's first byte made 0xA5 (and a symbol
    table for that image): the first encoder edge stops it, named in C."""
    from firmware_emu.mcs51 import symbols
    from firmware_emu.mcs51.boards import FirmwareBoard1
    from firmware_emu.mcs51.build import image_path

    img = load(image_path("board1"))
    sym, _ = symbols.for_image(image_path("board1"), bytes(img.code[:img.end]))
    at = dict((n, a) for a, n in sym.functions)["int0_isr"]
    code = bytearray(img.code[:img.end])
    code[at] = 0xA5
    path = tmp_path / "broken.ihx"
    path.write_text(dumps(bytes(code), [(0, len(code))]))
    sym.image_sha256 = symbols.image_digest(bytes(code))
    symbols.sidecar(path).write_text(sym.to_json())
    said: list[str] = []
    fw = FirmwareBoard1(load(path), _Drive(), 0.0, 9600, log=said.append)
    for k in range(1, 20):  # the wheels turn: the world's pulses reach INT0
        fw.handle_timer(0.005 * k)
    assert said == [f"board I firmware stopped: opcode 0xA5 is not an MCS-51 instruction at "
                    f"PC 0x{at:04X} (main.c:56, in int0_isr)"], said


def test_symbols_made_for_another_image_are_refused_and_said_once(tmp_path):
    from firmware_emu.mcs51 import symbols
    from firmware_emu.mcs51.boards import FirmwareBoard2
    from firmware_emu.mcs51.build import image_path

    img = load(image_path("board2"))
    code = bytearray(img.code[:img.end])
    code[-1] ^= 0xFF  # another image
    path = tmp_path / "other.ihx"
    path.write_text(dumps(bytes(code), [(0, len(code))]))
    symbols.sidecar(path).write_text(symbols.sidecar(image_path("board2")).read_text())
    said: list[str] = []
    fw = FirmwareBoard2(load(path), _World(), 0.0, 9600, log=said.append)
    assert fw.symbols is None
    assert len(said) == 1 and "was made for another image than other.ihx" in said[0]
    assert fw.where(0x100) == ""

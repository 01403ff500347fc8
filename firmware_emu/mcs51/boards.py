"""A firmware image on the chip, as a board core: the same ``Core`` the behavioural boards
are (``firmware_emu/runner.py``), so the rig's runner, WirePort pacing and faults apply.

Time: the chip's clock 0 is the rig's start; a byte from the line reaches the chip at
its stop bit, and each byte the firmware writes to SBUF goes to the WirePort with the
start time the chip gave it.  While it sends, the chip runs when the byte on the line
ends (in the loop wake-up that writes that byte to the port): the byte its transmit
interrupt writes next is known then, a byte time before the WirePort writes it.  The
chip may run ``RUN_AHEAD_S`` past the loop's present; the world is never asked about a
time later than the present (a sensor read in the run-ahead sees the present).  A
firmware still awake then (its main loop at work) runs on, up to ``AWAKE_AHEAD_S``,
until it sleeps or sends.  A request that arrives while the chip is ahead is delivered
at the chip's clock: up to ``RUN_AHEAD_S`` late (``AWAKE_AHEAD_S`` behind a busy main
loop), never early.  Board I's chip takes a command at its last byte, the bytes before
it queued at their own stop bits (``FirmwareBoard1.receive``).

Board II's world, behind the pins (the ICD names the ports; the rest is ours, in
docs/firmware.md): the compass on P1, high byte (bit 7 not ready, bits 3-0 HDG 11-8)
while P2.0 is high, low byte while low; the position sensor's lead/lag pulses, A on
INT0 (X) and INT1 (Y), B on P3.4 and P3.5, high at A's falling edge for +1, spread
evenly over each stretch between two looks at the world (at each request, else at most
``WORLD_EVERY_S`` apart); POS_LOST on P2.1.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

from firmware_emu.backend import DriveBackend, SensorBackend
from protocols.board1 import command_deframer
from protocols.errors import ConfigError
from protocols.icd import t_byte
from protocols.link.clock import DEFAULT_SPIN_S as SPIN_S
from protocols.uart import LineReader

from . import fast, symbols
from . import regs as C
from .chip import fresh_cache, new_chip, warm_up
from .cpu import CpuFault
from .ihex import Image
from .trace import Source as TraceSource
from .trace import Trace

Output = tuple[bytes, float]
RUN_AHEAD_S = 0.0002
AWAKE_AHEAD_S = 0.002  # how far an awake firmware may run ahead to its next byte or sleep
#: the chip's wake-up while it sends is this much after the WirePort's, to write the byte
#: on the line: the same loop wake-up, the write first (asyncio runs its due timers in
#: the order of their times; the chip first delayed each write by its run, 30-40 us)
AFTER_WRITE_S = 1e-6
KEEP_UP_S = 0.005  # a chip with timer interrupts runs at least this often (no backlog)
#: between bytes from the line the world drives the pins at least this often: the
#: sensors' pulses of each stretch spread over the next one, up to this late, none lost
#: and every count exact at each byte (where a firmware latches them); each look is a
#: simulator segment, about 0.1 ms of the rig's wake-up (at every wake-up, a byte sent
#: 1 ms apart, they were a tenth of the rig's CPU)
WORLD_EVERY_S = 0.010
UART_TOLERANCE = 0.02  # not ICD: two UARTs' rates apart by more than 2 % garble their bytes


PROBE_S = 0.05
#: what the rig says when it runs firmware (docs/firmware.md has the figures)
SPEED_NOTE = ("--firmware: the rig takes a fifth to a quarter of a core while the robot "
              "drives (docs/firmware.md)")


def probe(image: Image, name: str) -> None:
    """Run a fresh chip on ``image`` for ``PROBE_S`` with nothing on its pins: an image
    that faults at once (a jump off its code, an illegal opcode) is a ConfigError, said
    in one line before anything starts."""
    if fast.COMPILED:
        if fresh_cache():  # a fresh clone, or a change to the chip's sources
            print("hil: compiling the 8051 core and chip for this machine (once: about "
                  "20 s on a 2-core host)", file=sys.stderr, flush=True)
        warm_up()  # numba's cache loaded (or compiled) now, not at the first byte
    chip = new_chip(bytes(image.code), limit=image.end)
    try:
        chip.run_until(int(PROBE_S * C.CLOCK_HZ))
    except CpuFault as e:
        sym, _ = symbols.for_image(Path(image.source), bytes(image.code[:image.end]))
        w = sym.where(e.pc) if sym is not None else ""
        raise ConfigError(f"{name} firmware {image.source}: {e}{f' ({w})' if w else ''} "
                          f"({chip.cpu.cycles / C.CLOCK_HZ * 1e3:.3f} ms after reset)") from None


def images(spec: object) -> dict[str, Image]:
    """``firmware=`` as a Python caller gives it: ``"board1"``, ``"board2"``, ``"all"`` or
    True (both shipped images), a list of those, or ``{board: FILE.ihx or Image}``;
    each image probed (``probe``).  ConfigError for anything else."""
    from .build import BOARDS, image_path
    from .ihex import load
    names = {"board1": "board I", "board2": "board II"}
    if spec is True or spec == "all":
        spec = list(BOARDS)
    if isinstance(spec, str):
        spec = [spec]
    if isinstance(spec, (list, tuple)):
        spec = {b: None for b in spec}
    if not isinstance(spec, dict):
        raise ConfigError(f"firmware={spec!r}: give 'board1', 'board2', 'all', a list of "
                          "them or {board: FILE.ihx}")
    out: dict[str, Image] = {}
    for board, given in spec.items():
        if board not in BOARDS:
            raise ConfigError(f"firmware: no board {board!r}: board1 or board2")
        out[board] = given if isinstance(given, Image) else load(given or image_path(board))
        probe(out[board], names[board])
    return out


class FirmwareCore:
    """What both boards share: the chip, its clock against the loop's, its bytes."""

    def __init__(self, name: str, image: Image, t0: float, baud: int,
                 log: Callable[[str], None] | None = None, trace: Trace | None = None
                 ) -> None:
        self.name = name
        self.image_path = Path(image.source)
        self.chip = new_chip(bytes(image.code), limit=image.end, trace=trace)
        #: called once the firmware has faulted (the rig saves the trace then)
        self.on_fault: Callable[[], None] | None = None
        self.symbols, why = symbols.for_image(self.image_path, bytes(image.code[:image.end]))
        self.log = log or (lambda line: None)
        if why:
            self.log(f"{name} firmware: {why}")
        self.t0 = t0
        self.baud = baud
        self.fault: CpuFault | None = None
        self._sent = 0
        self._baud_said = False
        self._batches = 0  # batches of bytes sent (_check_baud)
        self._t_byte = t_byte(baud)  # the line's byte time
        #: what a receiver at the line's rate reads, once the firmware's UART runs at
        #: another rate (``_as_the_line_reads``)
        self._line: LineReader | None = None
        self.framing_errors = 0  # on the line, as a receiver at its rate reads the firmware
        self._rx_line: LineReader | None = None  # the line, as the firmware's UART reads it
        self.tx_bytes = 0  # bytes the firmware's UART sent, at its own rate
        self.last_tx: float | None = None  # the start of the last one
        self.rx_bytes = 0  # bytes from the line handed to it
        self._late_said = False
        self.world_t = t0  # the latest time the world was asked about
        self._counts = [0, 0]  # counts the pulses have delivered, per axis
        self._b = [1, 1]  # the B pins' levels

    def clock(self, t: float) -> int:
        return int(round((t - self.t0) * C.CLOCK_HZ))

    def time(self, clock: int) -> float:
        return self.t0 + clock / C.CLOCK_HZ

    def acts_on(self, b: int) -> bool:
        return True  # every byte reaches the chip at its own time

    def quiet(self, data: bytes) -> int:
        return 0

    def world_until(self, t: float) -> None:
        """Drive the pins from the world up to time ``t`` (the board's own)."""
        self.world_t = max(self.world_t, t)

    def stretch(self, t: float) -> tuple[int, int]:
        """The clocks from the last time the world was asked to ``t``."""
        start = max(self.chip.cpu.cycles, self.clock(self.world_t))
        return start, max(start + 1, self.clock(t))

    def pulses(self, start: int, end: int, axes: tuple[tuple[int, int, int], ...]) -> None:
        """Lead/lag pulses for each (count now, A pin, B pin) of P3, spread evenly over
        [start, end]: A falls once per count, B is high for a count up."""
        chip = self.chip
        span = end - start
        for axis, (target, a_bit, b_bit) in enumerate(axes):
            delta = int(target) - self._counts[axis]
            if not delta:
                continue
            n = abs(delta)
            b = 1 if delta > 0 else 0
            if b != self._b[axis]:
                chip.set_pin(start, C.P3, b_bit, b)
                self._b[axis] = b
            chip.pulses(start, span, n, C.P3, a_bit)
            self._counts[axis] = int(target)

    def _run(self, target: int) -> bool:
        """Run the chip to clock ``target``; False once the firmware has faulted."""
        if self.fault is not None:
            return False
        try:
            self.chip.run_until(target)
        except CpuFault as e:
            self._stopped(e)
            return False
        return True

    def status(self, now: float) -> str:
        """What the firmware last did, in one line: for a master that got no reply."""
        chip = self.chip
        t = self.time(chip.cpu.cycles)
        if self.fault is not None:
            state = f"stopped at {t - self.t0:.3f} s: {self.fault}{self.where(self.fault.pc)}"
        elif chip.idle:
            state = f"asleep in idle mode at {t - self.t0:.3f} s"
        else:
            pc = chip.cpu.pc
            state = f"running at {t - self.t0:.3f} s (PC 0x{pc:04X}){self.where(pc)}"
        rate = chip.baud
        uart = ("its UART never set up" if rate is None
                else f"its UART at {rate:.0f} baud (the line {self.baud})")
        sent = ("nothing sent" if not self.tx_bytes else
                f"{self.tx_bytes} bytes sent, the last at {self.last_tx - self.t0:.3f} s"
                if self.last_tx is not None else f"{self.tx_bytes} bytes sent")
        errors = ""
        if self._rx_line is not None:
            errors += f"; its UART dropped {self._rx_line.errors} of the line's frames (framing)"
        if self._line is not None and self.tx_bytes:
            errors += (f"; a {self.baud}-baud receiver dropped {self.framing_errors} of its "
                       "frames (framing)")
        return (f"{self.name} firmware at the end ({now - self.t0:.3f} s after the rig "
                f"started): {state}; {uart}; {self.rx_bytes} bytes received, {sent}{errors}; "
                f"its stack up to SP 0x{chip.cpu.stack_high_water:02X}")

    def enable_coverage(self) -> None:
        """Count every instruction and branch the firmware runs from now on."""
        self.chip.cpu.enable_coverage()

    def write_coverage(self, folder: Path) -> str:
        """This run's coverage added to ``folder/board1.info`` (or board2): lcov's
        tracefile (``coverage``); the line that says what it holds, or why nothing."""
        from . import coverage

        cpu = self.chip.cpu
        if cpu.hits is None or cpu.taken is None:
            return ""
        if self.symbols is None or not self.symbols.spans:
            return (f"{self.name} firmware: no coverage written: {self.image_path.name} has "
                    f"no symbol table with its C lines (python -m firmware_emu.mcs51.symbols "
                    f"BUILD_DIR {self.image_path.name}; docs/firmware.md)")
        key = "board1" if self.name == "board I" else "board2"
        path = folder / f"{key}.info"
        summary, note = coverage.write(path, key, self.image_path, self.symbols, cpu.hits,
                                       cpu.taken)
        return f"{self.name} firmware coverage: {summary} ({path}{'; ' + note if note else ''})"

    # -- what a test asks of the firmware (``tools.harness.masterproc.FirmwareView``) ---
    def _symbols_or_say(self, what: str) -> symbols.Symbols:
        if self.symbols is None:
            raise ConfigError(f"{self.name} firmware {self.image_path.name}: no symbol table "
                              f"to find {what} in (python -m firmware_emu.mcs51.symbols "
                              f"BUILD_DIR {self.image_path.name})")
        return self.symbols

    def read(self, name: str) -> int:
        """A C global by name, now: its bytes little-endian as SDCC lays them out (a
        ``__bit`` is 0 or 1)."""
        sym = self._symbols_or_say(f"the global {name!r}")
        if name not in sym.variables:
            import difflib
            near = difflib.get_close_matches(name, list(sym.variables), 3)
            raise ConfigError(f"{self.name} firmware has no global {name!r}"
                              + (f" (did you mean {', '.join(near)}?)" if near else ""))
        space, addr, size = sym.variables[name]
        cpu = self.chip.cpu
        if space == "bit":
            return 1 if cpu.iram[0x20 + (addr >> 3)] & (1 << (addr & 7)) else 0
        mem = cpu.xram if space in ("xdata", "pdata") else cpu.iram
        return int.from_bytes(bytes(mem[addr:addr + size]), "little")

    @property
    def stack_high_water(self) -> int:
        """The highest SP since the chip's power-on (``Cpu.stack_high_water``)."""
        return self.chip.cpu.stack_high_water

    def address(self, where: str | tuple[str, int]) -> int:
        """The first instruction of a C function (``"command"``) or line (``("main.c",
        164)``, or ``"main.c:164"``)."""
        sym = self._symbols_or_say(f"{where!r}")
        if isinstance(where, str) and ":" in where:
            f, _, n = where.rpartition(":")
            where = (f, int(n)) if n.isdigit() else where
        if isinstance(where, tuple):
            at = sym.address_of(where)
            if at is None:
                raise ConfigError(f"{self.name} firmware: {where[0]}:{where[1]} made no code")
            return at
        at = next((a for a, n in sym.functions if n == where), None)
        if at is None:
            raise ConfigError(f"{self.name} firmware has no function {where!r} (it has "
                              f"{', '.join(n for _, n in sym.functions)})")
        return at

    def times_reached(self, at: int) -> int:
        """How often the instruction at ``at`` has run (coverage's count; coverage on)."""
        hits = self.chip.cpu.hits
        if hits is None:
            self.enable_coverage()
            return 0
        return int(hits[at])

    def trace_tail(self, n: int) -> list[str]:
        """The last ``n`` events of this board's trace as the trace file has them (empty
        where it is not traced)."""
        src = self.trace_source()
        if src is None:
            return []
        from .trace import rows
        return rows(src)[-n:]

    def where(self, pc: int) -> str:
        """`` (main.c:58, in int0_isr)`` for a PC, where the image's symbols say."""
        w = self.symbols.where(pc) if self.symbols is not None else ""
        return f" ({w})" if w else ""

    def _stopped(self, e: CpuFault) -> None:
        self.fault = e
        self.log(f"{self.name} firmware stopped: {e}{self.where(e.pc)}")
        if self.on_fault is not None:
            self.on_fault()

    def trace_source(self) -> TraceSource | None:
        """This board's trace for ``trace.write``, None where it is not traced."""
        tr = self.chip.trace
        if tr is None:
            return None
        key = "board1" if self.name == "board I" else "board2"
        digest = self.symbols.image_sha256[:12] if self.symbols is not None else "no symbols"
        return TraceSource(key, f"{self.name} firmware {self.image_path.name} ({digest})", tr,
                           self.symbols.where if self.symbols is not None else None,
                           bytes(self.chip.cpu.code))

    def advance(self, t: float) -> list[Output]:
        """Run to ``t`` plus the run-ahead; a firmware still awake then (its main loop at
        work, not yet asleep in idle mode) runs on until it sleeps or sends a byte, up to
        ``AWAKE_AHEAD_S``: what it computes does not depend on inputs to come.  The world
        is asked about ``t`` where it was last asked ``WORLD_EVERY_S`` ago or more (and at
        every byte from the line, ``receive``)."""
        if t - self.world_t >= WORLD_EVERY_S:
            self.world_until(t)
        self._rx_read(t)
        if not self._run(self.clock(t + RUN_AHEAD_S)):
            return []
        if self.chip.awake() and len(self.chip.sent) == self._sent:
            try:
                self.chip.run_awake(self.clock(t + AWAKE_AHEAD_S))
            except CpuFault as e:
                self._stopped(e)
                return []
        return self._outputs(t)

    def receive(self, data: bytes, times: list[float]) -> list[Output]:
        """Each byte at its stop bit (an event on the chip's queue, taken at its clock:
        never early, late only where the chip is already ahead, by at most
        ``RUN_AHEAD_S``), then the chip on ahead."""
        self.rx_bytes += len(data)  # on its RXD pin, taken or not
        if not times or self.fault is not None:
            return []
        self.world_until(times[-1])
        if self._mismatched():  # the line's frames as the firmware's UART samples them
            self._say_baud()
            if self._rx_line is None:
                self._rx_line = LineReader(Fraction(self.chip.bit_clocks or 1))
            for b, t in zip(data, times, strict=True):
                self._rx_line.add(self.clock(t) - 10 * C.CLOCK_HZ // self.baud, b,
                                  Fraction(C.CLOCK_HZ, self.baud))
            self._rx_read(times[-1])
        else:
            for b, t in zip(data, times, strict=True):
                self.chip.receive(b, self.clock(t))
        return self.advance(times[-1])

    def _rx_read(self, t: float) -> None:
        """The bytes the firmware's UART completes from the line as known up to ``t``,
        each at its stop-bit sample."""
        rx = self._rx_line
        if rx is None:
            return
        stop = Fraction(19, 2) * rx.rx_bit
        for b, e in rx.read(self.clock(t)):
            self.chip.receive(b, int(e + stop))

    def next_deadline(self) -> float | None:
        """When the chip must run again for the wire: where the byte it is sending leaves
        the line (the WirePort writes a byte at its stop bit, waking ``SPIN_S`` before;
        the chip runs just after that write, in the same loop wake-up, and the byte its
        transmit interrupt writes next is known a byte time before its own write), or
        1 ms on while it is awake.  Timer interrupts that only drive pins (a PWM) run
        when the chip next runs, at the latest every ``KEEP_UP_S``: the runner does not
        wake for each of them, and no backlog builds up for the next request."""
        if self.fault is not None:
            return None
        chip = self.chip
        own = C.NEVER
        if chip.awake():
            own = chip.cpu.cycles + C.CLOCK_HZ // 1000
        elif chip.next_event() < C.NEVER:  # timer interrupts to come: keep up, every 5 ms
            own = chip.cpu.cycles + int(KEEP_UP_S * C.CLOCK_HZ)
        # a clock past the event: the float round trip must not land a clock short of it
        dl = None if own >= C.NEVER else self.time(own + 2) - RUN_AHEAD_S
        done = chip.tx_done()
        if done < C.NEVER:
            tx = self.time(done) - SPIN_S + AFTER_WRITE_S
            dl = tx if dl is None or tx < dl else dl
        return dl

    def handle_timer(self, now: float) -> list[Output]:
        return self.advance(now)

    def _outputs(self, now: float) -> list[Output]:
        chip = self.chip
        for port in (C.P1, C.P2, C.P3):  # nobody reads them: not kept over a long run
            del chip.port_log[port][:]
        sent = chip.sent
        if len(sent) == self._sent and self._line is None:  # the common case: nothing new
            return []
        new = sent[self._sent:]
        del sent[:]
        self._sent = 0
        if new:
            self.tx_bytes += len(new)
            self.last_tx = self.time(new[-1][1])
            self._check_baud()
        if self._line is not None or (new and self._mismatched()):
            return self._as_the_line_reads(new)
        if not new:
            return []
        out = [(bytes([b]), self.time(at)) for b, at in new]
        if out[0][1] + self._t_byte - SPIN_S < now:  # its write was due before it was known
            self._late(out[0][1], now)
        return out

    def _late(self, start: float, now: float) -> None:
        """A byte known only after its write was due (the WirePort sends it at once, late):
        said once."""
        if not self._late_said:
            self._late_said = True
            self.log(f"{self.name} firmware: a byte that started at {start:.6f} s was known "
                     f"only at {now:.6f} s: sent late")

    def _mismatched(self) -> bool:
        rate = self.chip.baud
        return rate is not None and abs(rate - self.baud) / self.baud > UART_TOLERANCE

    def _check_baud(self) -> None:
        """Whether the firmware's UART runs at the line's rate: at its first bytes, then
        at every 32nd batch it sends (a firmware may set its rate up again)."""
        self._batches += 1
        if self._baud_said or self._batches % 32 != 1 or not self._mismatched():
            return
        self._say_baud()

    def _say_baud(self) -> None:
        if self._baud_said:
            return
        self._baud_said = True
        self.log(f"{self.name} firmware's UART runs at {self.chip.baud:.0f} baud; the line is "
                 f"{self.baud}: each UART reads what it samples of the other's frames "
                 "(framing errors, other bytes)")

    def _as_the_line_reads(self, new: list[tuple[int, int]]) -> list[Output]:
        """The firmware's frames at its own bit time, as a receiver at the line's rate
        samples them (``uart.LineReader``): the bytes it completes, at their start bits'
        edges; the framing errors counted."""
        if self._line is None:
            self._line = LineReader(Fraction(C.CLOCK_HZ, self.baud))
        bit = self.chip.bit_clocks
        for b, at in new:
            self._line.add(at, b, Fraction(bit if bit else C.CLOCK_HZ // self.baud))
        got = self._line.read(self.chip.cpu.cycles)
        self.framing_errors = self._line.errors
        return [(bytes([b]), self.time(int(e))) for b, e in got]


class FirmwareBoard2(FirmwareCore):
    """Board II: compass and position sensor (ICD section 3) on the firmware's pins."""

    def __init__(self, image: Image, sensors: SensorBackend, t0: float, baud: int,
                 log: Callable[[str], None] | None = None, trace: Trace | None = None
                 ) -> None:
        super().__init__("board II", image, t0, baud, log, trace)
        self.sensors = sensors
        self._lost: bool | None = None  # what P2.1 was last driven to (none yet: pins high)
        self.chip.cpu.on_read(C.P1, self._compass_port)

    def _compass_port(self) -> int:
        cpu = self.chip.cpu
        t = min(self.time(cpu.cycles), self.world_t)
        hdg, bad = self.sensors.compass(t)
        if cpu.sfr[C.P2 - 0x80] & 0x01:
            return (0x80 if bad else 0) | (hdg >> 8 & 0x0F)
        return hdg & 0xFF

    def world_until(self, t: float) -> None:
        if t <= self.world_t:
            return
        start, end = self.stretch(t)
        x, y, lost = self.sensors.position_counts(t)
        if bool(lost) is not self._lost:  # POS_LOST: an event where it changes
            self._lost = bool(lost)
            self.chip.set_pin(start, C.P2, 1, 1 if lost else 0)
        self.pulses(start, end, ((x, 2, 4), (y, 3, 5)))
        self.world_t = t


class FirmwareBoard1(FirmwareCore):
    """Board I: PWM and encoders (ICD section 2) on the firmware's pins.

    The bridges follow P0 (P0.0 PWM1, P0.1 PWM2, P0.2 DIR1, P0.3 DIR2; P0.4 BRAKE, ours):
    each channel's duty is its pin's share of high time over the last whole PWM period
    (between two rising edges a period apart), read one and a half periods after each
    command and every 5 ms while a motor is driven (at the first wake-up from then, at
    most ``CHECK_SLACK_S`` later), and handed to the world at the present.  The
    encoders' lead/lag pulses: A on INT0 (ENC1) and INT1 (ENC2), B on P3.4 and P3.5
    (high at A's falling edge: +1); ENC1 counts the left wheel mirrored (ICD 2).
    """

    CHECK_S = 0.005
    #: a check is made at the first wake-up from its time on (a byte to send, a request),
    #: or at most this much later by a wake-up of its own
    CHECK_SLACK_S = 0.001

    def __init__(self, image: Image, drive: DriveBackend, t0: float, baud: int,
                 log: Callable[[str], None] | None = None, trace: Trace | None = None
                 ) -> None:
        super().__init__("board I", image, t0, baud, log, trace)
        self.drive = drive
        self._applied = (0, 0, 0, 0, 0)  # dir1 dir2 brake pwm1 pwm2
        self._checks: list[float] = []
        self._p0 = 0xFF
        self._edges: list[list[tuple[int, int]]] = [[], []]  # per channel: (clock, level)
        self._rise: list[int] = []  # the last rising edges, both channels', in time order
        self._per = C.CLOCK_HZ // 1000  # the PWM period (_measured_period), at each fold
        #: the master's bytes as ICD 2 frames them: which byte completes a command (the
        #: chip runs at that one's time; those before it go onto its queue early)
        self._hint = command_deframer()
        self._per_byte = False  # every byte at its own time (the firmware answered early)
        self._held_since = 0.0  # the time of the first byte the framing hint holds

    def world_until(self, t: float) -> None:
        if t <= self.world_t:
            return
        start, end = self.stretch(t)
        left, right = self.drive.wheel_counts(t)
        self.pulses(start, end, ((-left, 2, 4), (right, 3, 5)))
        self.world_t = t

    # -- bytes from the line: one wake-up a command, where its framing allows -------------
    def acts_on(self, b: int) -> bool:
        return self._per_byte or self._hint.completes(b)

    def quiet(self, data: bytes) -> int:
        return 0 if self._per_byte else self._hint.quiet(data)

    def receive(self, data: bytes, times: list[float]) -> list[Output]:
        """A byte that only extends a command (ICD 2's framing: ``acts_on``, ``quiet``)
        comes before its time and goes onto the chip's queue at its own clock; the chip
        runs through it with the byte that completes the command, at that one's time.  A
        firmware that answers such a byte (its reply late) is woken at every byte from
        then on."""
        if self._per_byte or self.fault is not None or self._mismatched():
            out = super().receive(data, times)  # at another rate: as its UART samples them
        else:
            hint = self._hint
            k = 0
            while k < len(data) and not hint.completes(data[k]):
                if not hint.holding:
                    self._held_since = times[k]
                hint.feed_byte(data[k], times[k])
                self.chip.receive(data[k], self.clock(times[k]))
                k += 1
            self.rx_bytes += k
            out = []
            if k < len(data):
                for b, t in zip(data[k:], times[k:], strict=True):
                    hint.feed_byte(b, t)
                out = super().receive(data[k:], times[k:])
                if out and out[0][1] < times[-1]:  # it answered a byte before the last
                    self._mid_frame()
            elif k:
                return []
        if times:
            self._checks.append(times[-1] + 1.5 * self._period_s())
        return out

    def _late(self, start: float, now: float) -> None:
        super()._late(start, now)
        # it answered bytes queued ahead of their time: a byte that started once one was
        # held (one that started before is a reply the host was late with, a stall)
        if self._hint.holding and start >= self._held_since:
            self._mid_frame()

    def _mid_frame(self) -> None:
        if not self._per_byte:
            self._per_byte = True
            self.log("board I firmware answered before a command's last byte: woken at "
                     "every byte from now on")

    def next_deadline(self) -> float | None:
        if self.fault is not None:
            return None
        checks = self._checks
        if any(self._applied[3:]) and not checks:
            checks.append(self.time(self.chip.cpu.cycles) + self.CHECK_S)
        checks.sort()
        d = super().next_deadline()
        if checks and (d is None or checks[0] + self.CHECK_SLACK_S < d):
            return checks[0] + self.CHECK_SLACK_S
        return d

    def advance(self, t: float) -> list[Output]:
        out = super().advance(t)
        checks = self._checks
        if checks and min(checks) <= t:
            if self.fault is None:
                self._bridges(t)  # at the checks only: not at every byte and wake-up
            self._checks = [c for c in checks if c > t]
        return out

    def _fold(self) -> None:
        log = self.chip.port_log[C.P0]
        rise = self._rise
        for at, v in log:
            for ch, bit in ((0, 0x01), (1, 0x02)):
                level = 1 if v & bit else 0
                e = self._edges[ch]
                if not e or e[-1][1] != level:
                    e.append((at, level))
                    if level:
                        rise.append(at)
            self._p0 = v
        del log[:]  # folded: the port's log does not grow over a run
        del rise[:-16]
        self._per = self._measured_period()
        # the edges of the last 8 periods kept (at most 50 ms), enough for any window
        horizon = self.chip.cpu.cycles - min(C.CLOCK_HZ // 20, 8 * self._per)
        for e in self._edges:
            drop = 0
            while len(e) - drop > 4 and e[drop + 1][0] < horizon:
                drop += 1
            del e[:drop]

    def _rises(self) -> list[int]:
        return self._rise

    def _measured_period(self) -> int:
        """The PWM period in clocks: the shortest recent interval between rising edges of
        either channel (a channel at 0 or 255 has none; a stop makes a long one), 1 ms
        until there are two."""
        rises = self._rises()[-8:]
        gaps = [b - a for a, b in zip(rises, rises[1:], strict=False) if b - a > 100]
        return min(gaps) if gaps else C.CLOCK_HZ // 1000

    def _period_s(self) -> float:
        return self._per / C.CLOCK_HZ

    def _duty(self, ch: int, lo: int, hi: int) -> int:
        """The channel's share of high time over [lo, hi], 0-255."""
        e = self._edges[ch]
        level = 1  # P0 after reset: every pin high
        for at, lv in e:
            if at > lo:
                break
            level = lv
        high, prev = 0, lo
        for at, lv in e:
            if at <= lo:
                continue
            if at >= hi:
                break
            if level:
                high += at - prev
            prev, level = at, lv
        if level:
            high += hi - prev
        return max(0, min(255, round(255 * high / max(1, hi - lo))))

    def _window(self, now: int) -> tuple[int, int]:
        """The last whole PWM period: between two period starts (rising edges, both
        channels' taken together) a period apart (a command starts a period early: the one
        it cut short is not whole), if that is recent; else the last period's length up to
        now (no channel rises: each at 0 or 255)."""
        period = self._per
        starts: list[int] = []
        for r in self._rises():
            if r <= now and (not starts or r - starts[-1] > 100):
                starts.append(r)
        whole = [(a, b) for a, b in zip(starts, starts[1:], strict=False)
                 if period * 9 // 10 <= b - a < period * 3 // 2]
        if whole and now - whole[-1][1] < 2 * period:
            return whole[-1]
        return now - period, now

    def _bridges(self, t: float) -> None:
        self._fold()
        now = self.chip.cpu.cycles
        p0 = self._p0
        brake = 1 if p0 & 0x10 else 0
        lo, hi = self._window(now)
        state = (1 if p0 & 0x04 else 0, 1 if p0 & 0x08 else 0, brake,
                 0 if brake else self._duty(0, lo, hi), 0 if brake else self._duty(1, lo, hi))
        if state != self._applied:
            self._applied = state
            self.drive.set_bridges(max(t, self.world_t), *state)

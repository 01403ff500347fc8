"""``hil master`` broken on purpose, one defect at a time: the negative controls of the
master conformance suite (tests/test_conform_master.py).

    python tests/broken_master.py DEFECT [hil master's arguments]

Each defect is a small patch of our own master, so that everything else about it is a
master that passes; ``EXPECTED`` says which clauses each one must fail, and only those.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from master import program  # noqa: E402
from protocols import board1  # noqa: E402

#: defect -> the clauses it must fail (and it must pass every other one)
EXPECTED = {
    "sequential": {"ICD4.period", "ICD4.concurrency"},
    "no-stop-on-exit": {"ICD4.shutdown-sigint", "ICD4.shutdown-sigterm", "ICD4.board-dies"},
    "seq-skip": {"ICD2.seq"},
    "stale-while-com2-down": {"ICD4.link-down-com2"},
    "ignore-wdt": {"ICD2.wdt"},
}


def sequential() -> None:
    """COM1's exchange, then COM2's: 23.7 ms of wire a cycle."""
    init = program.Master.__init__

    def patched(self, cfg, *a, **kw):  # noqa: ANN001, ANN002, ANN003
        cfg.sequential = True
        init(self, cfg, *a, **kw)
    program.Master.__init__ = patched  # type: ignore[method-assign]


def no_stop_on_exit() -> None:
    async def send_stop(self) -> None:  # noqa: ANN001
        return None
    program.Master.send_stop = send_stop  # type: ignore[method-assign]


def seq_skip() -> None:
    """The final stop frame skips a SEQ value (what ``hil master`` once did)."""
    send_stop = program.Master.send_stop

    async def patched(self) -> None:  # noqa: ANN001
        self._seq = (self._seq + 1) & 0x0F
        await send_stop(self)
    program.Master.send_stop = patched  # type: ignore[method-assign]


def stale_while_com2_down() -> None:
    """While only COM2 is down, it drives on its stale estimate instead of stopping."""
    control = program.Master._control

    def patched(self, c):  # noqa: ANN001, ANN202
        down = self._down_since
        if set(down) == {self.b2.name}:
            self._down_since = {}
            try:
                return control(self, c)
            finally:
                self._down_since = down
        return control(self, c)
    program.Master._control = patched  # type: ignore[method-assign]


def ignore_wdt() -> None:
    control = program.Master._control

    def patched(self, c):  # noqa: ANN001, ANN202
        if c.r1 is not None and c.r1.wdt:
            c.r1 = board1.Reply(c.r1.seq, 0, c.r1.cerr, c.r1.enc1, c.r1.enc2)
        return control(self, c)
    program.Master._control = patched  # type: ignore[method-assign]


DEFECTS = {"sequential": sequential, "no-stop-on-exit": no_stop_on_exit,
           "seq-skip": seq_skip, "stale-while-com2-down": stale_while_com2_down,
           "ignore-wdt": ignore_wdt}


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in DEFECTS:
        print(f"usage: broken_master.py {{{','.join(DEFECTS)}}} [hil master arguments]",
              file=sys.stderr)
        return 2
    DEFECTS[sys.argv[1]]()
    from tools.cli import main as hil
    return hil(["master", *sys.argv[2:]])


if __name__ == "__main__":
    sys.exit(main())

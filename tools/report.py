"""Small helpers for readable tables and JSON output."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any

from protocols.numeric import quantile  # noqa: F401 - the commands' tables report them


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], file: Any = None) -> None:
    file = file or sys.stdout
    cells = [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)), file=file)
    print("  ".join("-" * w for w in widths), file=file)
    for r in cells:
        print("  ".join(c.rjust(w) if _num(c) else c.ljust(w)
                        for c, w in zip(r, widths, strict=True)), file=file)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def _num(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def emit_json(obj: dict[str, Any]) -> None:
    print(json.dumps(obj, sort_keys=True))


class LiveLine:
    """One status line on stderr, rewritten in place every ``interval`` seconds, only on a
    terminal (elsewhere it draws nothing).  ``say`` prints a message above it.  Runs as a
    task of its own at a low rate (2 Hz): a few microseconds of formatting, never inside
    a control cycle."""

    def __init__(self, prefix: str, text: Any, interval: float = 0.5,
                 enabled: bool | None = None, stream: Any = None) -> None:
        self.prefix, self.text, self.interval = prefix, text, interval
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._drawn = False

    def say(self, msg: str) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[K")
        self.stream.write(f"{self.prefix}: {msg}\n")
        if self._drawn:
            self._draw()
        self.stream.flush()

    def _draw(self) -> None:
        try:
            line = self.text()
        except Exception as e:  # noqa: BLE001 - a status line never ends a run
            line = f"(status unavailable: {e})"
        self.stream.write(f"\r\x1b[K{self.prefix}: {line}")
        self._drawn = True

    async def run(self) -> None:
        import asyncio
        if not self.enabled:
            return
        try:
            while True:
                await asyncio.sleep(self.interval)
                self._draw()
                self.stream.flush()
        finally:
            self.clear()

    async def watch(self, master: Any) -> None:
        """Show ``master``'s live status (``run_master``'s ``watch``)."""
        self.text = lambda: master_status_text(master)
        await self.run()

    def clear(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False


def master_status_text(m: Any) -> str:
    """The live line of a master (``Master.status()``): elapsed time, distance to the goal,
    per port the exchange p50 of its last 50 exchanges, timeouts, checksum errors and
    whether the link is down."""
    st = m.status()
    parts = [f"{st.elapsed_s:5.1f} s"]
    parts.append("goal -" if st.goal_distance_m is None else f"goal {st.goal_distance_m:.2f} m")
    for p in st.ports:
        ex = "-" if p.exchange_ms_p50 is None else f"{p.exchange_ms_p50:.1f} ms"
        parts.append(f"{p.name} {ex} {p.timeouts} to {p.checksum_errors} cs"
                     + (" DOWN" if p.down else ""))
    parts.append("links " + ("DOWN" if any(p.down for p in st.ports) else "up"))
    return " | ".join(parts)

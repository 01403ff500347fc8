"""Each speed trick's gain, with it switched off: virtual-time speed-up and compute p99.

The default scenario's closed loop in virtual time (``run_virtual``), the trick on and
off alternately in this one process (the shared host's speed drifts by several percent
within minutes: interleaving keeps that out of the comparison), medians of ``--reps``
runs of each.  docs/architecture.md, "Speed tricks", has the figures and what each
trick costs in reading.  A trick is switched off by patching the one place that turns
it on, for the run only.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import heapq
import selectors
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

from protocols.numeric import quantile
from tools.bench import emit_bench
from tools.report import table


class _PlainVirtualLoop(asyncio.SelectorEventLoop):
    """The virtual loop without its own timer heap: asyncio's ``call_at``, heap of handles
    and ``_run_once``; only the clock is virtual (it jumps to the earliest timer when
    nothing is ready)."""

    virtual = True

    def __init__(self, start: float = 0.0) -> None:
        super().__init__(selectors.SelectSelector())
        self._vt = float(start)
        self._clock_resolution = 1e-12

    def time(self) -> float:
        return self._vt

    def _run_once(self) -> None:
        sch = self._scheduled  # type: ignore[attr-defined]
        while sch and sch[0]._cancelled:
            self._timer_cancelled_count -= 1  # type: ignore[attr-defined]
            heapq.heappop(sch)._scheduled = False
        if (not self._ready and not self._stopping  # type: ignore[attr-defined]
                and sch and sch[0]._when > self._vt):
            self._vt = sch[0]._when
        super()._run_once()  # type: ignore[misc]


@contextlib.contextmanager
def _patched(obj: Any, attr: str, value: Any) -> Iterator[None]:
    old = getattr(obj, attr)
    setattr(obj, attr, value)
    try:
        yield
    finally:
        setattr(obj, attr, old)


@contextlib.contextmanager
def _no_struct_plans() -> Iterator[None]:
    from protocols import board1, board2
    codecs = [board1.COMMAND, board1.REPLY, *board2.CODECS.values()]
    saved = [c.fast for c in codecs]
    for c in codecs:
        c.fast = None
    try:
        yield
    finally:
        for c, f in zip(codecs, saved, strict=True):
            c.fast = f


def _off(trick: str) -> contextlib.AbstractContextManager[None]:
    from protocols.link import clock
    if trick == "struct-plans":
        return _no_struct_plans()
    if trick == "virtual-heap":
        plain = clock.new_loop

        def new_loop(virtual: bool = False, start: float = 0.0) -> asyncio.AbstractEventLoop:
            return _PlainVirtualLoop(start) if virtual else plain(virtual, start)
        return _patched(clock, "new_loop", new_loop)
    if trick == "fast-timer":
        return _patched(clock, "_Timer", None)
    if trick == "ekf-jit":
        import master.estimation as est
        import master.kernels as k
        return _patched(est, "kernels", lambda: (k.motion, k.joseph_identity))
    if trick == "scalar-engine":
        import firmware_emu.rig as rig
        from sim import Simulator as sim_cls  # the class the rig's name "Simulator" holds

        def numpy_engine(sc: Any, seed: int | None = None, engine: str = "scalar") -> Any:
            return sim_cls(sc, seed=seed, engine="numpy")
        return _patched(rig, "Simulator", numpy_engine)
    raise KeyError(trick)


TRICKS = ("struct-plans", "virtual-heap", "fast-timer", "ekf-jit", "scalar-engine")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from tools.args import positive_int
    p.add_argument("tricks", nargs="*", metavar="TRICK",
                   help=f"which ({', '.join(TRICKS)}; default all)")
    p.add_argument("--reps", type=positive_int, default=7, help="runs of each (default 7)")
    p.add_argument("--scenario", default="default")


def measure(tricks: list[str], reps: int, scenario: str,
            progress: Callable[[str], None] = lambda _m: None) -> dict[str, dict[str, float]]:
    from sim import load_scenario
    from tools.harness.closedloop import run_virtual

    sc = load_scenario(scenario)

    def one() -> tuple[float, float]:
        w = time.perf_counter()
        r = run_virtual(sc)
        return r.result.time_s / (time.perf_counter() - w), quantile(r.result.compute_ms, 0.99)
    one()  # the first run of a process loads the kernels
    got: dict[str, dict[str, list[tuple[float, float]]]] = {
        t: {"on": [], "off": []} for t in tricks}
    for k in range(reps):
        progress(f"round {k + 1} of {reps}")
        for t in tricks:
            got[t]["on"].append(one())
            with _off(t):
                got[t]["off"].append(one())
    out = {}
    for t, d in got.items():
        on = statistics.median(x[0] for x in d["on"])
        off = statistics.median(x[0] for x in d["off"])
        out[t] = {"speedup_on": round(on, 1), "speedup_off": round(off, 1),
                  "gain_pct": round((on / off - 1) * 100, 1),
                  "compute_p99_ms_on": round(statistics.median(x[1] for x in d["on"]), 3),
                  "compute_p99_ms_off": round(statistics.median(x[1] for x in d["off"]), 3)}
    return out


def run(args: argparse.Namespace) -> int:
    import sys

    from protocols.errors import ConfigError
    tricks = list(args.tricks) or list(TRICKS)
    unknown = [t for t in tricks if t not in TRICKS]
    if unknown:
        raise ConfigError(f"unknown trick {unknown[0]!r}; known: {', '.join(TRICKS)}")
    res = measure(tricks, args.reps, args.scenario,
                  lambda m: print(f"hil bench tricks: {m}", file=sys.stderr, flush=True))
    if args.json:
        emit_bench(res)
        return 0
    table(["trick", "speed-up on", "off", "gain", "compute p99 on", "off"],
          [[t, f"{r['speedup_on']}x", f"{r['speedup_off']}x", f"{r['gain_pct']:+.1f} %",
            f"{r['compute_p99_ms_on']} ms", f"{r['compute_p99_ms_off']} ms"]
           for t, r in res.items()])
    return 0

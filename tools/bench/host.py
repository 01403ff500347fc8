"""The host beside every figure: what machine a bench ran on, and how fast it is.

``calibration_s`` is the time of one fixed pure-Python loop, ``s = 0; for i in
range(10_000_000): s += i``, the best of ``repeat`` runs.  Two machines' figures compare
through it: a host on which it takes 3.1 s runs the pure-Python parts of this project
about twice as slowly as one on which it takes 1.6 s.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from functools import cache
from typing import Any

CALIBRATION_LOOP = "s = 0; for i in range(10_000_000): s += i"


def calibration_loop_s(repeat: int = 2) -> float:
    """The loop as ``python3 -c`` runs it: at module level, its names globals (inside a
    function, as locals, it runs about 4x faster and would not compare); at normal
    priority, whatever the calling thread's (a bench at SCHED_FIFO measured 0.96 s on a
    host whose loop took 2.5 s beside busy loops: it preempted them)."""
    code = compile(CALIBRATION_LOOP.replace("; ", "\n").replace(": s", ":\n    s"),
                   "<calibration>", "exec")
    was = None
    if sched_fifo_now():
        was = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        best = float("inf")
        for _ in range(repeat):
            t = time.perf_counter()
            exec(code, {})  # noqa: S102 - our own constant
            best = min(best, time.perf_counter() - t)
    finally:
        if was is not None:
            os.sched_setscheduler(0, *was)
    return best


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def sched_fifo_now() -> bool:
    """Whether this thread runs at SCHED_FIFO (the benches ask for it where they time)."""
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


@cache
def _static() -> dict[str, Any]:
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 0
    return {"cpu": _cpu_model(), "cores": os.cpu_count() or 0, "cores_usable": usable,
            "python": platform.python_version(),
            "implementation": sys.implementation.name, "machine": platform.machine(),
            "calibration_loop": CALIBRATION_LOOP,
            "calibration_s": round(calibration_loop_s(), 3)}


def host_info(sched_fifo: bool | None = None) -> dict[str, Any]:
    """The ``host`` object of every ``hil bench ... --json``."""
    return {**_static(), "sched_fifo": sched_fifo_now() if sched_fifo is None else sched_fifo,
            "no_rt": bool(os.environ.get("HIL_NO_RT"))}


def host_line(h: dict[str, Any], fifo_benches: list[str] | None = None) -> str:
    """``fifo_benches``: the benches that ran at SCHED_FIFO (``hil bench all``)."""
    if fifo_benches is not None:
        rt = "SCHED_FIFO for " + ", ".join(fifo_benches) if fifo_benches else "no SCHED_FIFO"
    else:
        rt = "SCHED_FIFO" if h["sched_fifo"] else "no SCHED_FIFO"
    return (f"host: {h['cpu']}, {h['cores_usable']} of {h['cores']} cores, Python "
            f"{h['python']}, {rt}; calibration loop {h['calibration_s']:.2f} s "
            f"(`{h['calibration_loop']}`)")

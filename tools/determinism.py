"""The determinism contract's instruments: which numeric path this process takes, and a
closed loop's fingerprint on it.

docs/testing.md, "Determinism", states the contract; tests/test_determinism.py holds it.
A *numeric path* is what the host's CPU makes numpy, OpenBLAS and numba do with the same
code: numpy's vector kernels for ``exp`` or ``arctan2``, OpenBLAS's matrix kernels, the
instructions LLVM picks.  ``PATHS`` names environments that put one host on another
host's path: numpy's dispatch held to AVX2 (a host without AVX-512), OpenBLAS forced
to its Skylake-X kernels (an Intel AVX-512 server), numba compiling for either CPU.
:func:`probe` shows that a path was really taken: how many of 20,000 arguments numpy's
own ``exp`` gives other bits for than the C library, and OpenBLAS's core name.

``python -m tools.determinism [--path NAME] [--perturb-libm]`` prints the probe and the
fingerprints of two closed loops (the default scenario, and the same with line faults)
as one JSON object: a test compares them across processes.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: numpy's dispatch held to these where the CPU has them (the order is numpy's)
AVX2_AND_BELOW = ("SSE", "SSE2", "SSE3", "SSSE3", "SSE41", "POPCNT", "SSE42", "AVX", "F16C",
                  "FMA3", "AVX2")

ROOT = Path(__file__).resolve().parents[1]


def x86_with_avx2() -> bool:
    if platform.machine() not in ("x86_64", "AMD64"):
        return False
    try:
        import numpy as np
        feats = np.__dict__.get("_core") and __import__(
            "numpy._core._multiarray_umath", fromlist=["__cpu_features__"]).__cpu_features__
    except ImportError:  # pragma: no cover - numpy < 2
        return False
    return bool(feats and all(feats.get(f, False) for f in AVX2_AND_BELOW))


def path_env(name: str) -> dict[str, str]:
    """The environment variables that put a process on path ``name``: ``native`` (none),
    ``avx2`` (numpy's dispatch to AVX2, OpenBLAS's Haswell kernels, numba for Haswell),
    ``skylakex`` (OpenBLAS's Skylake-X kernels, numba for Skylake-AVX512)."""
    if name == "native":
        return {}
    if name == "avx2":
        return {"NPY_ENABLE_CPU_FEATURES": ",".join(AVX2_AND_BELOW),
                "OPENBLAS_CORETYPE": "Haswell", "NUMBA_CPU_NAME": "haswell"}
    if name == "skylakex":
        return {"OPENBLAS_CORETYPE": "SkylakeX", "NUMBA_CPU_NAME": "skylake-avx512"}
    raise KeyError(name)


PATHS = ("native", "avx2", "skylakex")


def openblas_core() -> str:
    """OpenBLAS's core name as it dispatched (numpy's bundled library), or '?'."""
    import numpy as np
    for lib in glob.glob(os.path.join(os.path.dirname(np.__file__) + ".libs", "*openblas*")):
        try:
            dll = ctypes.CDLL(lib)
        except OSError:
            continue
        for sym in ("scipy_openblas_get_corename64_", "openblas_get_corename64_",
                    "openblas_get_corename"):
            f = getattr(dll, sym, None)
            if f is not None:
                f.restype = ctypes.c_char_p
                return str(f().decode())
    return "?"


def probe() -> dict[str, Any]:
    """What this process's numeric path is."""
    from protocols import fp
    return {"numpy_differs_from_libm": fp.numpy_differs(), "openblas": openblas_core(),
            "numba_cpu": os.environ.get("NUMBA_CPU_NAME", "host"),
            "python": platform.python_version(), "machine": platform.machine()}


# -- a closed loop's fingerprint --------------------------------------------------------

def _sha(rows: list[Any]) -> str:
    return hashlib.sha256("\n".join(map(repr, rows)).encode()).hexdigest()[:16]


def fingerprint(faulted: bool, engine: str = "scalar", duration_s: float = 6.0,
                nudge: float = 0.0, wheel: float = 0.0) -> dict[str, Any]:
    """The default scenario's closed loop in virtual time (with 1 % flips on COM1 and
    drops on COM2 when ``faulted``): digests of the master's telemetry (compute times
    aside) and of the truth, and the series the tolerances are judged on.

    The negative controls: ``nudge``, the robot's x moved by that fraction of itself
    once, in the first step after 1 s; ``wheel``, added to the left wheel's diameter
    error (a changed constant)."""
    from firmware_emu.faults import parse_fault_specs
    from sim import load_scenario
    from tools.harness.closedloop import run_virtual

    sc = load_scenario("default").replace(**{"scenario.duration_s": duration_s})
    if wheel:
        sc = sc.replace(**{"errors.wheel_diameter_left":
                           sc.data["errors"]["wheel_diameter_left"] + wheel})
    faults = parse_fault_specs(["com1:flip=0.01", "com2:drop=0.01"]) if faulted else None
    tele: list[Any] = []
    with _engine(engine), _nudged(nudge):
        run = run_virtual(sc, faults=faults, fault_seed=3, telemetry=tele)
    rows = [tuple(r)[:-1] for r in tele[1:]]
    head = list(tele[0])
    ekf = [(r[head.index("ekf_x_m")], r[head.index("ekf_y_m")], r[head.index("ekf_theta_rad")])
           for r in tele[1:]] if "ekf_x_m" in head else []
    return {"telemetry": _sha(rows), "truth": _sha(run.truth), "rows": len(rows),
            "columns": head[:-1], "table": [list(r) for r in rows],
            "truth_xy": [(t[1], t[2], t[3]) for t in run.truth], "ekf": ekf,
            "goal_reached": run.result.goal_reached}


@contextmanager
def _nudged(rel: float, at_s: float = 1.0) -> Iterator[None]:
    if not rel:
        yield
        return
    from sim import Simulator
    plain = Simulator.advance_steps
    done: set[int] = set()

    def advance(self: Any, k_target: int) -> None:
        plain(self, k_target)
        if id(self) not in done and self.t >= at_s:
            done.add(id(self))
            self.x = self.x * (1.0 + rel)
    Simulator.advance_steps = advance  # type: ignore[method-assign]
    try:
        yield
    finally:
        Simulator.advance_steps = plain  # type: ignore[method-assign]


@contextmanager
def _engine(engine: str) -> Iterator[None]:
    if engine == "scalar":
        yield
        return
    from tools.bench.tricks import _off
    with _off("scalar-engine"):
        yield


def largest_difference(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
    """The largest difference over the run between two fingerprints' series: the truth's
    position (m) and heading (rad), the EKF's position (m)."""
    def worst(sa: list[Any], sb: list[Any], idx: tuple[int, ...]) -> float:
        if len(sa) != len(sb):
            return math.inf
        return max((abs(p[i] - q[i]) for p, q in zip(sa, sb, strict=True) for i in idx),
                   default=0.0)
    return {"truth_m": worst(a["truth_xy"], b["truth_xy"], (0, 1)),
            "truth_rad": worst(a["truth_xy"], b["truth_xy"], (2,)),
            "ekf_m": worst(a["ekf"], b["ekf"], (0, 1))}


def column_differences(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
    """Per telemetry column, the largest difference between two fingerprints' rows (inf
    where one holds a value the other does not, or the runs differ in length)."""
    if len(a["table"]) != len(b["table"]):
        return {c: math.inf for c in a["columns"]}
    out = {}
    for i, c in enumerate(a["columns"]):
        worst = 0.0
        for ra, rb in zip(a["table"], b["table"], strict=True):
            u, v = ra[i], rb[i]
            if u == v or (isinstance(u, float) and isinstance(v, float)
                          and math.isnan(u) and math.isnan(v)):
                continue
            if isinstance(u, (int, float)) and isinstance(v, (int, float)):
                worst = max(worst, abs(u - v))
            else:
                worst = math.inf
        out[c] = worst
    return out


#: the contract's tolerances where it promises no bits (docs/testing.md, "Determinism"):
#: the truth's position (m) and heading (rad), and any float column of the telemetry in
#: its own unit; integer columns (counts, PWM, flags) are equal
TOL_TRUTH_M = 1e-12
TOL_TRUTH_RAD = 1e-12
TOL_TELEMETRY = 1e-9


def outside_tolerance(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What of two fingerprints differs by more than the contract's tolerances, in words
    (empty: within them)."""
    bad = []
    d = largest_difference(a, b)
    if d["truth_m"] > TOL_TRUTH_M:
        bad.append(f"truth position {d['truth_m']:.3g} m > {TOL_TRUTH_M:g}")
    if d["truth_rad"] > TOL_TRUTH_RAD:
        bad.append(f"truth heading {d['truth_rad']:.3g} rad > {TOL_TRUTH_RAD:g}")
    ints = {i for i, c in enumerate(a["columns"])
            if all(isinstance(r[i], int) or r[i] is None for r in a["table"])}
    for i, (c, v) in enumerate(column_differences(a, b).items()):
        limit = 0.0 if i in ints else TOL_TELEMETRY
        if v > limit:
            bad.append(f"telemetry {c} {v:.3g} > {limit:g}")
    return bad


# -- another C library, emulated ----------------------------------------------------------

def _ulp_off(f: Callable[..., float]) -> Callable[..., float]:
    """``f`` with one result in 16 (chosen by the argument's bits) one ulp higher: what
    another C library's last-bit rounding does."""
    def g(*a: float) -> float:
        v = f(*a)
        h = hash(a) & 15
        return math.nextafter(v, math.inf) if h == 0 and math.isfinite(v) else v
    return g


@contextmanager
def perturbed_libm() -> Iterator[None]:
    """The simulator's transcendental functions as another C library might round them
    (``_ulp_off``): ``protocols.fp`` and the scalar step loop, which must run uncompiled
    (HIL_NO_JIT=1) for this."""
    import types

    from protocols import fp
    from sim import kernel
    if kernel.COMPILED:
        raise RuntimeError("perturbed_libm needs HIL_NO_JIT=1: the compiled loop's libm "
                           "cannot be replaced")
    saved = (dict(fp._UNARY), dict(fp._BINARY), kernel.math)
    fp._UNARY.update({k: _ulp_off(f) for k, f in fp._UNARY.items()})
    fp._BINARY.update({k: _ulp_off(f) for k, f in fp._BINARY.items()})
    shim = types.SimpleNamespace(**{n: getattr(math, n) for n in dir(math)
                                    if not n.startswith("_")})
    for n in ("sin", "cos", "exp", "sqrt"):
        setattr(shim, n, _ulp_off(getattr(math, n)))
    kernel.math = shim  # type: ignore[assignment]
    try:
        yield
    finally:
        fp._UNARY.clear()
        fp._UNARY.update(saved[0])
        fp._BINARY.clear()
        fp._BINARY.update(saved[1])
        kernel.math = saved[2]  # type: ignore[assignment]


# -- in another process -------------------------------------------------------------------

def in_process(path: str = "native", engines: tuple[str, ...] = ("scalar",),
               perturb: bool = False, no_jit: bool = False, timeout: float = 300,
               extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """This module's JSON from a fresh interpreter on numeric path ``path``."""
    env = {**os.environ, **path_env(path)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if no_jit or perturb:
        env["HIL_NO_JIT"] = "1"
    cmd = [sys.executable, "-m", "tools.determinism", "--engines", ",".join(engines)]
    if perturb:
        cmd.append("--perturb-libm")
    cmd.extend(extra)
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=timeout)
    if p.returncode:
        raise RuntimeError(f"tools.determinism on path {path}: {p.stderr.strip()[-2000:]}")
    out: dict[str, Any] = json.loads(p.stdout)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.determinism", description=__doc__)
    ap.add_argument("--engines", default="scalar", help="scalar,numpy")
    ap.add_argument("--perturb-libm", action="store_true",
                    help="another C library's rounding (needs HIL_NO_JIT=1)")
    ap.add_argument("--probe-only", action="store_true")
    ap.add_argument("--compare", metavar="FILE",
                    help="compare the digests with another run's JSON (FILE); exit 1 where "
                    "any differs")
    ap.add_argument("--nudge", type=float, default=0.0,
                    help="negative control: x moved by this fraction once, after 1 s")
    ap.add_argument("--wheel", type=float, default=0.0,
                    help="negative control: added to the left wheel's diameter error")
    a = ap.parse_args(argv)
    out: dict[str, Any] = {"probe": probe()}
    if not a.probe_only:
        ctx = perturbed_libm() if a.perturb_libm else _nothing()
        with ctx:
            for engine in a.engines.split(","):
                for faulted in (False, True):
                    out[f"{engine}/{'faulted' if faulted else 'clean'}"] = fingerprint(
                        faulted, engine, nudge=a.nudge, wheel=a.wheel)
    if a.compare:
        theirs = json.loads(Path(a.compare).read_text())
        diff = [k for k in out if k != "probe" and k in theirs
                and (out[k]["telemetry"], out[k]["truth"])
                != (theirs[k]["telemetry"], theirs[k]["truth"])]
        same = [k for k in out if k != "probe" and k in theirs and k not in diff]
        print(f"determinism: Python {out['probe']['python']} against "
              f"{theirs['probe']['python']}: " + (f"DIFFERENT bits in {', '.join(diff)}"
                                                    if diff else
                                                    f"the same bits ({', '.join(same)})"))
        return 1 if diff or not same else 0
    print(json.dumps(out))
    return 0


@contextmanager
def _nothing() -> Iterator[None]:
    yield


if __name__ == "__main__":
    raise SystemExit(main())

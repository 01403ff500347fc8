"""numba's ``njit`` for every layer, with the project's two switches.

- ``HIL_NO_JIT=1`` in the environment: every compiled function runs as the plain Python
  it is written in (the same results to the bit; tests/test_determinism.py).
- ``njit_borrowed``: for code that only works on the arrays it is given (the 8051 core and
  its chip), with numba's reference counts on arrays off.  Each array passed to a call
  it does not inline costs two atomic operations there; in the core's one big function
  that made a direct-address instruction ten times slower than a register one.
- Intel's SVML is never used: numba would vectorise ``math.exp`` and friends with it
  where the ``icc_rt`` package is installed, and its results differ from the C library's
  in the last bit (docs/testing.md, "Determinism").

Nothing here imports numba until a module that compiles is imported: the master that
runs in real time never is.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")

__all__ = ["COMPILED", "cache_follows", "njit", "njit_borrowed"]

_F = TypeVar("_F", bound=Callable[..., Any])

try:
    if os.environ.get("HIL_NO_JIT"):
        raise ImportError("HIL_NO_JIT is set")
    from numba import njit
    COMPILED = True
except ImportError:  # pragma: no cover - numba is a dependency; this is the escape hatch
    COMPILED = False

    def njit(*_args: Any, **_kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:  # type: ignore[no-redef]  # noqa: E501
        return lambda fn: fn


def njit_borrowed(**options: Any) -> Callable[[_F], _F]:
    """``njit(cache=True)`` without numba's runtime (NRT): no reference counts taken on
    the arrays, which the caller keeps alive.  Such a function cannot make an array (numba
    refuses to compile it); where numba has no such option, plain ``njit``."""
    if not COMPILED:
        return lambda fn: fn
    from numba.core.options import DefaultOptions
    if hasattr(DefaultOptions, "_nrt"):
        options["_nrt"] = False
    return cast(Callable[[_F], _F], njit(cache=True, **options))


def cache_follows(namespace: dict[str, Any], files: list[str], name: str) -> bool:
    """numba's cache on disk keys a compiled function by its own file: a function that
    calls compiled functions of other files (the 8051 core calls the chip's peripherals)
    would load its old machine code after only those files changed.  This flushes the
    cache of every compiled function in ``namespace`` (a module's globals) when the
    sources in ``files`` differ from those the cache was last checked against (a stamp
    ``name.sources`` beside numba's cache files).  Returns whether it did (the functions
    are compiled at their first call)."""
    if not COMPILED:
        return False
    import hashlib
    from pathlib import Path

    from numba.core.dispatcher import Dispatcher
    # each compiled function's cache (numba's FunctionCache: cache_path, flush())
    caches: list[Any] = [getattr(f, "_cache", None) for f in namespace.values()
                         if isinstance(f, Dispatcher)]
    caches = [c for c in caches if c is not None]
    if not caches:
        return False
    digest = hashlib.sha256(b"".join(Path(f).read_bytes() for f in files)).hexdigest()
    try:
        stamp = Path(caches[0].cache_path) / f"{name}.sources"
        if stamp.exists() and stamp.read_text() == digest:
            return False
        for c in caches:
            c.flush()
        stamp.write_text(digest)
    except OSError:  # a cache folder nobody may write: numba cannot keep anything there
        return True
    return True

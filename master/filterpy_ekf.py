"""filterpy's ``ExtendedKalmanFilter``, without filterpy's package imports on the way.

filterpy 2.0's ``filterpy/__init__.py`` imports every subpackage it has, and they import
``scipy.stats``, ``scipy.ndimage`` and ``scipy.optimize``: ``from filterpy.kalman import
ExtendedKalmanFilter`` costs 1.4 s on a host whose calibration loop takes 1.7 s
(``hil bench start`` names it), and 16 s with a cold page cache.  The master needs none of
that before its first command.  What the EKF module itself takes from them is three
names: ``scipy.linalg`` (``inv`` in ``update``), ``filterpy.stats.logpdf`` (the
``log_likelihood`` property) and ``filterpy.common``'s ``reshape_z`` and ``pretty_str``
(``update`` and ``__repr__``).  ``PaperEKF`` replaces ``update`` and reads none of the
others, so here they are bound late: the module's source, filterpy's own file as
installed, unchanged, runs with an import hook that hands it stand-ins for those modules,
each of which imports the real one the first time it is used; ``filterpy.common``'s two
names come from ``filterpy/common/helpers.py``, run the same way (it needs numpy alone).
Everything else it imports (numpy, math, copy, sys) is imported as usual.

Where ``filterpy.kalman`` is imported already (someone paid for it), its class is used.
tests/test_master.py holds that the master's start path leaves scipy unimported and that
this class computes what filterpy's does.
"""

from __future__ import annotations

import builtins
import importlib
import importlib.util
import sys
import types
from typing import Any

#: imports the EKF module makes that are bound late (prefixes)
LATE = ("scipy", "filterpy")
MODULE_NAME = "master.filterpy_ekf._ekf"


class _Late:
    """A stand-in for ``module.attr`` (or a module): resolved on first use."""

    def __init__(self, module: str, attr: str | None = None) -> None:
        self._module, self._attr = module, attr

    def _resolve(self) -> Any:
        if self._attr is None:
            return importlib.import_module(self._module)
        try:
            return importlib.import_module(f"{self._module}.{self._attr}")
        except ModuleNotFoundError:
            return getattr(importlib.import_module(self._module), self._attr)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self._resolve(), name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._resolve()(*args, **kwargs)


class _LateModule:
    """What ``import X`` / ``from X import a`` gets for a late module: ``_Late`` names."""

    def __init__(self, module: str) -> None:
        self._module = module

    def __getattr__(self, name: str) -> _Late:
        if name.startswith("__"):
            raise AttributeError(name)
        return _Late(self._module, name)


def _exec_source(root: str, relpath: str, name: str, provided: dict[str, Any]
                 ) -> types.ModuleType:
    """Run one of filterpy's source files as module ``name``; its imports of ``provided``
    modules get those, of ``LATE`` ones stand-ins, of anything else the real thing."""
    real_import = builtins.__import__

    def hook(mod: str, globals: Any = None, locals: Any = None, fromlist: Any = (),
             level: int = 0) -> Any:
        if level == 0 and mod in provided and fromlist:
            return provided[mod]
        if level == 0 and mod.split(".")[0] in LATE:
            return _LateModule(mod if fromlist else mod.split(".")[0])
        return real_import(mod, globals, locals, fromlist, level)

    path = f"{root}/{relpath}"
    with open(path, encoding="utf-8") as f:
        code = compile(f.read(), path, "exec")
    module = types.ModuleType(name)
    module.__file__ = path
    module.__dict__["__builtins__"] = {**builtins.__dict__, "__import__": hook}
    exec(code, module.__dict__)  # noqa: S102 - filterpy's own, installed source
    sys.modules[name] = module  # pickle finds the classes by their module's name
    return module


def _load() -> type:
    spec = importlib.util.find_spec("filterpy")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("filterpy is not installed (pip install filterpy)")
    root = list(spec.submodule_search_locations)[0]
    # reshape_z and pretty_str: filterpy/common/helpers.py needs numpy alone
    helpers = _exec_source(root, "common/helpers.py", f"{MODULE_NAME}_helpers", {})
    ekf = _exec_source(root, "kalman/EKF.py", MODULE_NAME, {"filterpy.common": helpers})
    cls: type = ekf.ExtendedKalmanFilter
    return cls


def extended_kalman_filter() -> type:
    """filterpy's ``ExtendedKalmanFilter`` class."""
    kalman = sys.modules.get("filterpy.kalman")
    if kalman is not None:
        return kalman.ExtendedKalmanFilter  # type: ignore[no-any-return]
    if MODULE_NAME in sys.modules:
        return sys.modules[MODULE_NAME].ExtendedKalmanFilter  # type: ignore[no-any-return]
    return _load()


ExtendedKalmanFilter = extended_kalman_filter()

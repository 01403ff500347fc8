"""The environment of every process this code spawns (a rig, a master, a viewer, the
background compilation): the same code, whatever folder the child starts in.

The packages' root is the folder that holds ``protocols/``: the checkout for an editable
install or a run from the source tree, ``site-packages`` for an installed one (where
adding it changes nothing).  It goes first on the child's ``PYTHONPATH``, before what the
caller had there.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[2]


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    path = os.pathsep.join(p for p in (str(SOURCE_ROOT), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, **(extra or {})}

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

"""Process-wide settings, for the command-line layer and the harness only: library code
(protocols, the boards, the master) never changes what the whole process does.

- ``frozen_heap``: everything loaded so far out of the collector's sight for a run.
  filterpy brings in scipy, a few hundred thousand long-lived objects that every full
  collection would walk (measured: a 26 ms stall in a control cycle, two exchanges
  lost).  In real time the collection runs first (15-27 ms, before any port is open);
  in virtual time a stall costs no cycle, so it is skipped and only the freeze kept.
- ``prompt_gil``: a GIL switch interval of 0.5 ms (the default is 5 ms), so that the
  frames python-can's reader threads pick up reach the event loop promptly.
- Real-time priority: ``protocols.link.clock.try_realtime_priority``, called by the
  ``hil`` subcommands that need it.
"""

from __future__ import annotations

import contextlib
import gc
import sys
from collections.abc import Iterator

SWITCH_INTERVAL_S = 0.0005


@contextlib.contextmanager
def frozen_heap(collect: bool = True) -> Iterator[None]:
    import master.estimation  # noqa: F401 - filterpy and scipy, loaded before the freeze

    if collect:
        gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()  # a worker runs many masters: let the next run's collector see all


def prompt_gil() -> None:
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)

"""``hil bench``: speed measurements (targets live here, not in the tests)."""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "codec": "tools.bench.codec",
    "sim": "tools.bench.sim",
    "rig": "tools.bench.rig",
    "cycle": "tools.bench.cycle",
    "can": "tools.bench.can",
    "fuzzy": "tools.bench.fuzzy",
    "experiment": "tools.bench.experiment",
    "tricks": "tools.bench.tricks",
    "start": "tools.bench.start",
    "all": "tools.bench.all",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure speed and timing (codec, sim, rig, cycle, can)")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
    bsub.required = True
    for name, mod in BENCHES.items():
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
            continue
        bp = bsub.add_parser(name, help=m.__doc__.splitlines()[0] if m.__doc__ else name)
        bp.add_argument("--json", action="store_true", help="print one JSON object instead")
        m.add_arguments(bp)
        bp.set_defaults(func=_with_host(m.run))


def _with_host(run):  # noqa: ANN001, ANN202
    """The bench, then (a table for a person) the host it ran on, under it on stderr; the
    JSON object carries it as ``host``."""
    def bench(args: argparse.Namespace) -> int:
        code = run(args)
        if not args.json:
            from tools.bench import host_note
            host_note()
        return int(code or 0)
    return bench

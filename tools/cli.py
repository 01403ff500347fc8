"""``hil``: the command line.  Each subcommand is a module adding its own subparser.

Errors: a usage error or a setting that makes no sense prints one line
``hil: error: ...`` and exits 2; a failure while running prints one line and
exits 1.  ``--debug`` re-raises instead, with the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from protocols.errors import ConfigError, HilError, LinkError

SUBCOMMANDS = ["tools.cmd_bench", "tools.cmd_rig", "tools.cmd_master", "tools.cmd_run",
               "tools.cmd_conform", "tools.cmd_experiment", "tools.cmd_tap",
               "tools.cmd_replay"]


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: error: {message}")


def build_parser() -> Parser:
    p = Parser(prog="hil", description="pc104-hil: hardware-in-the-loop rig for the PC104 robot")
    p.add_argument("--debug", action="store_true",
                   help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    return p


def positive_int(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a positive integer: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"not a positive integer: {text!r}")
    return v


def nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def probability(text: str) -> float:
    v = nonneg_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"a probability is between 0 and 1, got {text!r}")
    return v


def point(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected two numbers X,Y in metres, got {text!r}") from None
    if not all(abs(v) < float("inf") for v in (x, y)):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return x, y


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
    except UsageError as e:
        print(e, file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ConfigError, UsageError) as e:
        if debug:
            raise
        print(f"hil {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (HilError, LinkError, OSError) as e:
        if debug:
            raise
        print(f"hil {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

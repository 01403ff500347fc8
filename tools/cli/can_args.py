"""The --can options of ``hil rig``, ``hil master`` and ``hil run``: light on purpose, since
every ``hil`` command builds its parser with them (the CAN code itself, python-can and
the plots, load only when --can is given)."""

from __future__ import annotations

import argparse


def add_can_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN platform (ICD section 6)")
    g.add_argument("--can", action="store_true", help="the sonar platform on CAN")
    g.add_argument("--interface", default="virtual", help="python-can interface (virtual)")
    g.add_argument("--channel", default="hil", help="python-can channel (hil)")
    g.add_argument("--can-log", metavar="FILE", help="bus log: .log (candump) or .asc")

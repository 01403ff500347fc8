"""Faults at moments of a run: ``fault("com2", at=2.0, duration=0.4, silent=True)``.

The same schedule drives a rig in real time (``LiveRig.schedule``) and one in virtual
time (``run_virtual(..., schedule=[...])``): each step sets the board's scripted faults
(``firmware_emu.faults.ScriptedFaults``) on the rig's own loop at ``rig.t0 + at``, and
puts them back to none after ``duration``.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from firmware_emu.rig import Rig
from protocols import board1
from protocols.errors import ConfigError

FAULT_KEYS = ("silent", "delay_s", "stray", "flags", "flag_replies")
FLAGS = {"wdt": board1.STAT_WDT, "cerr": board1.STAT_CERR}


@dataclass(frozen=True)
class Fault:
    port: str
    at: float  # seconds after the rig's start
    duration: float | None = None  # None: it stays (flags: for flag_replies replies)
    state: dict[str, Any] = field(default_factory=dict)


def fault(port: str, at: float, duration: float | None = None, **state: Any) -> Fault:
    """``silent=True`` (no replies), ``delay_s=0.013`` (each reply later), ``stray=b"..."``
    (bytes before each reply), ``flags="wdt"`` or ``"cerr"`` with ``flag_replies=N``
    (board I's next N replies carry the STAT bit)."""
    if port not in ("com1", "com2"):
        raise ConfigError(f"fault port {port!r}: com1 or com2")
    bad = set(state) - set(FAULT_KEYS)
    if bad:
        raise ConfigError(f"unknown fault {sorted(bad)}; known: {', '.join(FAULT_KEYS)}")
    if isinstance(state.get("flags"), str):
        try:
            state["flags"] = FLAGS[state["flags"]]
        except KeyError:
            raise ConfigError(f"flags={state['flags']!r}: wdt or cerr") from None
    if "flags" in state:
        state.setdefault("flag_replies", 1)
    return Fault(port, at, duration, state)


def apply_now(rig: Rig, port: str, state: dict[str, Any]) -> None:
    """On the rig's loop: set ``port``'s scripted faults."""
    sf = rig.scripted[port]
    for k, v in state.items():
        setattr(sf, k, v)
    if state:
        rig.fault_log.add(rig.clock.now(), port, "set", **{
            k: (v.hex() if isinstance(v, bytes) else v) for k, v in state.items()})


def schedule(rig: Rig, faults: list[Fault], t0: float | None = None) -> None:
    """On the rig's loop: arm every step, times from ``t0`` (default: the rig's start)."""
    if not rig.scripted:
        raise ConfigError("this rig was not made for scripted faults (RigConfig.scripted)")
    loop = asyncio.get_running_loop()
    base = rig.t0 if t0 is None else t0
    for f in faults:
        loop.call_at(base + f.at, apply_now, rig, f.port, f.state)
        if f.duration is not None:
            off = {k: type(v)() for k, v in f.state.items()}
            loop.call_at(base + f.at + f.duration, apply_now, rig, f.port, off)

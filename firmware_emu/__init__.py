"""Behavioural firmware of the two DS89C420 boards (ICD sections 1-3).

Each board is a sans-I/O core: bytes with their wire-completion times go in,
reply bytes with their start times come out, and a timer interface
(``next_deadline`` / ``handle_timer``) drives the partial-frame timeout and
the watchdog.  The cores ask a backend for the world (the simulator, or a
scripted stand-in in tests); the runner in :mod:`firmware_emu.runner` is the
only code that meets the event loop.
"""

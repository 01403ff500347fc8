"""Wire protocols of the PC104 robot (ICD sections 1-3 and 6).

Everything at the top level of this package is pure: construct declarations,
incremental deframers (bytes and completion times in, events out) and the UART
timing model.  The only I/O lives in :mod:`protocols.link` (clocks and byte
transports), which holds no protocol logic.
"""

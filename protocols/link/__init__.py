"""The only I/O in protocols/: clocks and transports that carry bytes with timestamps.

No protocol logic lives here.  Everything above runs unchanged over a pty in
real time or over an in-memory pair under the virtual clock.
"""

from .clock import Clock, new_loop, run
from .transport import MemoryTransport, PtyTransport, SerialTransport, Transport, memory_pair

__all__ = [
    "Clock",
    "MemoryTransport",
    "PtyTransport",
    "SerialTransport",
    "Transport",
    "memory_pair",
    "new_loop",
    "run",
]

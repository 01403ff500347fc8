"""Every number of the wire contract (shared ICD) in one place: everyone imports them
from here.  Section numbers are the ICD's.  Where the ICD is silent the decision is in
docs/protocol.md; only the ICD's own numbers are here."""

from __future__ import annotations

# -- 1. serial physical layer ----------------------------------------------------------------
BAUD = 9600  # default, configurable
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


def t_byte(baud: int = BAUD) -> float:
    """One byte on the wire: 10 bit times (1.0417 ms at 9600 baud)."""
    if not isinstance(baud, int) or isinstance(baud, bool) or baud <= 0:
        raise ValueError(f"baud rate must be a positive integer, got {baud!r}")
    return BITS_PER_BYTE / baud


FW_LATENCY_BOARD1_S = 0.0005  # turnaround, default: last request byte to first start bit
FW_LATENCY_BOARD2_S = 0.0003
FW_LATENCY_LIMIT_S = 0.0010  # the contract limit

# -- 2. COM1: board I ------------------------------------------------------------------------
COMMAND_LEN = 5
REPLY_LEN = 7
PARTIAL_TIMEOUT_S = 0.005  # a partial frame with no new byte for this long is dropped
WATCHDOG_S = 0.100  # no good command for this long: both PWM outputs to 0
COUNTS_PER_REV = 200  # wheel encoders

# -- 3. COM2: board II -----------------------------------------------------------------------
POSITION_COUNTS_PER_INCH = 400
M_PER_COUNT = 0.0254 / POSITION_COUNTS_PER_INCH  # 0.0635 mm
BOARD2_VERSION = (1, 0)  # this contract's (MAJOR, MINOR)
#: board II's reply lengths, header and CHK included, by reply (a request is one byte)
BOARD2_REPLY_LEN = {"all": 9, "heading": 5, "position": 7, "zeroed": 3, "version": 4,
                    "nak": 3}

# -- 4. the master's side --------------------------------------------------------------------
PERIOD_S = 0.020  # one control period
REPLY_DEADLINE_S = 0.020  # a reply not complete this long after its request is a timeout
LINK_DOWN_AFTER = 5  # consecutive timeouts

# -- 5. stereo vision ------------------------------------------------------------------------
VISION_MIN_RANGE_M = 0.5
VISION_MAX_RANGE_M = 6.0

# -- 6. CAN ----------------------------------------------------------------------------------
CAN_BITRATE = 500_000
CAN_HEARTBEAT_EVERY = 25  # the PC104's heartbeat: one DRIVE_CMD period in 25 (0.5 s)
CAN_PERIOD_S = {"DRIVE_CMD": 0.020, "DRIVE_FB": 0.020, "NAV_POSE": 0.020, "NAV_RATE": 0.020,
                "SONAR_A": 0.100, "SONAR_B": 0.100, "HEARTBEAT": 0.500}
CAN_COUNTS_PER_REV = 2048
DRIVE_WATCHDOG_S = 0.100  # no DRIVE_CMD for this long: watchdog stop
HEARTBEAT_LOST_S = 1.5
SONAR_COUNT = 8
SONAR_CONE_DEG = 25.0
#: sonar k (1 to 8) looks at 78.75 - 22.5 (k - 1) degrees from the heading, left positive
SONAR_BEARINGS_DEG = tuple(78.75 - 22.5 * (k - 1) for k in range(1, SONAR_COUNT + 1))
SONAR_MIN_RANGE_M = 0.150
SONAR_MAX_RANGE_M = 10.700

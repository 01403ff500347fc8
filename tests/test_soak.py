"""Long real-time soak tests: skipped unless asked for (``pytest --soak`` or HIL_SOAK=1)."""

from __future__ import annotations

import pytest

from tools.bench.cycle import cycles

pytestmark = [pytest.mark.soak, pytest.mark.realtime, pytest.mark.timeout(900)]


def test_ten_minutes_of_the_master_against_the_rig():
    """30,000 cycles (10 min) of the real master on ptys: the links never go down, the wire
    is never beaten, and the distribution holds (bounds: the short runs' figures plus the
    host's 40-90 ms stalls)."""
    r = cycles(30_000, sequential=False)
    c1, c2 = r["com1"], r["com2"]
    assert c1["down_events"] == 0 and c2["down_events"] == 0
    assert c1["timeouts"] + c2["timeouts"] <= 30  # at most 0.1 % (host stalls)
    assert c1["exchange_ms_p50"] < 14.0 and c1["exchange_ms_p99"] < 16.0
    assert r["missed"] <= 30

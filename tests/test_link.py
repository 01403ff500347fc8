"""Link layer: the UART timing model, the clocks, and one contract over every transport."""

from __future__ import annotations

import asyncio
import os

import pytest

from protocols.errors import LinkError
from protocols.icd import t_byte as byte_time
from protocols.link import Clock, PtyTransport, SerialTransport, memory_pair, run
from protocols.link.wire import WirePort
from protocols.uart import UartRx, UartTx

T = 10 / 9600


def test_byte_time():
    assert byte_time(9600) == pytest.approx(1.0416667e-3)
    assert byte_time(19200) == pytest.approx(T / 2)
    for bad in (0, -9600, 9600.5, "9600", True):
        with pytest.raises(ValueError):
            byte_time(bad)


def test_rx_model_exact():
    rx = UartRx(9600)
    # five bytes read at once at r = 1.0: completion 1+T .. 1+5T
    assert rx.arrive(5, 1.0) == pytest.approx([1.0 + (j + 1) * T for j in range(5)])
    # a byte read before the previous one completed queues behind it
    assert rx.arrive(1, 1.001) == pytest.approx([1.0 + 6 * T])
    # a byte read long after starts from its read time
    assert rx.arrive(1, 2.0) == pytest.approx([2.0 + T])
    assert UartRx(9600, paced=False).arrive(3, 5.0) == [5.0, 5.0, 5.0]


def test_tx_model_absolute_schedule_and_no_overlap():
    tx = UartTx(9600)
    first = tx.schedule(7, 10.0)
    assert first == pytest.approx([10.0 + (k + 1) * T for k in range(7)])
    # a reply wanted while the previous one is still going out starts when it ends
    second = tx.schedule(7, 10.002)
    assert second[0] == pytest.approx(10.0 + 8 * T)
    assert tx.busy_until == pytest.approx(10.0 + 14 * T)
    # absolute: 10,000 bytes drift by nothing beyond float rounding
    long = UartTx(9600).schedule(10_000, 0.0)
    assert long[-1] == pytest.approx(10_000 * T, abs=1e-9)


def test_virtual_clock_jumps_and_is_exact():
    async def main():
        c = Clock()
        t0 = c.now()
        marks = []
        for k in range(1, 6):
            await c.sleep_until(t0 + k * 0.02)
            marks.append(c.now() - t0)
        return marks

    import time
    w0 = time.monotonic()
    marks = run(main, virtual=True)
    assert marks == pytest.approx([0.02, 0.04, 0.06, 0.08, 0.10], abs=1e-12)
    assert time.monotonic() - w0 < 0.5


def test_virtual_timer_a_few_ulps_ahead_is_reached():
    """Regression: a deadline one ULP past the clock used to spin forever."""
    async def main():
        c = Clock()
        loop = asyncio.get_running_loop()
        await c.sleep_until(0.64)
        t = 0.6400000000000007
        await asyncio.wait_for(c.sleep_until(t), 1.0)
        return loop.time() >= t

    assert run(main, virtual=True)


def test_virtual_time_is_deterministic():
    async def main():
        a, b = memory_pair()
        port = WirePort(a, 9600)
        log = []

        async def reader():
            while len(log) < 20:
                data, t = await b.read()
                log.append((data, t))

        task = asyncio.ensure_future(reader())
        for i in range(4):
            port.send(bytes(range(5)), Clock.now() + i * 0.003)
        await task
        return log

    one, two = run(main, virtual=True), run(main, virtual=True)
    assert one == two
    times = [t for _, t in one]
    assert times == sorted(times)
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert min(gaps) == pytest.approx(T, rel=1e-9)


@pytest.mark.asyncio
async def test_real_clock_never_early():
    """Never early, every sample; on time by the median, at the priority the rig and the
    master take where permitted, with a retry (the host stalls now and then, and a
    neighbour at normal priority delays a wake-up at ours by up to a scheduler slice)."""
    import time

    from protocols.link.clock import realtime_priority
    c = Clock()
    medians = []
    with realtime_priority():
        for _attempt in range(3):
            late = []
            for _ in range(50):
                t = c.now() + 0.0013
                await c.sleep_until(t)
                now = time.monotonic()
                assert now >= t
                late.append(now - t)
            late.sort()
            medians.append(late[len(late) // 2])
            if medians[-1] < 0.001:
                return
    raise AssertionError(f"median lateness {[round(m * 1e3, 3) for m in medians]} ms "
                         "in three attempts, against 1 ms")


# -- one contract, every transport ---------------------------------------------
async def _pair(kind):
    if kind == "memory":
        a, b = memory_pair("emu", "user")
        return a, b, []
    if kind == "pty":
        emu = PtyTransport()
        user = SerialTransport(emu.path, 9600)
        return emu, user, [emu, user]
    if kind == "loop":
        t = SerialTransport("loop://", 9600)
        return t, t, [t]
    raise AssertionError(kind)


@pytest.mark.asyncio
@pytest.mark.parametrize("kind", ["memory", "pty", "loop"])
async def test_transport_contract(kind):
    a, b, closers = await _pair(kind)
    try:
        payload = bytes(range(256)) * 4
        a.write(payload)
        got = bytearray()
        stamps = []
        while len(got) < len(payload):
            data, t = await asyncio.wait_for(b.read(), 2.0)
            got += data
            stamps.append(t)
        assert bytes(got) == payload
        assert stamps == sorted(stamps)
        if kind != "loop":
            b.write(b"\x5a\x00")
            data, _ = await asyncio.wait_for(a.read(), 2.0)
            assert data == b"\x5a\x00"
    finally:
        for c in closers:
            c.close()


def test_read_until_counts_a_chunk_by_its_read_time():
    """A chunk read before the deadline is returned even when its reader comes late (the
    master awaits COM1 first, then COM2); one read at or after it stays queued; an empty
    queue gives None at the deadline, not before; a failed port raises."""
    async def main():
        loop = asyncio.get_running_loop()
        a, b = memory_pair()
        t0 = loop.time()
        loop.call_at(t0 + 0.005, a.write, b"early")
        loop.call_at(t0 + 0.010, a.write, b"at")
        await Clock().sleep_until(t0 + 0.030)
        early = await b.read_until(t0 + 0.010)
        at = await b.read_until(t0 + 0.010)
        later = await b.read_until(t0 + 0.040)
        nothing = await b.read_until(t0 + 0.050)
        waited = loop.time() - t0
        loop.call_at(t0 + 0.060, a.close)
        try:
            await b.read_until(t0 + 0.100)
        except LinkError as e:
            failed = (loop.time() - t0, str(e))
        return early, at, later, nothing, waited, failed

    early, at, later, nothing, waited, failed = run(main, virtual=True)
    assert early[0] == b"early" and at is None and later[0] == b"at" and nothing is None
    assert waited == pytest.approx(0.050, abs=1e-12)
    assert failed[0] == pytest.approx(0.060, abs=1e-12) and "closed" in failed[1]


def test_two_readers_of_one_transport_both_get_chunks():
    async def main():
        a, b = memory_pair()
        got = await asyncio.gather(b.read(), b.read(), _write_later(a, [b"1", b"2"]))
        return sorted(c[0] for c in got[:2])

    assert run(main, virtual=True) == [b"1", b"2"]


async def _write_later(tr, chunks):  # noqa: ANN001, ANN202
    for c in chunks:
        await Clock().sleep(0.001)
        tr.write(c)


@pytest.mark.asyncio
async def test_pty_user_side_sees_link_error_when_emulator_goes():
    emu = PtyTransport()
    user = SerialTransport(emu.path, 9600)
    emu.close()
    with pytest.raises(LinkError) as ei:
        await asyncio.wait_for(user.read(), 2.0)
    assert ei.value.port == emu.path
    user.close()


@pytest.mark.asyncio
async def test_memory_hook_can_corrupt():
    a, b = memory_pair()
    a.hook = lambda d: bytes(x ^ 0x01 for x in d)
    a.write(b"\x00\x10")
    assert (await b.read())[0] == b"\x01\x11"


@pytest.mark.asyncio
async def test_serial_open_failure_is_link_error():
    with pytest.raises(LinkError) as ei:
        SerialTransport("/dev/does-not-exist-hil", 9600)
    assert "/dev/does-not-exist-hil" in str(ei.value)
    assert isinstance(ei.value, ConnectionError)


@pytest.mark.asyncio
async def test_pacing_is_ours_on_ptys_and_urls_not_on_uarts():
    from protocols.link.transport import _is_real_uart
    assert not _is_real_uart("/dev/null")  # a char device, not a serial driver
    assert not _is_real_uart("loop://")
    emu = PtyTransport()
    try:
        assert not _is_real_uart(emu.path)
        user = SerialTransport(emu.path, 9600)
        assert user.paced
        user.close()
    finally:
        emu.close()
    if os.path.exists("/dev/ttyS0"):
        assert _is_real_uart("/dev/ttyS0")


def test_the_virtual_loops_timer_handle_is_a_timer_handle():
    """The virtual loop's lighter TimerHandle sets what asyncio's own __init__ sets; it
    cancels, compares and prints like one (and debug mode gets asyncio's own)."""
    import contextvars

    from protocols.link import clock

    if clock._Timer is None:
        pytest.skip("this Python's TimerHandle slots are not the ones the fast one knows")
    loop = clock.VirtualTimeLoop(0.0)
    try:
        ctx = contextvars.copy_context()
        a = clock._Timer(1.5, print, ("x",), loop, ctx)
        b = asyncio.TimerHandle(1.5, print, ("x",), loop, ctx)
        for slot in ("_callback", "_args", "_cancelled", "_loop", "_source_traceback", "_repr",
                     "_context", "_when", "_scheduled"):
            assert getattr(a, slot) == getattr(b, slot), slot
        assert a.when() == 1.5 and repr(a).startswith("<TimerHandle")
        h = loop.call_at(2.0, print)
        assert type(h) is clock._Timer
        h.cancel()
        assert h.cancelled()
        loop.set_debug(True)
        assert type(loop.call_at(3.0, print)) is asyncio.TimerHandle
    finally:
        loop.close()

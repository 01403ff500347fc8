"""``hil ports``: the machine's serial ports, and a check of the ones a run will use.

For each port: does it exist, may this user open it (else the group to join), does
another process hold it or a lock file name it, its driver, for a USB adapter its
vendor, product and ``latency_timer``, and the ASYNC_LOW_LATENCY flag.  Every problem
comes with the command that fixes it.  sysfs is read under ``sysfs`` (default
``/sys``), so the tests can hand it a fake tree.
"""

from __future__ import annotations

import array
import fcntl
import grp
import os
import stat
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from protocols import icd
from protocols.errors import LinkError
from protocols.icd import BAUD
from protocols.link.transport import _cmdline, lock_holders

TIOCGSERIAL = 0x541E
ASYNC_LOW_LATENCY = 1 << 13
LOCK_DIRS = ("/var/lock", "/run/lock")


@dataclass
class PortReport:
    port: str
    exists: bool = False
    kind: str = ""  # "uart", "usb-serial", "pty", "other"
    openable: bool | None = None
    group: str = ""
    holders: list[str] = field(default_factory=list)
    lock_files: list[str] = field(default_factory=list)
    driver: str = ""
    usb: dict[str, str] = field(default_factory=dict)
    latency_timer_ms: int | None = None
    low_latency: bool | None = None
    problems: list[str] = field(default_factory=list)
    fixes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def problem(self, what: str, fix: str = "") -> None:
        """A problem and the command that fixes it ("" where there is none)."""
        self.problems.append(what)
        self.fixes.append(fix)


def _read(p: Path) -> str | None:
    try:
        return p.read_text().strip()
    except OSError:
        return None


def _tty_name(path: str) -> str:
    return os.path.basename(os.path.realpath(path))


def check(path: str, sysfs: str = "/sys", lock_dirs: tuple[str, ...] = LOCK_DIRS,
          tty_name: str | None = None) -> PortReport:
    """``tty_name``: the port's name in sysfs (default: that of the device the path leads
    to, so /dev/serial/by-id links work)."""
    r = PortReport(path)
    try:
        st = os.stat(path)
    except OSError as e:
        r.problem(f"{path}: {e.strerror}")
        return r
    r.exists = True
    if not stat.S_ISCHR(st.st_mode):
        r.kind = "other"
        r.problem(f"{path} is not a character device")
        return r
    name = tty_name or _tty_name(path)
    try:
        r.group = grp.getgrgid(st.st_gid).gr_name
    except KeyError:
        r.group = str(st.st_gid)
    r.openable = os.access(path, os.R_OK | os.W_OK)
    if not r.openable:
        r.problem(f"this user may not open {path} (group {r.group})",
                  f"sudo usermod -aG {r.group} $USER  # then log in again")
    pids = [p for p in lock_holders(path) if p != os.getpid()]
    r.holders = [f"PID {p} ({_cmdline(p)})" for p in pids]
    if r.holders:
        r.problem(f"{path} is held by {', '.join(r.holders)}",
                  f"stop it first: kill {' '.join(str(p) for p in pids)}")
    for d in lock_dirs:
        lf = Path(d) / f"LCK..{name}"
        txt = _read(lf)
        if txt is not None:
            r.lock_files.append(f"{lf} (PID {txt.split()[0] if txt else '?'})")
            r.problem(f"lock file {lf} names PID {txt.split()[0] if txt else '?'}",
                      f"if that process is gone: sudo rm {lf}")
    dev = Path(sysfs) / "class" / "tty" / name / "device"
    drv = dev / "driver"
    if os.path.islink(drv):
        r.driver = os.path.basename(os.readlink(drv))
    if name.startswith(("ttyUSB", "ttyACM")):
        r.kind = "usb-serial"
    elif name.startswith(("ttyS", "ttyAMA", "ttymxc", "ttyO", "ttyTHS")):
        r.kind = "uart"
    elif name.isdigit() or name.startswith("pts") or 136 <= os.major(st.st_rdev) <= 143:
        r.kind, r.driver = "pty", r.driver or "pty"
    else:
        r.kind = "other"
    if r.kind == "usb-serial":
        # the interface's device, then the USB device above it, holds the ids
        usbdev = (dev / "..").resolve() if dev.exists() else None
        for up in ([usbdev, usbdev.parent] if usbdev is not None else []):
            vid = _read(up / "idVendor")
            if vid is not None:
                r.usb = {"vendor_id": vid, "product_id": _read(up / "idProduct") or "",
                         "manufacturer": _read(up / "manufacturer") or "",
                         "product": _read(up / "product") or ""}
                break
        lt = _read(dev / "latency_timer") or _read(
            Path(sysfs) / "bus" / "usb-serial" / "devices" / name / "latency_timer")
        if lt is not None and lt.isdigit():
            r.latency_timer_ms = int(lt)
            if r.latency_timer_ms > 1:
                r.problem(f"latency timer {r.latency_timer_ms} ms: a 7-byte reply can "
                          f"wait that long, and the 20 ms cycle has 7.0 ms to spare",
                          f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/"
                          f"latency_timer")
    if r.kind in ("uart", "usb-serial") and r.openable:
        r.low_latency = _low_latency(path)
        if r.low_latency is False:
            r.problem("ASYNC_LOW_LATENCY is off",
                      f"sudo setserial {path} low_latency")
    return r


def _low_latency(path: str) -> bool | None:
    """The ASYNC_LOW_LATENCY flag (TIOCGSERIAL), None where the driver does not say."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError:
        return None
    try:
        buf = array.array("i", [0] * 32)  # struct serial_struct, flags at int index 4
        fcntl.ioctl(fd, TIOCGSERIAL, buf, True)
        return bool(buf[4] & ASYNC_LOW_LATENCY)
    except OSError:
        return None
    finally:
        os.close(fd)


def list_ports() -> list[dict[str, str]]:
    """The machine's serial ports, as pyserial finds them (real UARTs and USB adapters)."""
    from serial.tools import list_ports as lp
    return [{"port": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(lp.comports(), key=lambda p: p.device)]


ARPHRD_CAN = 280


def can_interfaces(sysfs: str = "/sys") -> list[dict[str, Any]]:
    """CAN network interfaces (type 280 in /sys/class/net), with bitrate and state."""
    out = []
    net = Path(sysfs) / "class" / "net"
    for d in sorted(net.iterdir()) if net.is_dir() else []:
        if _read(d / "type") != str(ARPHRD_CAN):
            continue
        rate = _read(d / "can_bittiming" / "bitrate")
        out.append({"interface": d.name, "state": _read(d / "operstate") or "?",
                    "bitrate": int(rate) if rate and rate.isdigit() else None,
                    "virtual": d.name.startswith("vcan")})
    return out


def vcan_available(modules: str = f"/lib/modules/{os.uname().release}") -> bool:
    """Whether the kernel has a vcan module to load (built in counts too)."""
    root = Path(modules)
    if (root / "modules.builtin").exists() and "vcan.ko" in (_read(root / "modules.builtin")
                                                            or ""):
        return True
    return any(root.glob("kernel/drivers/net/can/vcan.ko*"))


def loopback(path: str, baud: int = BAUD, rounds: int = 20) -> dict[str, Any]:
    """With TX wired to RX: the round trip of 1 byte and of a 5-byte frame against their
    wire time, and whether a 20 ms cycle (a 13.0 ms exchange) still fits with the
    overhead measured."""
    import statistics
    import time

    import serial

    t_byte = icd.t_byte(baud)
    res: dict[str, Any] = {"port": path, "baud": baud}
    with serial.Serial(path, baud, timeout=0.2, exclusive=True) as s:
        s.reset_input_buffer()
        for label, data in (("1 byte", b"\x55"), ("5-byte frame", b"\xa5\x00\x00\x00\x5b")):
            rtts = []
            for _ in range(rounds):
                t0 = time.perf_counter()
                s.write(data)
                got = b""
                while len(got) < len(data):
                    chunk = s.read(len(data) - len(got))
                    if not chunk:
                        break
                    got += chunk
                if got != data:
                    raise LinkError(f"sent {data.hex(' ')}, read back "
                                  f"{got.hex(' ') or 'nothing'} (is TX wired to RX?)")
                rtts.append(time.perf_counter() - t0)
            med = statistics.median(rtts)
            res[label] = {"rtt_ms_p50": round(med * 1000, 3),
                          "rtt_ms_max": round(max(rtts) * 1000, 3),
                          "wire_ms": round(len(data) * t_byte * 1000, 3),
                          "overhead_ms": round((med - len(data) * t_byte) * 1000, 3)}
    over = max(0.0, res["5-byte frame"]["overhead_ms"])
    res["exchange_ms_estimate"] = round(13.0 + over, 3)
    res["cycle_fits"] = 13.0 + over < 20.0
    return res

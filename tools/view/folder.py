"""A run folder read as it grows: telemetry.csv, truth.csv and faults.jsonl.

The live view and ``hil view RUN_DIR`` read the same files the same way: the master
writes its telemetry row by row, the rig its truth (40 Hz) and its fault log, and a
reader here returns whatever complete lines arrived since the last poll.  So the view
costs the real-time path nothing (no call in the 20 ms cycle) and an old run folder is
replayed by exactly the code that watched it live.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any


class TailReader:
    """The complete lines appended to a file since the last ``poll`` (a file that does
    not exist yet reads as empty; a partial last line waits for its newline)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self._rest = ""

    def poll(self) -> list[str]:
        try:
            with open(self.path, newline="") as f:
                f.seek(self._pos)
                data = f.read()
                self._pos = f.tell()
        except FileNotFoundError:
            return []
        text = self._rest + data
        lines = text.split("\n")
        self._rest = lines.pop()  # "" after a final newline, else a partial line
        return [ln for ln in lines if ln]


def _num(v: str) -> float | None:
    if v in ("", "None", "nan"):
        return None
    try:
        x = float(v)
    except ValueError:
        return None
    return None if math.isnan(x) else x


class CsvTail:
    """Rows of a CSV file as dicts of floats (empty cells None), header first."""

    def __init__(self, path: Path) -> None:
        self._tail = TailReader(path)
        self.header: list[str] | None = None

    def poll(self) -> list[dict[str, Any]]:
        lines = self._tail.poll()
        if not lines:
            return []
        rows = list(csv.reader(io.StringIO("\n".join(lines))))
        if self.header is None:
            self.header, rows = rows[0], rows[1:]
        out = []
        for r in rows:
            if len(r) != len(self.header):
                continue
            d: dict[str, Any] = {}
            for k, v in zip(self.header, r, strict=True):
                d[k] = v if k == "event" else _num(v)
            out.append(d)
        return out


class CanLogTail:
    """The frames of a candump-format bus log (``hil run --can``'s ``bus.log``), decoded
    against the DBC: (t, name, fields), t in seconds since the log's first frame (the CAN
    rig's start, within a frame of its t = 0)."""

    def __init__(self, path: Path) -> None:
        self._tail = TailReader(path)
        self.t0: float | None = None

    def poll(self) -> list[tuple[float, str, dict[str, Any]]]:
        from protocols import can as cdb

        out = []
        for ln in self._tail.poll():
            parts = ln.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            try:
                t = float(parts[0].strip("()"))
                fid, data = parts[2].split("#", 1)
                name, fields = cdb.decode(int(fid, 16), bytes.fromhex(data))
            except (ValueError, cdb.UnknownId, cdb.WrongDlc):
                continue
            if self.t0 is None:
                self.t0 = t
            out.append((t - self.t0, name, fields))
        return out


def _json_lines(tail: TailReader) -> list[dict[str, Any]]:
    out = []
    for ln in tail.poll():
        try:
            out.append(json.loads(ln))
        except json.JSONDecodeError:
            continue
    return out


def _relative(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The CAN run's files count ``t_s`` from the rig's start: the view's time key."""
    for r in rows:
        if "t_monotonic" not in r and "t_s" in r:
            r["t_monotonic"] = r["t_s"]
    return rows


class RunFolder:
    """The streams of one run folder, polled together: telemetry, truth, faults and (a
    CAN run) the bus log's frames."""

    def __init__(self, path: Path, telemetry: Path | None = None) -> None:
        self.path = path
        self.telemetry = CsvTail(telemetry or path / "telemetry.csv")
        self.truth = CsvTail(path / "truth.csv")
        self._faults = TailReader(path / "faults.jsonl")
        self._vision = TailReader(path / "vision.jsonl")
        self.can = CanLogTail(path / "bus.log")

    def poll(self) -> tuple[list[dict], list[dict], list[dict]]:
        """Telemetry, truth and faults."""
        return (_relative(self.telemetry.poll()), _relative(self.truth.poll()),
                _json_lines(self._faults))

    def poll_all(self) -> tuple[list[dict], list[dict], list[dict],
                                list[tuple[float, str, dict[str, Any]]], list[dict]]:
        """``poll``'s three, then the CAN frames and the stereo frames the rig served
        ({"t", "points"}, robot frame): ``Scene.add``'s arguments, in its order."""
        return (*self.poll(), self.can.poll(), _json_lines(self._vision))

    def scenario_name(self) -> str | None:
        """The scenario the run used: ``scenario.txt`` (written at its start) or its
        ``summary.json``."""
        p = self.path / "scenario.txt"
        if p.exists():
            return p.read_text().strip() or None
        try:
            return json.loads((self.path / "summary.json").read_text()).get("scenario")
        except (OSError, ValueError):
            return None

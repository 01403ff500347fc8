"""``hil export RUN_DIR --mcap FILE``: a run folder as MCAP, for Foxglove and PlotJuggler.

One channel per stream, JSON messages with a JSON Schema each (the encoding both viewers
read without plugins):

- ``/telemetry``: one message per control cycle, every column of ``telemetry.csv``;
- ``/truth``: the simulator's pose (``truth.csv``), ``/collisions`` its contact events;
- ``/faults``: every injected fault (``faults.jsonl``);
- ``/com1/to_board``, ``/com1/to_pc104``, ``/com2/...``: the raw frames of the run's
  capture (``frames.pcapng``, or any ``*.pcapng`` in the folder): bytes in hex, the
  packet kind, the wire-completion time.

Log times are the host's monotonic clock, as the files have them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tools.harness.runfolder import RunFolder

KIND_NAMES = ("frame", "bad checksum", "partial", "stray", "request")


def _schema(title: str, fields: dict[str, str]) -> bytes:
    props = {k: {"type": [t, "null"]} for k, t in fields.items()}
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def write_mcap(folder: Path, out: Path) -> dict[str, int]:
    """Writes ``out``; returns the messages per channel."""
    try:
        from mcap.writer import Writer
    except ImportError:
        from protocols.errors import ConfigError
        raise ConfigError("--mcap needs the mcap package, in the view extra: "
                          "pip install 'pc104-hil[view]'") from None
    tel, truth, faults = RunFolder(folder).poll()
    counts: dict[str, int] = {}
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="pc104-hil")
        channels: dict[str, int] = {}

        def channel(topic: str, title: str, fields: dict[str, str]) -> int:
            if topic not in channels:
                sid = w.register_schema(name=title, encoding="jsonschema",
                                        data=_schema(title, fields))
                channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                     schema_id=sid)
                counts[topic] = 0
            return channels[topic]

        def put(topic: str, title: str, t: float, msg: dict[str, Any]) -> None:
            ch = channel(topic, title, {k: _type(v) for k, v in msg.items()})
            w.add_message(channel_id=ch, log_time=_ns(t), publish_time=_ns(t),
                          data=json.dumps(msg).encode())
            counts[topic] += 1

        for r in tel:
            if r.get("t_monotonic") is not None:
                put("/telemetry", "pc104_hil.Telemetry", r["t_monotonic"], r)
        for r in truth:
            if r.get("t_monotonic") is None:
                continue
            if r.get("event"):
                put("/collisions", "pc104_hil.Collision", r["t_monotonic"],
                    {"x_m": r["x_m"], "y_m": r["y_m"], "event": r["event"]})
            else:
                put("/truth", "pc104_hil.Pose", r["t_monotonic"],
                    {k: r[k] for k in ("x_m", "y_m", "theta_rad")})
        for ev in faults:
            if ev.get("t") is not None:
                put("/faults", "pc104_hil.Fault", ev["t"], ev)
        for cap in sorted(folder.glob("*.pcapng")):
            _frames(cap, put)
        w.finish()
    return counts


def _type(v: Any) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    return "string"


def _frames(path: Path, put: Any) -> None:
    from protocols.pcapng import CaptureError, read_pcapng

    try:
        cap = read_pcapng(path.read_bytes())
    except CaptureError as e:
        import sys
        print(f"hil export: {path.name}: {e}; its frames are left out", file=sys.stderr)
        return
    for p in cap.packets:
        direction = "to_board" if p.direction == 0 else "to_pc104"
        put(f"/{p.port_name}/{direction}", "pc104_hil.Frame", p.t,
            {"hex": p.data.hex(" "), "kind": KIND_NAMES[p.kind] if p.kind < len(KIND_NAMES)
             else str(p.kind), "length": len(p.data)})

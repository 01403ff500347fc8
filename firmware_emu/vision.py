"""The stereo vision source (ICD section 5), served by the rig from the simulator.

Stream protocol (our decision, the ICD gives only the content): a Unix
domain socket at a path; on connect the server sends one JSON line per stereo
sample (15 Hz by default)::

    {"t": <time.monotonic() s>, "points": [[x_m, y_m, z_m], ...]}

points in the robot frame (x forward, y left, z up), only those detected from
0.5 m to 6.0 m; with nothing detected the list is the paper's [[0, 0, 0]].
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
from typing import Any

import numpy as np

from sim import Simulator


def points_message(t: float, pts: np.ndarray) -> dict[str, Any]:
    if len(pts) == 0:
        return {"t": round(t, 6), "points": [[0.0, 0.0, 0.0]]}
    return {"t": round(t, 6),
            "points": [[round(float(x), 4), round(float(y), 4), 0.0] for x, y in pts]}


class VisionServer:
    def __init__(self, sim: Simulator, t0: float, path: str, log_path: str | None = None
                 ) -> None:
        self.sim = sim
        self.t0 = t0
        self.path = path
        self._log = open(log_path, "w") if log_path else None  # noqa: SIM115
        self._clients: set[asyncio.StreamWriter] = set()
        self._server: asyncio.AbstractServer | None = None
        self._last_t = -1.0

    async def start(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        self._server = await asyncio.start_unix_server(self._client, path=self.path)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._clients.add(writer)
        try:
            await reader.read()  # until the client goes
        finally:
            self._clients.discard(writer)
            writer.close()

    def poll(self) -> None:
        """Called by the rig's ticker after advancing the simulator."""
        r = self.sim.read
        if r.stereo_t == self._last_t:
            return
        self._last_t = r.stereo_t
        text = json.dumps(points_message(self.t0 + r.stereo_t, r.stereo)) + "\n"
        if self._log is not None:
            self._log.write(text)
            self._log.flush()
        line = text.encode()
        for w in list(self._clients):
            try:
                w.write(line)
            except (ConnectionError, RuntimeError):
                self._clients.discard(w)

    async def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
        for w in list(self._clients):
            w.close()
        if self._server is not None:
            self._server.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

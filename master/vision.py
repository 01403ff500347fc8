"""Vision sources for the master: obstacle points in the robot frame (ICD section 5)."""

from __future__ import annotations

import asyncio
import contextlib
import json

import numpy as np

from protocols.errors import LinkError


class NoVision:
    name = "none"

    async def start(self) -> None:
        return None

    def latest(self) -> np.ndarray:
        return np.zeros((0, 3))

    async def close(self) -> None:
        return None


class SocketVision:
    """Reads the rig's JSON-lines stream from a Unix socket path (see firmware_emu.vision)."""

    def __init__(self, path: str) -> None:
        self.name = path
        self.path = path
        self._points = np.zeros((0, 3))
        self._task: asyncio.Task | None = None
        self._writer: asyncio.StreamWriter | None = None
        self.messages = 0

    async def start(self) -> None:
        try:
            reader, self._writer = await asyncio.open_unix_connection(self.path)
        except OSError as e:
            raise LinkError(f"cannot open vision source {self.path}: {e.strerror or e}",
                            port=self.path) from e
        self._task = asyncio.ensure_future(self._read(reader))

    async def _read(self, reader: asyncio.StreamReader) -> None:
        while True:
            line = await reader.readline()
            if not line:
                return
            try:
                msg = json.loads(line)
                pts = np.asarray(msg["points"], dtype=float).reshape(-1, 3)
            except (ValueError, KeyError, TypeError):
                continue  # a malformed line is skipped
            self._points = pts
            self.messages += 1

    def latest(self) -> np.ndarray:
        return self._points

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        if self._writer is not None:
            self._writer.close()

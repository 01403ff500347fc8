"""The simulator's stereo camera and IR rangers as the master's vision and IR sources, in
process (virtual-time runs): the master sees the same ``latest()`` interface as over
the rig's vision socket (``master.vision.SocketVision``)."""

from __future__ import annotations

import numpy as np

from firmware_emu.rig import Rig


class SimVision:
    """In-process: the rig's simulator stereo output (virtual-time runs)."""

    name = "sim"

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self._frame: np.ndarray | None = None  # the camera's latest frame, as read
        self._points = np.zeros((1, 3))

    async def start(self) -> None:
        return None

    def latest(self) -> np.ndarray:
        """The latest frame's points; the same array until the camera takes a new frame
        (15 Hz, read at 50 Hz: the master need not look at an unchanged frame twice)."""
        sim = self.rig.sim
        assert sim is not None, "the rig has started"
        pts = sim.read.stereo
        if pts is not self._frame:
            self._frame = pts
            self._points = (np.zeros((1, 3)) if len(pts) == 0  # the paper's (0, 0, 0)
                            else np.c_[pts, np.zeros(len(pts))])
        return self._points

    async def close(self) -> None:
        return None


class SimIR:
    """In-process: the rig's simulator IR rangers (the ICD has no IR board; the IR
    paper's robot reads them on its own bus)."""

    name = "sim-ir"

    def __init__(self, rig: Rig) -> None:
        self.rig = rig

    def latest(self) -> np.ndarray:
        sim = self.rig.sim
        assert sim is not None, "the rig has started"
        return np.asarray(sim.read.ir, dtype=float)

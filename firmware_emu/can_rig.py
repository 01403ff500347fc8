"""The CAN rig: the simulator and the drive, navigation and sonar nodes on one bus.

``bus="memory"`` runs in process (virtual time, tests); any python-can
interface name (``virtual``, ``socketcan``, ...) puts each node on its own
python-can ``Bus`` on ``channel``.  ``log`` writes every frame with python-can's
own writers: ``.log`` candump format, ``.asc`` Vector ASC.
"""

from __future__ import annotations

import asyncio
import sys
from dataclasses import dataclass
from typing import Any

import can

from protocols.errors import ConfigError
from protocols.link import Clock
from protocols.link.canbus import CanGateway, CanPort, MemoryCanBus, PythonCanPort
from protocols.link.clock import cancel_and_wait
from sim import Scenario, Simulator

from .backend import SimBackend
from .can_nodes import DriveNode, NavNode, Node, SonarNode
from .runner import DeadlineTimer


class CanNodeRunner:
    """A node's only contact with the event loop, in ``BoardRunner``'s shape: frames in
    from the port, the node's next deadline as one loop timer (re-armed when it moves),
    frames out to the port.  No task for the timers."""

    def __init__(self, node: Node, port: CanPort, clock: Clock | None = None) -> None:
        self.node = node
        self.port = port
        self.clock = clock or Clock()
        self._deadline = DeadlineTimer(node.next_deadline,
                                       lambda dl: self._emit(node.handle_timer(dl)))

    async def run(self) -> None:
        self._deadline.start(asyncio.get_running_loop())
        try:
            while True:
                t, fid, data = await self.port.recv()
                self._emit(self.node.on_frame(t, fid, data))
                self._deadline.arm()  # a frame may move the deadline (the drive's watchdog)
        finally:
            self._deadline.cancel()

    def _emit(self, outputs: list[tuple[int, bytes]]) -> None:
        for fid, data in outputs:
            self.port.send(fid, data)


@dataclass
class CanRigConfig:
    scenario: Scenario
    seed: int | None = None
    bus: str = "memory"  # memory | a python-can interface name
    channel: str = "hil"
    log: str | None = None
    watchdog: bool = True


def open_writer(path: str) -> Any:
    if path.endswith(".asc"):
        return can.ASCWriter(path)
    if path.endswith(".log"):
        return can.CanutilsLogWriter(path)
    raise ConfigError(f"bus log {path}: use .log (candump) or .asc (Vector ASC)")


class CanRig:
    def __init__(self, cfg: CanRigConfig) -> None:
        self.cfg = cfg
        self.clock = Clock()
        self.sim: Simulator | None = None
        self.nodes: dict[str, Node] = {}
        self.memory: MemoryCanBus | None = None
        self._ports: list[CanPort] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._writer: Any = None
        self._gateway: CanGateway | None = None

    def port(self, name: str) -> CanPort:
        """A port on the rig's bus for somebody else (the master, a test)."""
        if self.cfg.bus == "memory":
            assert self.memory is not None
            p: CanPort = self.memory.port(name)
        else:
            p = PythonCanPort(can.Bus(interface=self.cfg.bus, channel=self.cfg.channel,
                                      receive_own_messages=False), name)
        self._ports.append(p)
        return p

    async def start(self) -> None:
        cfg = self.cfg
        # the simulator first: making it loads the compiled kernels (0.4 s on a cold
        # process), which must not fall between t0 and the nodes' first frames
        self.sim = Simulator(cfg.scenario, seed=cfg.seed, engine="scalar")
        self.t0 = self.clock.now()
        # the nodes share an in-process bus; on python-can it is joined to the real bus by
        # one gateway port, which also sees every frame there is to log
        self.memory = MemoryCanBus(cfg.channel)
        if cfg.bus != "memory":
            self._gateway = CanGateway(self.memory, PythonCanPort(
                can.Bus(interface=cfg.bus, channel=cfg.channel, receive_own_messages=False),
                "RIG"))
        if cfg.log:
            self._writer = open_writer(cfg.log)
            self.memory.loggers.append(self._writer)
        self._node_tasks: dict[str, asyncio.Task[None]] = {}
        world = SimBackend(self.sim, self.t0)
        for node in (DriveNode(world, self.t0, watchdog=cfg.watchdog),
                     NavNode(world, self.t0), SonarNode(world, self.t0)):
            self.nodes[node.name] = node
            runner = CanNodeRunner(node, self.memory.port(node.name), self.clock)
            task = asyncio.ensure_future(runner.run())
            self._node_tasks[node.name] = task
            self._tasks.append(task)

    def kill(self, node: str) -> None:
        """Fault injection: the node falls silent (no frames, no heartbeat)."""
        self._node_tasks[node].cancel()

    async def stop(self) -> None:
        for e in await cancel_and_wait(self._tasks):
            print(f"hil rig: a CAN node task had failed: {e!r}", file=sys.stderr)
        for p in self._ports:
            p.close()
        if self._gateway is not None:
            await self._gateway.close()
        if self._writer is not None:
            self._writer.stop()

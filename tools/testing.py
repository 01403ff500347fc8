"""Writing HIL tests against a master: everything the pytest plugin's fixtures hand out,
importable by name.

    from tools.testing import ScenarioBuilder, fault, is_stop, drives, ExpectTimeout

- ``ScenarioBuilder``: a scenario in code (obstacles, start, goal, sensor faults);
- ``LiveRig``: the boards in real time on ptys (or real ports), in a background thread;
  ``rig.com1.expect(...)`` waits with a budget; ``rig.truth()`` the true pose;
  ``rig.schedule([...])`` faults at moments;
- ``MasterProcess``: any master program, spawned on the rig's ports;
- ``run_virtual``: the rig and our master in one process on virtual time, every frame kept;
- ``fault(port, at, duration, **state)``: one scheduled fault;
- ``is_stop``/``drives``: predicates on ``board1.Command`` for waits.

docs/testing.md shows three complete tests.
"""

from __future__ import annotations

from tools.harness.builder import ScenarioBuilder
from tools.harness.closedloop import LoopRun, run_virtual
from tools.harness.masterproc import LiveRig, MasterProcess, our_master_cmd
from tools.harness.schedule import Fault, fault
from tools.harness.traffic import ExpectTimeout, PortLog, Seen, drives, is_stop

__all__ = ["ExpectTimeout", "Fault", "LiveRig", "LoopRun", "MasterProcess", "PortLog",
           "ScenarioBuilder", "Seen", "drives", "fault", "is_stop", "our_master_cmd",
           "run_virtual"]

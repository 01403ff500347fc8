from __future__ import annotations

import json
import os
import selectors
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
SHARED_VECTORS = Path(__file__).resolve().parents[2] / "shared" / "icd_vectors.json"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--soak", action="store_true", help="run long real-time soak tests")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # With pytest-xdist (-n 2, the README's command), every real-time test runs on one
    # worker, one after the other, while the other worker runs the virtual-time ones: two
    # timing tests never share the host, and each has a core (--dist loadgroup).
    for item in items:
        if "realtime" in item.keywords:
            item.add_marker(pytest.mark.xdist_group("realtime"))
    if config.getoption("--soak") or os.environ.get("HIL_SOAK"):
        return
    skip = pytest.mark.skip(reason="soak test: run with --soak or HIL_SOAK=1")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)


def pytest_asyncio_loop_factories(config, item):  # noqa: ANN001 - pytest-asyncio hook
    """Every async test runs on the select-based loop (precise timers, see protocols.link.clock)."""
    import asyncio

    return {"select": lambda: asyncio.SelectorEventLoop(selectors.SelectSelector())}


@pytest.fixture(scope="session")
def icd_vectors() -> dict:
    return json.loads((DATA / "icd_vectors.json").read_text())


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """numba's cache filled before any test spawns a master or a rig.  On a fresh clone a
    spawned master compiles its kernels in the background (master.kernels), and that
    compilation, on a 2-core host, split the tap test's replies on the wire in both its
    attempts (a clean-clone run in session 6); the second run of a process loads them
    from the cache in 0.2 s."""
    import master.kernels
    import sim.kernel

    master.kernels.warm_up()
    sim.kernel.warm_up()

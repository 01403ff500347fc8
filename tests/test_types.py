"""mypy in CI: strict on protocols/ and firmware_emu/ (pyproject's [tool.mypy]), basic on
the modules of the rest that are clean so far (the list only grows; see pyproject)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from .rigproc import ROOT

#: checked in basic mode: the test harness and the master suite
BASIC = ["tools/harness/live.py", "tools/harness/traffic.py", "tools/harness/schedule.py",
         "tools/harness/builder.py", "tools/conform/master.py", "tools/pytest_plugin.py",
         "tools/testing.py", "tools/cli/conform.py"]


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy not installed")
def test_mypy_strict_packages_and_clean_modules():
    p = subprocess.run([sys.executable, "-m", "mypy", "protocols", "firmware_emu", *BASIC],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-1000:]

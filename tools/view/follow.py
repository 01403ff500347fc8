"""``python -m tools.view.follow RUN_DIR``: the view's own process (``tools.view.live``).

Prints ``ready`` (and the web viewer's URL) on its first line once the recording is
open, follows the run folder until SIGTERM, finishes the recording and exits 0; in
``web`` mode it then keeps the viewer up until a second SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from protocols.errors import HilError


def main(argv: list[str] | None = None) -> int:
    from tools.view.live import MODES, Follower

    p = argparse.ArgumentParser(prog="python -m tools.view.follow")
    p.add_argument("folder", type=Path)
    p.add_argument("--mode", choices=[m for m in MODES if m != "save"], default="live")
    p.add_argument("--name", default="run")
    p.add_argument("--scenario")
    p.add_argument("--telemetry", type=Path)
    a = p.parse_args(argv)
    parent = os.getppid()
    try:
        scenario = None
        if a.scenario:
            from sim import load_scenario
            scenario = load_scenario(a.scenario)
        f = Follower(a.folder, a.mode, scenario, a.name, a.telemetry)
    except HilError as e:
        print(f"hil view: error: {e}", file=sys.stderr, flush=True)
        return 2
    done = threading.Event()

    def on_signal(_sig: int, _frame: object) -> None:
        (done if f.stop.is_set() else f.stop).set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    url = f.viewer.web_url
    print("ready" + (f" {url}" if url else ""), flush=True)
    f.run(parent)
    if a.mode == "web":
        done.wait()
        f.viewer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

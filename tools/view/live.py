"""``--view``: watch a run in Rerun while it runs, and keep its recording.

Three modes, each leaving ``recording.rrd`` in the run folder:

- ``live`` (``--view``): Rerun's native viewer, started by us on 127.0.0.1;
- ``web`` (``--view web``): Rerun's web viewer and its gRPC server, both bound to
  127.0.0.1 (the ``rerun`` command's ``--bind``: the SDK's own ``serve_grpc`` binds every
  interface), with the URL printed;
- ``save`` (``--view save``): the recording only, made from the run folder once the run
  is over: nothing runs beside the run, so its exchange and compute times do not move.

While a viewer watches, the logging runs in a process of its own (``tools.view.follow``,
at SCHED_IDLE) that polls the run folder's files every 0.1 s (``tools.harness.runfolder``) and
sends each poll's rows in columns: nothing is added to the 20 ms cycle but the
line-buffered telemetry writes.  Even so, on this 2-core machine the work beside the run
moves the exchange p99 by 0.6-1.8 ms (docs/architecture.md); ``save`` moves it by nothing
measurable.  Rerun is an optional extra: without it ``--view`` says how to install it and
the command exits 2.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from protocols.errors import ConfigError

MODES = ("live", "web", "save")
INSTALL = "pip install 'pc104-hil[view]'"
POLL_S = 0.1


def require_rerun(what: str = "--view") -> Any:
    try:
        import rerun
    except ImportError:
        raise ConfigError(f"{what} needs the viewer, an optional extra: {INSTALL}") from None
    return rerun


def check_mode(mode: str) -> None:
    """Before anything starts: the extra is there, and a native viewer has a display.
    Rerun is only looked for here, not imported: importing it starts its runtime's
    threads in the run's own process (measured: the exchange p99 rose by 0.6-2.5 ms)."""
    import importlib.util

    try:
        found = importlib.util.find_spec("rerun") is not None
    except (ImportError, ValueError):  # ValueError: sys.modules["rerun"] is None
        found = False
    if not found:
        raise ConfigError(f"--view needs the viewer, an optional extra: {INSTALL}")
    if mode == "live" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("--view: no display here for the native viewer; --view web serves "
                          "it to a browser on 127.0.0.1, --view save only records")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rerun_binary() -> str:
    """The viewer's own executable, shipped inside rerun-sdk (``python -m rerun`` is a
    wrapper around it that does not pass a terminate on)."""
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    import shutil
    found = shutil.which("rerun")
    if found is None:
        raise ConfigError(f"the viewer's executable is missing: {INSTALL}")
    return found


class Viewer:
    """The ``rerun`` executable, bound to 127.0.0.1, in a session of its own: a native
    viewer, or the web viewer with its gRPC server (``web``); ``grpc_url`` is where a
    recording streams to.  No file is handed to it: given one, the server spins a core
    at 100 % tailing it; ``send_file`` streams a recording's chunks instead."""

    def __init__(self, web: bool) -> None:
        self.port = _free_port()
        self.web_port = _free_port() if web else None
        cmd = [rerun_binary(), "--bind", "127.0.0.1", "--port", str(self.port)]
        if web:
            cmd += ["--serve-web", "--web-viewer-port", str(self.web_port)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, start_new_session=True)
        self.grpc_url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        self._wait_listening()

    @property
    def web_url(self) -> str | None:
        if self.web_port is None:
            return None
        return f"http://127.0.0.1:{self.web_port}/?url={self.grpc_url}"

    def _wait_listening(self, timeout_s: float = 15.0) -> None:
        end = time.monotonic() + timeout_s
        want = [self.port] + ([self.web_port] if self.web_port else [])
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                raise ConfigError(f"the viewer did not start: "
                                  f"{(err.strip().splitlines() or ['?'])[-1]}")
            if all(_listening(p) for p in want if p):
                return
            time.sleep(0.1)
        raise ConfigError(f"the viewer did not listen on 127.0.0.1:{self.port} within "
                          f"{timeout_s:.0f} s")

    def send_file(self, rrd: Path) -> None:
        """A recording file's chunks, and our layout, to the viewer."""
        rr = require_rerun()
        from rerun.chunk import RrdReader

        from tools.view.scene import blueprint

        reader = RrdReader(str(rrd))
        entry = reader.recordings()[0]
        rec = rr.RecordingStream(entry.application_id, recording_id=entry.recording_id)
        rec.connect_grpc(self.grpc_url, default_blueprint=blueprint())
        rec.send_chunks(reader.stream(store=entry))
        rec.flush()
        rec.disconnect()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if self.proc.stderr:
            self.proc.stderr.close()


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def open_recording(folder: Path, mode: str, name: str) -> tuple[Any, Viewer]:
    """A recording stream writing ``folder/recording.rrd`` and streaming to a viewer we
    start (``live`` or ``web``; ``save`` never follows a run: ``scene.record``)."""
    rr = require_rerun()
    from tools.view.scene import blueprint

    rec = rr.RecordingStream("pc104-hil", recording_id=f"{name}-{folder.name}")
    viewer = Viewer(web=mode == "web")
    rec.set_sinks(rr.FileSink(str(folder / "recording.rrd")), rr.GrpcSink(viewer.grpc_url),
                  default_blueprint=blueprint())
    rec.send_recording_name(name)
    return rec, viewer


class Follower:
    """In the follower process: follows a run folder into a recording until told to
    stop (SIGTERM, or the parent gone), then reads what is left, draws the last paths and
    flushes.  In ``web`` mode the viewer then stays up until SIGINT or SIGTERM again."""

    def __init__(self, folder: Path, mode: str, scenario: Any | None, name: str,
                 telemetry: Path | None = None) -> None:
        from tools.harness.runfolder import RunFolder
        from tools.view.scene import Scene

        self.folder, self.mode = folder, mode
        self.rec, self.viewer = open_recording(folder, mode, name)
        self.scene = Scene(self.rec, scenario)
        self.source = RunFolder(folder, telemetry)
        self.stop = threading.Event()

    def run(self, parent: int) -> None:
        while not self.stop.wait(POLL_S):
            self.scene.add(*self.source.poll_all())
            if os.getppid() != parent:  # the run died without telling us
                break
        self.scene.add(*self.source.poll_all())
        self.scene.finish()
        self.rec.flush()
        self.rec.disconnect()


class LiveView:
    """The run's side: starts the follower (``python -m tools.view.follow``) in a process
    of its own, at a lower priority, so that the logging shares neither the master's
    interpreter lock nor its scheduling class; ``stop`` waits for the recording."""

    def __init__(self, folder: Path, mode: str, scenario_source: str | None, name: str,
                 telemetry: Path | None = None) -> None:
        self.folder, self.mode = folder, mode
        self.scenario_source, self.name, self.telemetry = scenario_source, name, telemetry
        self.url: str | None = None
        self.proc: subprocess.Popen | None = None
        if mode == "save":
            return  # made at the end, from the folder (``stop``)
        from protocols.link.spawn import child_env

        cmd = [sys.executable, "-m", "tools.view.follow", str(folder), "--mode", mode,
               "--name", name]
        if scenario_source:
            cmd += ["--scenario", scenario_source]
        if telemetry is not None:
            cmd += ["--telemetry", str(telemetry)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True,
                                     env=child_env(),
                                     preexec_fn=_background)
        line = self.proc.stdout.readline().strip() if self.proc.stdout else ""
        if not line.startswith("ready"):
            err = self.proc.stderr.read().strip() if self.proc.stderr else ""
            self.proc.wait(5)
            raise ConfigError((err.splitlines() or ["the view did not start"])[-1]
                              .removeprefix("hil view: error: "))
        self.url = line.split(" ", 1)[1] if " " in line else None

    def stop(self) -> Path | None:
        """Ends the following and waits for the recording; None (and a line on stderr)
        when the follower failed."""
        import signal

        if self.proc is None:
            return self._save()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        if self.mode == "web" and self.proc.poll() is None:
            print(f"hil: the viewer stays at {self.url} until Ctrl-C", file=sys.stderr,
                  flush=True)
            try:
                self.proc.wait()
            except KeyboardInterrupt:
                self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        err = self.proc.stderr.read().strip() if self.proc.stderr else ""
        if self.proc.returncode != 0:
            print(f"hil: the view failed: {(err.splitlines() or ['?'])[-1]}", file=sys.stderr)
            return None
        return self.folder / "recording.rrd"

    def _save(self) -> Path | None:
        require_rerun()
        from tools.view.scene import record

        scenario = None
        if self.scenario_source:
            from sim import load_scenario
            scenario = load_scenario(self.scenario_source)
        out = self.folder / "recording.rrd"
        try:
            record(self.folder, out, scenario, self.name, f"{self.name}-{self.folder.name}",
                   self.telemetry)
        except Exception as e:  # noqa: BLE001 - the run's own results are written already
            print(f"hil: the recording failed: {type(e).__name__}: {e}", file=sys.stderr)
            return None
        return out


def _background() -> None:
    """The follower's scheduling: SCHED_IDLE, it runs only on a core nobody else wants.
    (It is not enough on this 2-core machine: the exchange p99 still rose by 0.6-1.8 ms
    while a viewer watched, against 0.7-2.4 ms at nice 10; docs/architecture.md.)"""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


def view_folder(mode: str, given: str | None, new_folder: Any, file_name: str
                ) -> tuple[Path, str]:
    """For ``--view`` on a command whose files can go anywhere: checks the mode, then the
    folder the view follows (the one ``given`` names a file in, or ``new_folder()``) and
    the file's path there."""
    check_mode(mode)
    if given:
        return Path(given).resolve().parent, given
    folder = new_folder()
    return folder, str(folder / file_name)


def add_view_argument(p: Any) -> None:
    p.add_argument("--view", nargs="?", const="live", choices=MODES, metavar="MODE",
                   help="watch the run in Rerun: the native viewer (--view), the web viewer "
                   "on 127.0.0.1 (--view web) or only a recording (--view save); every mode "
                   f"leaves recording.rrd in the run folder (needs {INSTALL})")

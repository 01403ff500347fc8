"""The CPython 3.11-3.13 interpreters this machine has, one per minor version (the newest
patch release): pyenv's versions, then python3.X on the PATH.  Prints one line per minor
version: ``3.12 /path/to/python`` or ``3.12 -`` where none was found."""

import glob
import os
import shutil
import subprocess

MINORS = ("3.11", "3.12", "3.13")


def pyenv_root() -> str | None:
    try:
        return subprocess.run(["pyenv", "root"], capture_output=True, text=True,
                              timeout=20).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("PYENV_ROOT") or os.path.expanduser("~/.pyenv")


def newest(paths: list[str]) -> str | None:
    def key(p: str) -> tuple[int, ...]:
        v = os.path.basename(os.path.dirname(os.path.dirname(p)))
        return tuple(int(x) for x in v.split(".") if x.isdigit())
    paths = [p for p in paths if os.access(p, os.X_OK)]
    return max(paths, key=key) if paths else None


root = pyenv_root()
for minor in MINORS:
    found = None
    if root:
        found = newest(glob.glob(os.path.join(root, "versions", f"{minor}.*", "bin", "python")))
    found = found or shutil.which(f"python{minor}")
    print(minor, found or "-")

"""``--links DIR``: symbolic links to the ports a command serves, removed when it stops."""

from __future__ import annotations

import contextlib
from pathlib import Path

from protocols.errors import ConfigError


def check_links_dir(d: str) -> None:
    """Create DIR if needed; a usage error if it cannot be written (before anything starts)."""
    import os
    path = Path(d)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--links {d}: {e.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"--links {d}: not writable")


def make_links(d: str | None, paths: dict[str, str | None]) -> list[Path]:
    """DIR/name -> path for every path that is a file system path."""
    made: list[Path] = []
    if not d:
        return made
    for name, target in paths.items():
        if not target or target.startswith(("memory:", "socket:")) or "://" in target:
            continue
        link = Path(d) / name
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        link.symlink_to(target)
        made.append(link)
    return made


def remove_links(made: list[Path]) -> None:
    for link in made:
        with contextlib.suppress(OSError):
            link.unlink()

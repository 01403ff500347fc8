"""Two ptys joined back to back by a thread: a serial cable between two programs, as
between a PC104 and a board on real ports.  Unlike one pty, closing one end tells the
other nothing (no EIO): a board that dies on it just goes quiet."""

from __future__ import annotations

import os
import select
import threading
import tty


class NullModem:
    def __init__(self) -> None:
        self._fds = [os.openpty(), os.openpty()]
        for _m, s in self._fds:
            tty.setraw(s)
        self.ends = tuple(os.ttyname(s) for _m, s in self._fds)
        self._stop = os.pipe()
        self._thread = threading.Thread(target=self._copy, daemon=True)

    def __enter__(self) -> NullModem:
        self._thread.start()
        return self

    def _copy(self) -> None:
        (a, _), (b, _) = self._fds
        peer = {a: b, b: a}
        while True:
            ready, _, _ = select.select([a, b, self._stop[0]], [], [])
            if self._stop[0] in ready:
                return
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:  # nobody holds that end at the moment
                    continue
                if data:
                    os.write(peer[fd], data)

    def __exit__(self, *exc: object) -> None:
        os.write(self._stop[1], b"x")
        self._thread.join(5)
        for m, s in self._fds:
            os.close(m)
            os.close(s)
        os.close(self._stop[0])
        os.close(self._stop[1])

"""A stand-alone wire client written from the ICD alone: no project imports.

Run as a separate process so that its reads are not delayed by the
emulator's event loop.  It writes a request, reads the reply byte by byte
with time.monotonic() stamps (system-wide, comparable across processes) and
prints one JSON object per round.

    python wire_client.py PATH REQUEST_HEX REPLY_LEN ROUNDS GAP_S
"""

import json
import os
import select
import sys
import termios
import time
import tty


def main() -> None:
    path, req_hex, n_rep, rounds, gap = sys.argv[1:6]
    req, n_rep, rounds, gap = bytes.fromhex(req_hex), int(n_rep), int(rounds), float(gap)
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
    except (AttributeError, PermissionError, OSError):
        pass
    out = []
    for _ in range(rounds):
        t_req = time.monotonic()
        os.write(fd, req)
        data, stamps = b"", []
        deadline = t_req + 0.5
        # block in select(), never busy-poll: at SCHED_FIFO a spinning reader starved the
        # kernel's pty worker on its CPU until RT throttling stepped in (the first byte
        # written reached the emulator 80-190 ms late, sometimes past 500 ms).  A wake
        # from select() is a little late, which only makes the emulator look slower,
        # never faster than the wire
        while len(data) < n_rep:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            if not select.select([fd], [], [], left)[0]:
                continue
            try:
                chunk = os.read(fd, 64)
            except BlockingIOError:
                continue
            now = time.monotonic()
            data += chunk
            stamps += [now] * len(chunk)
        out.append({"t_req": t_req, "stamps": stamps, "data": data.hex()})
        time.sleep(gap)
    os.close(fd)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

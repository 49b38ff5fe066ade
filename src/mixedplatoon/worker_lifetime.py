"""Worker processes that end with the command that started them, even after a kill -9.

- Process-pool workers call :func:`die_with_parent` first: on Linux the kernel sends them
  SIGKILL when their parent dies (prctl PR_SET_PDEATHSIG, through ctypes), and on every OS a
  watchdog thread ends them within ~0.5 s of their parent's pid going away.
- A local Ray cluster (``--ray-address local``) starts gcs_server, raylet and agents under the
  driver; Ray ends most of them with the driver, but its dashboard and runtime-env agents stay
  (measured: both still alive 50 s after a kill -9 of the driver, Ray 2.61). The driver starts
  a small reaper process first (:func:`local_ray_reaper`) that snapshots the driver's
  descendants every 0.5 s and kills the last snapshot and their children as soon as the
  driver's end of its stdin pipe closes without the word ``done``, i.e. when the driver dies.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
WATCH_PERIOD_S = 0.5
ORPHAN_EXIT_CODE = 70


def _watch_parent(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:
            os._exit(ORPHAN_EXIT_CODE)  # no cleanup: the parent that wanted results is gone
        time.sleep(WATCH_PERIOD_S)


def die_with_parent(parent_pid: int) -> None:
    """Pool-worker initializer: end this process when ``parent_pid`` (its parent) dies."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - an exotic libc
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(ORPHAN_EXIT_CODE)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True,
                     name="parent-watchdog").start()


# The reaper runs as `python -c` so that it needs nothing but the standard library.
_REAPER = r"""
import os, select, signal, sys, time

driver = int(sys.argv[1])
period = float(sys.argv[2])


def table():
    kids, start = {}, {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        kids.setdefault(int(fields[1]), []).append(int(d))
        start[int(d)] = fields[19]
    return kids, start


def descendants(roots, kids):
    seen, todo = set(), list(roots)
    while todo:
        p = todo.pop()
        if p in seen or p == os.getpid():
            continue
        seen.add(p)
        todo.extend(kids.get(p, []))
    return seen


snapshot = {}
buf = b""
while True:
    kids, start = table()
    snapshot = {p: start.get(p) for p in descendants([driver], kids) if p != driver}
    ready, _, _ = select.select([sys.stdin], [], [], period)
    if ready:
        chunk = os.read(sys.stdin.fileno(), 64)
        buf += chunk
        if b"done" in buf:
            sys.exit(0)
        if not chunk:
            break
kids, start = table()
alive = [p for p, s in snapshot.items() if s is not None and start.get(p) == s]
for p in descendants(alive, kids):
    try:
        os.kill(p, signal.SIGKILL)
    except OSError:
        pass
"""


class _Reaper:
    def __init__(self, proc: subprocess.Popen | None):
        self.proc = proc

    def release(self) -> None:
        """The driver ended normally: tell the reaper to leave everything alone."""
        if self.proc is None or self.proc.stdin is None:
            return
        try:
            self.proc.stdin.write(b"done\n")
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):  # pragma: no cover
            self.proc.kill()


def local_ray_reaper() -> _Reaper:
    """Start the reaper of a local Ray cluster started by this process (Linux: /proc)."""
    if not sys.platform.startswith("linux"):  # pragma: no cover
        return _Reaper(None)
    proc = subprocess.Popen([sys.executable, "-c", _REAPER, str(os.getpid()),
                             str(WATCH_PERIOD_S)], stdin=subprocess.PIPE,
                            start_new_session=True, close_fds=True)
    return _Reaper(proc)

"""Keep a process running: `handsplice serve` keeps its worker and webhook processes, and
`handsplice worker -n N` its N workers. One that dies while nobody asked it to stop (the OOM
killer, a SIGKILL, a crash) is started again; one that keeps dying young waits longer each time,
so a broken set-up (Redis refusing us, a bad config) logs once in a while instead of spinning."""

from __future__ import annotations

import ctypes
import logging
import os
import time
from typing import Callable, Generic, TypeVar

log = logging.getLogger("handsplice.supervise")

P = TypeVar("P")

PR_SET_PDEATHSIG = 1
YOUNG_S = 10.0  # a process that dies sooner than this after starting counts as failing to start
MAX_BACKOFF_S = 30.0


class Supervised(Generic[P]):
    """One process slot: `start()` makes the process, `exit_code(p)` is None while it runs."""

    def __init__(self, name: str, start: Callable[[], P], exit_code: Callable[[P], int | None]):
        self.name, self._start, self._exit_code = name, start, exit_code
        self.process: P = start()
        self.started_at = time.monotonic()
        self.restarts = 0
        self._young_deaths = 0
        self._due: float | None = None  # when a dead process is started again

    def running(self) -> bool:
        return self._exit_code(self.process) is None

    def check(self) -> bool:
        """Start the process again if it died (after its backoff). True if it is running now."""
        code = self._exit_code(self.process)
        if code is None:
            return True
        now = time.monotonic()
        if self._due is None:
            young = now - self.started_at < YOUNG_S
            self._young_deaths = self._young_deaths + 1 if young else 0
            wait = min(MAX_BACKOFF_S, 2.0 ** (self._young_deaths - 1)) if self._young_deaths else 0.0
            log.warning("%s exited unexpectedly (exit code %s); starting it again in %.0f s", self.name, code, wait)
            self._due = now + wait
        if now < self._due:
            return False
        self.process = self._start()
        self.started_at, self._due = time.monotonic(), None
        self.restarts += 1
        log.warning("%s started again (restart %d)", self.name, self.restarts)
        return True


def die_with(parent_pid: int, sig: int) -> None:
    """In a child: get `sig` when the parent dies (Linux), so nothing runs on unsupervised: a
    work horse holding a lease nobody renews, workers beside a restarted parent's, a scheduler
    holding a dead worker's Redis sockets, anything `serve` started after it is gone."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, sig)
    except OSError:
        return
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

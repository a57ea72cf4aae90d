"""Process hygiene of a run: workers die with their parent, SIGTERM stops a run like Ctrl-C.

- :func:`die_with_parent` (Linux ``PR_SET_PDEATHSIG``): a worker gets SIGKILL when the process that started it
  dies, so a killed ``bench run`` leaves no worker writing shards behind it.
- :func:`sigterm_as_interrupt`: inside it a SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``) in the
  main thread; the runner stops its workers, keeps the finished shards and the CLI exits 143.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import sys
import threading

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
SIGTERM_EXIT_STATUS = 128 + signal.SIGTERM  # 143


class Terminated(KeyboardInterrupt):
    """The run received SIGTERM (finished shards are kept; rerunning resumes)."""


def die_with_parent(parent_pid: int) -> bool:
    """Ask the kernel to SIGKILL this process when its parent dies; exit at once if it already has.

    Returns False where the platform has no ``prctl`` (then only the pool's own shutdown stops workers).
    """
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    return True


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block a SIGTERM raises :class:`Terminated` in the main thread (no-op in other threads)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, _frame):
        raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def terminated_status(command: str, body, kept: str = "finished files are kept") -> int:
    """``body()`` with SIGTERM raising :class:`Terminated`; on SIGTERM one line on stderr and
    :data:`SIGTERM_EXIT_STATUS` (Ctrl-C is the CLI's: 130). Locks taken inside ``body`` are released on the way
    out, and children started with :func:`die_with_parent` or killed in ``finally`` blocks die with it."""
    with sigterm_as_interrupt():
        try:
            return body()
        except Terminated:
            log.warning(f"bench {command}: terminated (SIGTERM); {kept}")
            return SIGTERM_EXIT_STATUS

"""Process hygiene of a programme run: stop requests on signals, and workers that die with their parent.

Ctrl-C or SIGTERM asks the run to stop: the handler (:class:`StopRequest`) only records the request,
and the scheduler acts on it at the next safe point (``paths.runner``'s module docstring). Pool
workers die with the scheduling process however it ends (:func:`die_with_parent`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1   # linux/prctl.h


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM asked the run to stop; raised at a safe point (module docstring)."""


class StopRequest:
    """Signal handler that records a stop request; :meth:`check` raises :class:`Interrupted` at a safe point.

    A second signal raises ``KeyboardInterrupt`` at once, wherever the program is.
    """

    def __init__(self):
        self.signum = None

    def __call__(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt(f"{signal.Signals(signum).name} again: stopping at once")
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(signal.Signals(self.signum).name)


@contextlib.contextmanager
def stop_on_signals():
    """A :class:`StopRequest` installed for SIGINT and SIGTERM (main thread only) for the ``with`` block."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)



def _thread_progress_lock() -> None:
    """Give tqdm a thread lock in a pool worker. Its default lock holds a multiprocessing RLock, a POSIX
    named semaphore that a worker stopped by the scheduler (SIGTERM, SIGKILL) never unlinks, so the
    resource tracker warned of a leaked semaphore after every interrupted run. A worker's progress bars
    are its own (they report through the queue): a thread lock is enough."""
    from tqdm import tqdm
    tqdm.set_lock(threading.RLock())


def die_with_parent(parent: int) -> None:
    """End this process when process ``parent`` ends, however it ends (SIGKILL included).

    Linux: the kernel sends SIGKILL on the parent's death (``prctl(PR_SET_PDEATHSIG)``; the pool's
    processes are started by the scheduler's main thread, whose end is the process's end).
    Everywhere: a daemon thread checks every 0.5 s that the parent is still this process's parent.
    """
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):   # no prctl: the watchdog below still works
            pass
    if os.getppid() != parent:   # the parent died before the line above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)
    threading.Thread(target=watch, name="dem-lab-parent-watchdog", daemon=True).start()


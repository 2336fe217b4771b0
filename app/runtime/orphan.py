"""A helper process that ends with its parent: `exit_with_parent(pid)` as a process pool's initializer.

A worker of the web server (the pre-flight worker) must not outlive a server killed with SIGKILL, which
runs no clean-up: a thread of the worker checks every PARENT_POLL_S that its parent is still the one
that started it, and ends the process at once when it is not (it was re-parented).
"""

import os
import threading
import time

PARENT_POLL_S = 0.5
"""How often the worker checks its parent, s."""


def _watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # no clean-up to wait for: the parent that asked for the work is gone


def exit_with_parent(parent_pid: int) -> None:
    """Start the watcher thread in this (worker) process; parent_pid is the parent's os.getpid()."""
    threading.Thread(target=_watch, args=(parent_pid,), name="hmcl-parent-watch", daemon=True).start()

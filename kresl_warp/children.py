"""Helper processes that end with the process that started them.

``kresl eval --jobs`` runs its parts as child processes, and the MPC solves its QPs in a pool of
worker processes. A parent that is killed outright (SIGKILL, an out-of-memory kill) runs no clean-up,
so each child watches for it itself: :func:`exit_with_parent` starts a thread that ends the process
once its parent is gone (it is then adopted by another process, so ``os.getppid()`` changes).
"""

from __future__ import annotations

import os
import threading
import time

POLL_S = 1.0
"""How often a child looks for its parent [s]."""

PARENT_ENV = "KRESL_PARENT_PID"
"""Environment variable through which a parent names itself to the children it starts."""

_watching = False
"""Whether this process already watches its parent."""


def exit_with_parent(parent: int | None = None, poll_s: float = POLL_S) -> None:
    """End this process (exit code 1, no clean-up) within ``poll_s`` of the end of its parent,
    the process ``parent`` (default: :data:`PARENT_ENV`'s, else the current parent). Naming the
    parent covers one that ended while this process was still starting, before it got here. Call
    it once, early, in a child process; a second call does nothing."""
    global _watching
    if _watching:
        return
    _watching = True
    if parent is None:
        parent = int(os.environ.get(PARENT_ENV) or os.getppid())

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()

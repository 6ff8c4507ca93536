"""The geometry's worker threads: one pool of as many threads as the machine has cores (at most
two), shared by the many-column solves (sparse_solve.py), the split crossing searches
(intersections.py) and the transfer's right-hand side (deformation_transfer.py), whose compiled
work lets go of the GIL.  A forked child (a batch worker) has none of its parent's threads: it
starts its own pool when it needs one."""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

CORES = max(1, min(2, os.cpu_count() or 1))

_POOL: ThreadPoolExecutor | None = None
_LOCK = threading.Lock()


def _forget_pool() -> None:
    global _POOL, _LOCK
    _POOL, _LOCK = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_pool)


def worker_pool() -> ThreadPoolExecutor:
    """The process's pool of :data:`CORES` threads, started on first use.  Its tasks must not
    wait on other tasks of the pool (none does: each is one solve, one half of a search or one
    half of the transfer's right-hand side)."""
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=CORES, thread_name_prefix="toonface-geom")
        return _POOL

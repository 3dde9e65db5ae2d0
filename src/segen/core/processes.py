"""Worker processes: when a pool may fork this process instead of spawning interpreters.

A forked worker starts at once with everything this process has loaded (segen's
compiled kernels among it); a spawned one is a fresh interpreter that imports segen and
loads the kernels from numba's cache, about a second. Forking is safe only where it is
the platform's way (Linux) and no other thread runs: a child forked while another
thread holds a lock can wait on that lock forever.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

__all__ = ["fork_is_safe", "pool_context"]


def fork_is_safe(jobs: int) -> bool:
    """Whether ``jobs`` workers may be forked from this process (Linux, one thread)."""
    return jobs > 1 and sys.platform.startswith("linux") and threading.active_count() == 1


def pool_context(jobs: int) -> Any:
    """The ``multiprocessing`` context for ``jobs`` workers: fork where safe, else spawn."""
    import multiprocessing

    return multiprocessing.get_context("fork" if fork_is_safe(jobs) else "spawn")

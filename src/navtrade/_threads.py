"""The package's thread pool for numpy work that releases the GIL (the noise draws, the
envelope's quantiles): one thread per core, started once per process."""

import functools
import os
from concurrent.futures import ThreadPoolExecutor


def pool() -> ThreadPoolExecutor:
    """This process's pool (a forked child has none of its parent's threads: its own)."""
    return _pool(os.getpid())


@functools.cache
def _pool(pid: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(os.cpu_count() or 1, thread_name_prefix="navtrade")

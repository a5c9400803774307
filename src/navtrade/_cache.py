"""The package's one cache: memoized functions, each bounded in bytes.

Sweeps and root finding evaluate the same truth, free INS, VO filter stage, gain
sequences and random draws for many cells; caching them is what makes a sweep cell
cost a filter pass. A cached function's key is its arguments, bound to its signature
(so ``f(a, b=1)`` and ``f(a, 1)`` are one entry): frozen config sub-models, frozen
dataclasses, numbers, strings, tuples, and small integer arrays (run indices), which
are keyed by their dtype, shape and bytes. A function reads nothing but its
arguments, so no key can miss a setting it depends on.

Cached arrays are made read-only so no caller can change them for the others. Each
cache evicts its least recently used entries beyond its byte bound (the arrays of a
result, counted through tuples, lists, dicts and dataclasses, plus
:data:`ENTRY_OVERHEAD_BYTES` per entry). The caches of per-run arrays (``per_run``: the
free-INS errors, VO stages and random draws of a chunk of runs) together keep at most
:data:`TOTAL_MAX_BYTES`, the least recently used entry of any of them going first, so a
long ``evaluate`` leaves a bounded amount behind whatever its run count; the caches of
run-independent results (truth, lincov rows, gains, covariance schedules) are bounded by
their own ``max_bytes`` only, because root finding over them needs them whole (a 32 MB
budget for all made lincov's critical time 9x slower). A cache's newest entry is always kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import itertools
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from typing import Any, TypeVar

import numpy as np

ENTRY_OVERHEAD_BYTES = 1024
"""Bytes counted per entry besides its arrays (key, Python objects): bounds the count of small entries."""
DEFAULT_MAX_BYTES = 256 * 2**20
TOTAL_MAX_BYTES = 32 * 2**20
"""All ``per_run`` caches together: bounds what a long ``evaluate`` leaves behind
(docs/performance.md, memory); the entries root finding reuses at the default run counts
are a few MB each."""
_total_max_bytes = TOTAL_MAX_BYTES  # the budget in force (:func:`total_budget` raises it for a block)
_LOCK = threading.Lock()  # one for all caches: eviction crosses them
_CLOCK = itertools.count()

F = TypeVar("F", bound=Callable[..., Any])
_CACHES: list[_Cache] = []


def _key_part(value: Any) -> Hashable:
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (list, tuple)):
        return (type(value).__name__,) + tuple(_key_part(v) for v in value)
    return value


def _walk(value: Any, seen: set[int]) -> tuple[int, list[np.ndarray]]:
    """Bytes of the arrays inside ``value`` and the arrays themselves (each counted once)."""
    if id(value) in seen:
        return 0, []
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        return value.nbytes, [value]
    if isinstance(value, (list, tuple)):
        items = value
    elif isinstance(value, dict):
        items = list(value.values())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        items = [getattr(value, f.name) for f in dataclasses.fields(value)]
    else:
        return 0, []
    total, arrays = 0, []
    for item in items:
        size, found = _walk(item, seen)
        total += size
        arrays += found
    return total, arrays


class _Cache:
    def __init__(self, name: str, max_bytes: int, per_run: bool = False):
        self.name = name
        self.max_bytes = max_bytes
        self.per_run = per_run
        self.hits = self.misses = 0
        self._items: OrderedDict[Hashable, list] = OrderedDict()  # key -> [value, size, last use]
        self._bytes = 0

    def get(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        with _LOCK:
            if key in self._items:
                self._items.move_to_end(key)
                entry = self._items[key]
                entry[2] = next(_CLOCK)
                self.hits += 1
                return entry[0]
        value = compute()
        size, arrays = _walk(value, set())
        for array in arrays:
            array.flags.writeable = False
        size += ENTRY_OVERHEAD_BYTES
        with _LOCK:
            self.misses += 1
            if key not in self._items:
                self._items[key] = [value, size, next(_CLOCK)]
                self._bytes += size
            while len(self._items) > 1 and self._bytes > self.max_bytes:
                self._drop_oldest()
            _evict_total()
        return value

    def __contains__(self, key: Hashable) -> bool:
        with _LOCK:
            return key in self._items

    def put(self, key: Hashable, value: Any) -> Any:
        """Store a result computed elsewhere (several at once, e.g. :func:`navtrade.fusion.eskf.schedules`):
        what :meth:`get` returns for ``key`` from now on (an entry already there is kept)."""
        return self.get(key, lambda: value)

    def _drop_oldest(self) -> None:
        _, (_, dropped, _) = self._items.popitem(last=False)
        self._bytes -= dropped

    def clear(self) -> None:
        with _LOCK:
            self._items.clear()
            self._bytes = 0
            self.hits = self.misses = 0


def _evict_total() -> None:
    """Drop the least recently used entries of the ``per_run`` caches beyond the budget in force (under ``_LOCK``)."""
    per_run = [cache for cache in _CACHES if cache.per_run]
    total = sum(cache._bytes for cache in per_run)
    while total > _total_max_bytes:
        evictable = [cache for cache in per_run if len(cache._items) > 1]
        if not evictable:
            return
        oldest = min(evictable, key=lambda cache: next(iter(cache._items.values()))[2])
        before = oldest._bytes
        oldest._drop_oldest()
        total -= before - oldest._bytes


@contextlib.contextmanager
def total_budget(max_bytes: int) -> Iterator[None]:
    """Let the ``per_run`` caches together keep ``max_bytes`` inside the block, then evict
    back down to :data:`TOTAL_MAX_BYTES` (``navtrade reproduce``: root finding on 100 runs
    re-reads their free-INS errors and SM draws, ~40 MB, at every evaluation)."""
    global _total_max_bytes
    with _LOCK:
        saved, _total_max_bytes = _total_max_bytes, max_bytes
    try:
        yield
    finally:
        with _LOCK:
            _total_max_bytes = saved
            _evict_total()


def cached(max_bytes: int = DEFAULT_MAX_BYTES, per_run: bool = False) -> Callable[[F], F]:
    """Memoize a function on its arguments, keeping at most ``max_bytes`` of results
    (``per_run``: its results are arrays of a chunk of runs, which also share :data:`TOTAL_MAX_BYTES`).

    The wrapped function gains ``cache`` (its :class:`_Cache`: ``hits``, ``misses``,
    ``clear()``, ``key in cache``, ``put(key, value)``) and ``key(*args, **kwargs)`` (the
    key of a call); :func:`clear_caches` empties every cache at once.
    """

    def decorate(function: F) -> F:
        signature = inspect.signature(function)
        cache = _Cache(f"{function.__module__}.{function.__qualname__}", max_bytes, per_run)
        _CACHES.append(cache)

        every = len(signature.parameters)
        plain = all(p.kind is p.POSITIONAL_OR_KEYWORD for p in signature.parameters.values())

        def key(*args: Any, **kwargs: Any) -> Hashable:
            if plain and not kwargs and len(args) == every:  # what binding would give, without its cost
                return tuple(_key_part(v) for v in args)
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            return tuple(_key_part(v) for v in bound.arguments.values())

        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            return cache.get(key(*args, **kwargs), lambda: function(*args, **kwargs))

        wrapper.cache = cache  # type: ignore[attr-defined]
        wrapper.key = key  # type: ignore[attr-defined]
        return wrapper  # type: ignore[return-value]

    return decorate


def clear_caches() -> None:
    """Empty every cache of the package (benchmarks and tests that must recompute)."""
    for cache in _CACHES:
        cache.clear()

"""A small least-recently-used cache of arrays, bounded in bytes.

Sweeps and root finding evaluate the same free INS, VO filter stage and random
draws for many cells; caching them is what makes a sweep cell cost a filter pass.
Cached arrays are made read-only so no caller can change them for the others.
"""

from collections import OrderedDict
from collections.abc import Callable, Hashable

import numpy as np


class ArrayCache:
    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self._items: OrderedDict[Hashable, np.ndarray] = OrderedDict()

    def get(self, key: Hashable, compute: Callable[[], np.ndarray]) -> np.ndarray:
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = compute()
        value.flags.writeable = False
        self._items[key] = value
        while len(self._items) > 1 and sum(a.nbytes for a in self._items.values()) > self.max_bytes:
            self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        self._items.clear()

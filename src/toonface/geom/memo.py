"""The one cache of values computed from arrays that are never written in place (a template's
vertices, triangles and shapes): keyed by the arrays' identity, which is cheap where hashing
their content is not, and holding the arrays with the value so their ids cannot be reused while
the entry lives.  (What depends on a mesh's topology alone is cached by content instead:
geom/laplacian.py's ``topology_key``.)"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

_LOCK = threading.Lock()


def _forget_lock() -> None:
    """A forked child may inherit the lock held by a thread it does not have."""
    global _LOCK
    _LOCK = threading.Lock()


os.register_at_fork(after_in_child=_forget_lock)


class IdentityCache:
    """The last ``size`` values, each under the arrays (and any hashable ``extra``) it was
    computed from."""

    def __init__(self, size: int = 2):
        self._entries: OrderedDict = OrderedDict()
        self._size = size

    def lookup(self, arrays: Sequence, extra: Hashable = ()):
        """The value remembered for these very arrays, or None."""
        key = (tuple(id(a) for a in arrays), extra)
        with _LOCK:
            hit = self._entries.get(key)
            if hit is None or len(hit[0]) != len(arrays) or not all(a is b for a, b in zip(hit[0], arrays)):
                return None
            self._entries.move_to_end(key)
            return hit[1]

    def put(self, arrays: Sequence, value, extra: Hashable = ()):
        """``value`` remembered for ``arrays`` (the oldest entries dropped past ``size``)."""
        key = (tuple(id(a) for a in arrays), extra)
        with _LOCK:
            self._entries[key] = (tuple(arrays), value)
            self._entries.move_to_end(key)
            while len(self._entries) > self._size:
                self._entries.popitem(last=False)
        return value

    def get(self, arrays: Sequence, build: Callable, extra: Hashable = ()):
        """The value for ``arrays``, built by ``build()`` and remembered the first time."""
        value = self.lookup(arrays, extra)
        return value if value is not None else self.put(arrays, build(), extra)

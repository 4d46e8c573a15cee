"""Bind-time results memoized by the identity of the immutable arrays they were built from.

Node values are immutable, so a result computed from a mesh's read-only arrays stays valid while
those very arrays live. Entries hold weak references to them: a freed array (whose ``id`` may be
reused by another) makes its entry miss instead of answering for the wrong data.
"""
from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from typing import Callable, Hashable, Sequence


class IdentityMemo:
    """A small least-recently-used memo keyed by array identity plus plain values."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, arrays: Sequence, extra: tuple[Hashable, ...], build: Callable[[], object]):
        """The value memoized for ``arrays`` (by identity) and ``extra``, built once by ``build()``."""
        key = tuple(id(a) for a in arrays) + tuple(extra)
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and all(ref() is a for ref, a in zip(entry[0], arrays)):
                self._entries.move_to_end(key)
                return entry[1]
        value = build()
        try:
            refs = tuple(weakref.ref(a) for a in arrays)
        except TypeError:  # an array type without weak references: do not memoize
            return value
        with self._lock:
            self._entries[key] = (refs, value)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return value

"""The one cache policy: small, bounded, least-recently-used, keyed on values.

Scene geometry, compiled fits and traced fits are cached so that repeated fits reuse
them. Keys are the values that decide the entry (a scene's numbers, a model's type,
shapes), never the identity of an object that can be collected and its id reused.
Reading a scene's numbers back from JAX arrays costs more than a fast fit can spare,
so `value_key` remembers the key per live object through a weak reference, which
forgets it when the object is collected.
"""

import collections
import weakref

import jax
import numpy as np


class BoundedCache:
    """A mapping of at most `size` entries; the least recently used goes first."""

    def __init__(self, size: int):
        self.size = size
        self._entries: collections.OrderedDict = collections.OrderedDict()

    def get(self, key, make):
        """The entry for `key`, made by `make()` when there is none."""
        try:
            value = self._entries.pop(key)
        except KeyError:
            value = make()
        self._entries[key] = value
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


_KEYS: dict = {}  # id -> (weak reference, key), only while the object lives
_KEYS_SIZE = 64


def value_key(tree):
    """A hashable key of a pytree's structure and values (a scene, a solver's
    arrays), remembered while the object lives when its leaves cannot change."""
    entry = _KEYS.get(id(tree))
    if entry is not None and entry[0]() is tree:
        return entry[1]
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    key = treedef, tuple(tuple(np.asarray(leaf).ravel().tolist()) for leaf in leaves)
    if all(isinstance(leaf, (jax.Array, int, float)) for leaf in leaves):
        try:
            ref = weakref.ref(tree, lambda _, i=id(tree): _KEYS.pop(i, None))
        except TypeError:
            return key  # not weakly referenceable: computed each time
        if len(_KEYS) >= _KEYS_SIZE:
            _KEYS.pop(next(iter(_KEYS)))
        _KEYS[id(tree)] = (ref, key)
    return key


class IdentityCache:
    """What `make(x)` gives for at most `size` live immutable objects `x` (device
    arrays), by identity through weak references: an entry goes when its object
    is collected, so a reused id never returns another object's entry."""

    def __init__(self, size: int):
        self.size = size
        self._entries: collections.OrderedDict = collections.OrderedDict()

    def get(self, x, make):
        entry = self._entries.pop(id(x), None)
        if entry is None or entry[0]() is not x:
            try:
                ref = weakref.ref(x, lambda _, i=id(x): self._entries.pop(i, None))
            except TypeError:
                return make(x)
            entry = (ref, make(x))
        self._entries[id(x)] = entry
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return entry[1]

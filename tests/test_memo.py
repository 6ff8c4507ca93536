"""geom/memo.IdentityCache: the one cache of values computed from a template's arrays."""
import numpy as np

from toonface.geom.memo import IdentityCache


def test_identity_cache_keeps_values_for_the_very_arrays_only():
    cache = IdentityCache(size=2)
    a, b = np.arange(5.0), np.arange(5.0)
    built = []

    def build(x):
        built.append(x)
        return x.sum()

    assert cache.get([a], lambda: build(a)) == 10.0
    assert cache.get([a], lambda: build(a)) == 10.0 and len(built) == 1      # the same array: kept
    assert cache.get([b], lambda: build(b)) == 10.0 and len(built) == 2      # equal content, another array
    assert cache.get([a], lambda: build(a), extra="other") == 10.0 and len(built) == 3   # another key
    # two entries at most: the oldest (a, no extra) is gone
    assert cache.lookup([a]) is None and cache.lookup([b]) == 10.0
    assert cache.put([a, b], "pair") == "pair" and cache.lookup([a, b]) == "pair"
    assert cache.lookup([b, a]) is None

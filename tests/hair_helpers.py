"""Helpers the hair tests of every template share (tests/test_hair.py, tests/test_ict_rig.py)."""
from __future__ import annotations

import numpy as np


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.ascontiguousarray(np.unique(e, axis=0), dtype=np.int64)


class HairBodyCrossings:
    """Counts hair edges passing through a body triangle plus body edges through a hair
    triangle (the self-intersection finder's search, geom/crossing_search.crossing_pairs,
    between the two meshes; the topology's edges found once)."""

    def __init__(self, n_body: int, body_f: np.ndarray, hair_f: np.ndarray):
        self.n = n_body
        self.hf = np.ascontiguousarray(hair_f + n_body, dtype=np.int64)
        self.bf = np.ascontiguousarray(body_f, dtype=np.int64)
        self.he, self.be = _edges(self.hf), _edges(self.bf)

    def __call__(self, body_v: np.ndarray, hair_v: np.ndarray) -> int:
        from toonface.geom.crossing_search import crossing_pairs

        v = np.ascontiguousarray(np.concatenate([body_v, hair_v]), dtype=np.float64)
        size = 1.5 * float(np.median(np.linalg.norm(v[self.he[:, 0]] - v[self.he[:, 1]], axis=1)))
        return (len(np.unique(crossing_pairs(v, self.he, self.bf, size)))
                + len(np.unique(crossing_pairs(v, self.be, self.hf, size))))

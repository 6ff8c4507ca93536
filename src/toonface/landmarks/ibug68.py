"""The 68 iBUG points (300-W) as weighted mixes of MediaPipe's 478 landmarks.

The mixes are data (``toonface/data/ibug68_mediapipe.json``), not code."""
from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np


def detector_landmarks68(landmarks2d: np.ndarray, mixes: list | None = None) -> np.ndarray:
    """The raw-detector baseline: the iBUG-68 definitions (data/ibug68_mediapipe.json mixes, or
    ``mixes``) evaluated directly on detected MediaPipe points.  (478, >=2) -> (68, 2)."""
    pts = np.asarray(landmarks2d, float)[:, :2]
    return ibug68_mixing_matrix(mixes, len(pts)) @ pts


@lru_cache(maxsize=1)
def packaged_mixes() -> tuple:
    table = json.loads(resources.files("toonface").joinpath("data/ibug68_mediapipe.json").read_text())
    return tuple(tuple((int(i), float(w)) for i, w in mix) for mix in table["points"])


def ibug68_mixing_matrix(mixes: list | None = None, n_points: int = 478) -> np.ndarray:
    """(68, n_points) weights: each iBUG-68 point as a normalised mix of MediaPipe landmarks."""
    entries = packaged_mixes() if mixes is None else mixes
    mix = np.zeros((len(entries), n_points))
    for k, row in enumerate(entries):
        for idx, w in row:
            mix[k, int(idx)] += float(w)
    return mix / mix.sum(axis=1, keepdims=True)

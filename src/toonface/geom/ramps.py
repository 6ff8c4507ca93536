"""The smooth 0-to-1 ramp the stages that blend, fade and taper share (masks, texture layers,
skin weights, the hair's rim)."""
from __future__ import annotations

import numpy as np


def smoothstep(t):
    """``3 t^2 - 2 t^3`` of ``t`` clipped to [0, 1]: 0 at and below 0, 1 at and above 1, with zero
    slope at both ends (array or scalar in, the same out)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)

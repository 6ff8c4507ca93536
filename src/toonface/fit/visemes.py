"""The 15 Oculus (Meta) visemes as mixes of ARKit shapes, for lip-sync clients made for Ready
Player Me avatars (TalkingHead plays ``viseme_*`` morph targets by name).

Each viseme is a fixed, documented mix of ARKit weights (:data:`VISEMES`, with the reason for
each).  TalkingHead drives visemes at weights of about 0.6-0.9 and blends neighbours, so the
mixes are deliberately strong: the jaw amounts are about double what a mouth shape alone would
suggest (a throwaway prototype with naive amounts barely moved the mouth in TalkingHead).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from toonface.landmarks.topology import ARKIT_NAMES

# name -> (ARKit weights, why)
VISEMES: Mapping[str, tuple[Mapping[str, float], str]] = {
    "viseme_sil": ({}, "silence: the rest face"),
    "viseme_PP": ({"mouthPressLeft": 0.7, "mouthPressRight": 0.7, "mouthRollLower": 0.35, "mouthRollUpper": 0.1},
                  "p, b, m: both lips pressed together, jaw closed (mouthRollUpper at 0.25 passed the upper lip through the lower on MakeHuman)"),
    "viseme_FF": ({"mouthRollLower": 0.75, "mouthUpperUpLeft": 0.3, "mouthUpperUpRight": 0.3, "jawOpen": 0.12},
                  "f, v: the lower lip rolled in under the upper teeth, upper lip lifted off them"),
    "viseme_TH": ({"jawOpen": 0.3, "tongueOut": 0.45, "mouthUpperUpLeft": 0.15, "mouthUpperUpRight": 0.15},
                  "th: tongue tip out between slightly parted teeth (tongueOut at 0.55 pushed MakeHuman's tongue "
                  "through the lower lip: 32-71 crossings on 9 of 10 faces, none at 0.45; MakeHuman's tongueOut "
                  "now brings its own share of the lips' parting, templates/makehuman/tongue.py)"),
    "viseme_DD": ({"jawOpen": 0.35, "mouthStretchLeft": 0.2, "mouthStretchRight": 0.2, "mouthUpperUpLeft": 0.1,
                   "mouthUpperUpRight": 0.1},
                  "t, d: tongue on the ridge behind the teeth, jaw a little open, lips relaxed apart"),
    "viseme_kk": ({"jawOpen": 0.45, "mouthStretchLeft": 0.25, "mouthStretchRight": 0.25},
                  "k, g: back of the tongue raised, jaw open, lips slightly stretched"),
    "viseme_CH": ({"jawOpen": 0.25, "mouthFunnel": 0.6, "mouthShrugUpper": 0.2, "mouthUpperUpLeft": 0.2,
                   "mouthUpperUpRight": 0.2},
                  "ch, j, sh: lips pushed forward and flared, teeth nearly together"),
    "viseme_SS": ({"jawOpen": 0.12, "mouthStretchLeft": 0.4, "mouthStretchRight": 0.4, "mouthSmileLeft": 0.2,
                   "mouthSmileRight": 0.2, "mouthLowerDownLeft": 0.2, "mouthLowerDownRight": 0.2},
                  "s, z: teeth almost closed and showing, lips spread"),
    "viseme_nn": ({"jawOpen": 0.3, "mouthUpperUpLeft": 0.1, "mouthUpperUpRight": 0.1, "mouthStretchLeft": 0.1,
                   "mouthStretchRight": 0.1},
                  "n, l: tongue tip up behind the teeth, jaw a little open"),
    "viseme_RR": ({"jawOpen": 0.3, "mouthFunnel": 0.35, "mouthPucker": 0.3},
                  "r: lips rounded and a little forward, jaw part open"),
    "viseme_aa": ({"jawOpen": 0.85, "mouthLowerDownLeft": 0.3, "mouthLowerDownRight": 0.3, "mouthUpperUpLeft": 0.1,
                   "mouthUpperUpRight": 0.1},
                  "a (father): jaw wide open, the most open viseme"),
    "viseme_E": ({"jawOpen": 0.5, "mouthStretchLeft": 0.35, "mouthStretchRight": 0.35, "mouthSmileLeft": 0.3,
                  "mouthSmileRight": 0.3, "mouthLowerDownLeft": 0.3, "mouthLowerDownRight": 0.3},
                 "e (bed): jaw half open, lips spread wide"),
    "viseme_I": ({"jawOpen": 0.3, "mouthSmileLeft": 0.5, "mouthSmileRight": 0.5, "mouthStretchLeft": 0.3,
                  "mouthStretchRight": 0.3},
                 "i (see): jaw nearly closed, lips spread in a smile"),
    "viseme_O": ({"jawOpen": 0.6, "mouthFunnel": 0.7, "mouthPucker": 0.25},
                 "o (go): jaw open, lips rounded into a funnel"),
    "viseme_U": ({"jawOpen": 0.25, "mouthPucker": 0.9, "mouthFunnel": 0.4},
                 "u (blue): lips pushed forward into a small round opening"),
}
VISEME_NAMES = tuple(VISEMES)


def viseme_mixes() -> dict[str, dict[str, float]]:
    """Viseme name (``viseme_sil`` ... ``viseme_U``, Oculus order) -> ARKit name -> weight
    (copies; the reasons are in :data:`VISEMES`)."""
    return {name: dict(mix) for name, (mix, _) in VISEMES.items()}


def viseme_shapes(expressions: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The 15 visemes as (n, 3) displacements: each the weighted sum of the ARKit displacements
    (``expressions``: ARKit name -> (n, 3), same units as the result).  ``viseme_sil`` is zero.
    KeyError naming what is missing when a mix uses a shape ``expressions`` lacks."""
    if not expressions:
        raise KeyError("viseme_shapes needs the ARKit expressions (none given)")
    first = np.asarray(next(iter(expressions.values())))
    out = {}
    for name, mix in viseme_mixes().items():
        missing = sorted(set(mix) - set(expressions))
        if missing:
            raise KeyError(f"{name} mixes {', '.join(missing)}, which the expressions lack")
        unknown = sorted(set(mix) - set(ARKIT_NAMES))
        if unknown:
            raise KeyError(f"{name} mixes non-ARKit names {', '.join(unknown)}")
        total = np.zeros(first.shape, np.float64)
        for arkit, w in mix.items():
            total += w * np.asarray(expressions[arkit], np.float64)
        out[name] = total
    return out

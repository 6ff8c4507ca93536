"""The MakeHuman rig's ``part_lips`` step: tongueOut opens the mouth for the tongue it puts out.

MakeHuman's tongueOut face unit slides the tongue forward about 2 cm and leaves the lips and the
jaw shut, so the tongue passes through the closed lips (on every one of the 66 evaluation faces,
up to 134 crossings with the visible skin); ARKit's reference pose for tongueOut has the jaw a
little open and the tongue lying on the lower lip.  Moving the tongue alone cannot clear shut
lips, and pushing the lips off it crossed them through each other (thirteenth session).

So the step adds to tongueOut a parting of the lips made of MakeHuman's own sculpted units,
:data:`PARTING` (the lower lip drawn down, the jaw half open), scaled by the smallest factor of
:data:`SCALES` that leaves the tongue off the visible skin and the skin uncrossed in tongueOut
alone; where none does, the one with the fewest tongue crossings, if fewer than before.  The
teeth and the tongue move with the jaw in the parting as in jawOpen, so every mix with
tongueOut (viseme_TH) opens the mouth by its share.  Where even the widest parting leaves the
tongue crossing (a tongue as wide as a caricature's narrow mouth, through its corners), the
tongue alone is sized down, the largest of :data:`TONGUE_SIZES` that clears it (the teeth keep
the size teeth.py's ``seat_teeth`` gave them; this step runs after it), never so small that its
tip falls back behind the lower lip (:data:`TIP_OUT_M`: a smaller tongue clears any lips by not
coming out).
"""
from __future__ import annotations

import numpy as np

from toonface.geom.intersections import self_intersections
from toonface.templates.makehuman.lips import lip_arcs
from toonface.templates.makehuman.teeth import RigidSearch, scaled_rows
from toonface.types import FaceModel

SHAPE = "tongueOut"
TONGUE = "gums_tongue"             # the tongue's part (named for its texture island)
# the lips' parting added to tongueOut at factor 1: the lower lip down, the jaw half open
PARTING = {"mouthLowerDownLeft": 1.0, "mouthLowerDownRight": 1.0, "jawOpen": 0.5}
SCALES = (0.25, 0.5, 0.75, 1.0)    # the factors tried, smallest first
# where the widest parting leaves a tongue as wide as the mouth through its corners: the tongue's
# sizes tried, largest first (the teeth keep theirs)
TONGUE_SIZES = (0.95, 0.9, 0.85, 0.8, 0.75)
TIP_OUT_M = 0.001      # a sized tongue's tip still reaches this far past the lower lip's inner contour


def parting(expressions: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 3) the displacement of :data:`PARTING` at factor 1."""
    return sum(w * np.asarray(expressions[name], np.float64) for name, w in PARTING.items())


def part_lips(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray]
              ) -> tuple[np.ndarray, dict[str, np.ndarray], dict | None]:
    """The rig's ``part_lips`` step (module docstring): ``rest`` and the shapes with tongueOut
    given the parting that clears its tongue off the visible skin, and where the widest parting
    does not, the tongue sized down (:data:`TONGUE_SIZES`, about its centre, in the rest head and
    every shape: teeth.py's ``scaled_rows``).  The record (None where tongueOut's tongue crosses
    nothing, or nothing helps): the parting's factor, the tongue's size (1 where kept), its
    crossings with the visible skin before and after, and the skin's own crossings in tongueOut
    after."""
    if SHAPE not in expressions or TONGUE not in model.parts or any(n not in expressions for n in PARTING):
        return rest, expressions, None
    rest = np.asarray(rest, dtype=np.float64)
    shape = np.asarray(expressions[SHAPE], np.float64)
    posed = rest + shape
    search = RigidSearch(model, rest, parts=(TONGUE,), around=posed)     # the skin about the tongue out
    ids, tongue, skin = search.rows[0], search.rigid, search.skin

    def through(v: np.ndarray) -> int:
        """The tongue's crossings with the visible skin on the posed vertices ``v``."""
        return len(search.crossings(v)[0])

    before = through(posed)
    if not before:
        return rest, expressions, None
    still = len(self_intersections(rest, skin))     # the rest head's own, if any: no parting adds to them
    opening = parting(expressions)
    best = (before, None, shape, 0)
    for scale in SCALES:
        disp = shape + scale * opening
        own = len(self_intersections(rest + disp, skin))
        if own > still:
            continue            # the parting crossed the skin through itself: not this factor
        left = through(rest + disp)
        if left < best[0]:
            best = (left, scale, disp, own)
        if left == 0:
            break
    left, scale, disp, own = best
    if scale is None:
        return rest, expressions, None
    out = dict(expressions)
    out[SHAPE] = disp.astype(np.asarray(expressions[SHAPE]).dtype)
    size, out_rest = 1.0, rest
    arcs = lip_arcs(model)
    if left and arcs is not None:
        centre, lower = rest[tongue].mean(axis=0), arcs[1]
        for factor in TONGUE_SIZES:
            smaller_rest, smaller = scaled_rows(rest, out, [ids], centre, factor)
            posed = smaller_rest + np.asarray(smaller[SHAPE], np.float64)
            if posed[tongue, 2].max() - posed[lower, 2].max() < TIP_OUT_M:
                break           # smaller would put the tongue back behind the lips: not tongue out
            crossing = through(posed)
            if crossing < left:
                left, size, out_rest, best_shapes = crossing, factor, smaller_rest, smaller
            if crossing == 0:
                break
        if size < 1.0:
            out = best_shapes
    record = {"step": "part_lips", "shape": SHAPE, "scale": scale, "tongue_size": size,
              "tongue_crossings_before": before, "tongue_crossings_after": left, "skin_crossings_after": own}
    if arcs is not None:
        posed = out_rest + np.asarray(out[SHAPE], np.float64)
        record["tongue_tip_out_mm"] = round(float(posed[tongue, 2].max() - posed[arcs[1], 2].max()) * 1e3, 2)
    return out_rest, out, record

"""The 52 ARKit expression templates of the built-in template, authored in code.

The paper's templates were sculpted by artists; ours are built from handles on semantic vertex
groups (lid and lip contours, lip corners, brows, jaw, cheeks) moved by documented amounts, with
the rest of each shape's region following through a biharmonic fill (the same Laplacian
machinery as the fine stage: ``laplacian.solve_with_fixed`` on ``L^T L``) and everything outside
the region fixed.  Right-side shapes are exact mirrors of the left ones (the canonical mesh is
symmetric), so Left/Right pairs mirror each other by construction.

Directions are the subject's: ``Left`` is the subject's left, at +x in the model frame.
Amounts are in millimetres on the canonical face (153 mm wide, eye opening 6.7 mm high, mouth
49 mm wide).  Each shape records the FACS action unit it stands for.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from toonface.fit.eyes import fit_eyeball_sphere
from toonface.geom.laplacian import cached_bilaplacian, cached_laplacian, solve_with_fixed
from toonface.geom.mesh import mirror_map
from toonface.landmarks import topology as mpt
from toonface.types import FaceModel

MM = 0.001


@dataclass(frozen=True)
class ShapeSpec:
    """How one expression is authored: ``build(ctx) -> (handle ids, (k, 3) displacements,
    region mask (n,))``; ``au`` is the FACS action unit."""

    name: str
    au: str
    build: Callable


class Context:
    """Precomputed groups of the template used by the shape builders."""

    def __init__(self, model: FaceModel):
        self.model = model
        self.v = model.vertices
        self.n = len(self.v)
        self.face_width = float(np.ptp(self.v[:468, 0]))
        self.lap = cached_laplacian(self.n, model.faces)      # topology only: built once per template
        self.bilap = cached_bilaplacian(self.n, model.faces)

    @cached_property
    def mirror(self) -> np.ndarray:
        """(n,) each vertex's mirror vertex (the shape builders' Left -> Right)."""
        return mirror_map(self.v)

    # -- groups -----------------------------------------------------------------------------
    def arc(self, loop_name: str, a: int, b: int, through: int) -> np.ndarray:
        """Vertex ids of the part of an ordered loop from ``a`` to ``b`` that passes ``through``."""
        return loop_arc(self.model.parts[loop_name], a, b, through)

    def lids(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(upper, lower) lid arcs of the subject's ``side`` eye opening, corner to corner."""
        if side == "left":
            outer, inner, up, lo = mpt.LEFT_EYE_OUTER, mpt.LEFT_EYE_INNER, 386, 374
        else:
            outer, inner, up, lo = mpt.RIGHT_EYE_OUTER, mpt.RIGHT_EYE_INNER, 159, 145
        name = f"{side}_eye_opening"
        return self.arc(name, outer, inner, up), self.arc(name, outer, inner, lo)

    def lips(self) -> tuple[np.ndarray, np.ndarray]:
        """(upper, lower) arcs of the mouth opening (inner lip contour), corner to corner."""
        return (self.arc("mouth_opening", 78, 308, 13), self.arc("mouth_opening", 78, 308, 14))

    def within(self, centre: np.ndarray, radius: float) -> np.ndarray:
        return np.linalg.norm(self.v - centre, axis=1) < radius

    def falloff(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """(n,) smooth weights, 1 at ``centre`` falling to 0 at ``radius`` ((1 - d^2/r^2)^2)."""
        d2 = np.sum((self.v - centre) ** 2, axis=1) / radius ** 2
        return np.clip(1 - d2, 0, None) ** 2

    def eye_centre(self, side: str) -> np.ndarray:
        ids = mpt.LEFT_EYE if side == "left" else mpt.RIGHT_EYE
        return self.v[ids].mean(axis=0)

    def mouth_centre(self) -> np.ndarray:
        return self.v[mpt.INNER_LIPS].mean(axis=0)


def loop_arc(loop, a: int, b: int, through: int) -> np.ndarray:
    """Vertex ids of the part of an ordered loop from ``a`` to ``b`` that passes ``through``."""
    loop = list(loop)
    ia, ib = loop.index(a), loop.index(b)
    fwd = [loop[(ia + k) % len(loop)] for k in range(((ib - ia) % len(loop)) + 1)]
    if through in fwd:
        return np.array(fwd)
    return np.array([loop[(ia - k) % len(loop)] for k in range(((ia - ib) % len(loop)) + 1)])


def brush(ctx: Context, centre: np.ndarray, radius: float, disp_mm) -> tuple[np.ndarray, np.ndarray]:
    """Handles: every vertex inside ``radius / 2`` moves by ``disp`` times the falloff."""
    w = ctx.falloff(centre, radius)
    ids = np.flatnonzero(w > 0.5625)  # (1 - 1/4)^2: inside half the radius
    return ids, w[ids, None] * np.asarray(disp_mm, dtype=float) * MM


def combine(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Merge handle sets; where ids repeat, the later set wins."""
    out: dict[int, np.ndarray] = {}
    for ids, disp in parts:
        for i, d in zip(ids.tolist(), disp):
            out[i] = d
    ids = np.array(sorted(out), dtype=np.int64)
    return ids, np.array([out[i] for i in ids]).reshape(-1, 3)


def cavity_follows_lips(ctx: Context, ids: np.ndarray, disp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where a shape moves the mouth opening but says nothing of the cavity behind it, each
    cavity ring vertex takes the motion of the lip vertex it hangs from (so the thin cavity
    never folds); the cavity's tip takes their mean."""
    parts = ctx.model.parts
    if "mouth_bag" not in parts:
        return ids, disp
    loop, bag = parts["mouth_opening"], parts["mouth_bag"]
    known = dict(zip(ids.tolist(), disp))
    if not any(int(i) in known for i in loop) or any(int(i) in known for i in bag):
        return ids, disp
    loop_disp = np.array([known.get(int(i), np.zeros(3)) for i in loop])
    rings = (len(bag) - 1) // len(loop)
    bag_disp = np.vstack([np.tile(loop_disp, (rings, 1)), loop_disp.mean(axis=0)[None]])
    return combine((ids, disp), (bag, bag_disp))


def solve_shape(ctx: Context, ids: np.ndarray, disp: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Biharmonic fill: (n, 3) displacement equal to ``disp`` on the handles, 0 outside
    ``region``, as smooth as possible in between."""
    ids, disp = cavity_follows_lips(ctx, ids, disp)
    region = region.copy()
    region[ids] = True
    zero = np.flatnonzero(~region)
    fixed = np.concatenate([ids, zero])
    values = np.vstack([disp, np.zeros((len(zero), 3))])
    return solve_with_fixed(ctx.bilap, fixed, values)


# -- eyes -----------------------------------------------------------------------------------

def close_lips_handles(ctx: Context):
    """Handles that bring the inner lip contours together half way (the lips-closed rest pose
    of a face photographed with its mouth open).  Returns (ids, (k, 3) displacements, region)."""
    up, lo = ctx.lips()
    v = ctx.v
    order_l, order_u = np.argsort(v[lo, 0]), np.argsort(v[up, 0])
    lx, ly = v[lo, 0][order_l], v[lo, 1][order_l]
    ux, uy = v[up, 0][order_u], v[up, 1][order_u]

    def meet(ids):
        x = v[ids, 0]
        y = 0.5 * (np.interp(x, lx, ly) + np.interp(x, ux, uy))
        return np.column_stack([np.zeros(len(ids)), y - v[ids, 1], np.zeros(len(ids))])

    ids, disp = combine((up, meet(up)), (lo, meet(lo)))
    return ids, disp, _mouth_region(ctx, 45)


def lip_gap(ctx: Context, vertices: np.ndarray | None = None) -> tuple[float, float]:
    """(largest, smallest) vertical distance from the upper to the lower inner lip contour
    (metres) of ``vertices`` (default: the context's); a negative smallest gap means the lips
    cross."""
    up, lo = ctx.lips()
    v = ctx.v if vertices is None else vertices
    order_l = np.argsort(v[lo, 0])
    gap = v[up, 1] - np.interp(v[up, 0], v[lo, 0][order_l], v[lo, 1][order_l])
    x = v[up, 0]
    middle = np.abs(x - 0.5 * (x.min() + x.max())) < 0.35 * np.ptp(x)   # the corners always meet
    return float(gap.max()), float(gap[middle].min())


def _lid_meeting(ctx: Context, side: str, closure: float, depth_mm: float = 1.5):
    """Handles that bring the lids together: the meeting line sits ``closure`` of the way up
    from the lower lid; the closed lid bulges to stay ``depth_mm`` in front of the eyeball."""

    upper, lower = ctx.lids(side)
    v = ctx.v
    order = np.argsort(v[lower, 0])
    lx, ly, lz = v[lower, 0][order], v[lower, 1][order], v[lower, 2][order]
    uorder = np.argsort(v[upper, 0])
    ux, uy, uz = v[upper, 0][uorder], v[upper, 1][uorder], v[upper, 2][uorder]
    loop = v[ctx.model.parts[f"{side}_eye_opening"]]
    contour = mpt.LEFT_EYE if side == "left" else mpt.RIGHT_EYE
    width = float(np.linalg.norm(v[contour[0]] - v[contour[8]]))   # as eyes.build_eyeballs
    centre, radius, _ = fit_eyeball_sphere(loop, width)

    def targets(ids):
        x = v[ids, 0]
        y_lo, y_up = np.interp(x, lx, ly), np.interp(x, ux, uy)
        y = y_lo + closure * (y_up - y_lo)
        zz = radius ** 2 - (x - centre[0]) ** 2 - (y - centre[1]) ** 2
        z_ball = centre[2] + np.sqrt(np.clip(zz, 0, None)) + depth_mm * MM
        z_lids = np.maximum(np.interp(x, lx, lz), np.interp(x, ux, uz))  # one curve for both lids
        z = np.maximum(z_lids, z_ball)
        return np.column_stack([np.zeros(len(ids)), y - v[ids, 1], z - v[ids, 2]])

    # the closed upper lid lies a little in front of the lower one, so the two lid skins meet
    # without passing through each other (meeting exactly, their neighbours crossed: 79 crossings
    # on the sample portrait)
    return upper, targets(upper) + np.array([0, 0, UPPER_LID_IN_FRONT_MM * MM]), lower, targets(lower)


CONTACT_SHAPES = ("eyeBlinkLeft", "eyeBlinkRight")
UPPER_LID_IN_FRONT_MM = 0.5


def contact_handles(ctx: Context, name: str):
    """Handles of a shape whose contact must hold exactly on any face (the lids meeting)."""
    return eye_blink(ctx, "left" if name.endswith("Left") else "right")


def eye_blink(ctx: Context, side: str):
    """AU45: upper lid comes down to meet the lower lid a quarter of the way up."""
    up, dup, lo, dlo = _lid_meeting(ctx, side, 0.25)
    ids, disp = combine((up, dup), (lo, dlo))
    return ids, disp, ctx.within(ctx.eye_centre(side), 24 * MM)


def eye_squint(ctx: Context, side: str):
    """AU7 (+AU6): lower lid up 45 % of the eye height, upper lid down 12 %, cheek below up."""
    up, lo = ctx.lids(side)
    h = float(np.ptp(ctx.v[np.concatenate([up, lo]), 1]))
    w_up = np.sin(np.linspace(0, np.pi, len(up)))
    w_lo = np.sin(np.linspace(0, np.pi, len(lo)))
    cheek = ctx.eye_centre(side) + np.array([0, -14, 2]) * MM
    ids, disp = combine(brush(ctx, cheek, 16 * MM, (0, 2.0, 0.5)),
                        (up, np.outer(w_up, [0, -0.12 * h, 0])), (lo, np.outer(w_lo, [0, 0.45 * h, 0])))
    return ids, disp, ctx.within(ctx.eye_centre(side), 28 * MM)


def eye_wide(ctx: Context, side: str):
    """AU5: upper lid raised 45 % of the eye height (pulled back a little over the ball)."""
    up, lo = ctx.lids(side)
    h = float(np.ptp(ctx.v[np.concatenate([up, lo]), 1]))
    w = np.sin(np.linspace(0, np.pi, len(up)))
    ids, disp = combine((lo, np.zeros((len(lo), 3))), (up, np.outer(w, [0, 0.45 * h, -0.1 * h])))
    return ids, disp, ctx.within(ctx.eye_centre(side), 22 * MM)


def eye_still(ctx: Context, side: str):
    """eyeLook*: the eyeballs turn (morph targets on the eyeball meshes, see rig.py); the lids
    follow slightly: here the face part is zero by design."""
    return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(ctx.n, bool)


# -- brows ----------------------------------------------------------------------------------

def _brow(ctx: Context, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ids = mpt.LEFT_BROW if side == "left" else mpt.RIGHT_BROW
    pts = ctx.v[ids]
    inner = pts[np.argmin(np.abs(pts[:, 0]))]
    outer = pts[np.argmax(np.abs(pts[:, 0]))]
    return pts.mean(axis=0), inner, outer


def brow_down(ctx: Context, side: str):
    """AU4: brow lowered 5 mm and drawn 3 mm towards the midline."""
    c, inner, _ = _brow(ctx, side)
    towards = -np.sign(c[0]) * 3.0
    ids, disp = brush(ctx, (c + inner) / 2, 34 * MM, (towards, -5.0, 0.5))
    return ids, disp, ctx.within(c, 36 * MM) & (ctx.v[:, 1] > ctx.eye_centre(side)[1] + 3 * MM)


def brow_inner_up():
    def build(ctx: Context):
        """AU1: both inner brows raised 7 mm."""
        parts, region = [], np.zeros(ctx.n, bool)
        for side in ("left", "right"):
            c, inner, _ = _brow(ctx, side)
            parts.append(brush(ctx, inner, 26 * MM, (0, 7.0, 0)))
            region |= ctx.within(inner, 34 * MM)
        ids, disp = combine(*parts)
        return ids, disp, region & (ctx.v[:, 1] > ctx.eye_centre("left")[1] + 3 * MM)
    return build


def brow_outer_up(ctx: Context, side: str):
    """AU2: outer brow raised 9 mm."""
    _, _, outer = _brow(ctx, side)
    ids, disp = brush(ctx, outer, 32 * MM, (0, 9.0, 0))
    return ids, disp, ctx.within(outer, 40 * MM) & (ctx.v[:, 1] > ctx.eye_centre(side)[1] + 2 * MM)


# -- cheeks and nose ------------------------------------------------------------------------

def _cheek_centre(ctx: Context, side: str) -> np.ndarray:
    return ctx.v[280 if side == "left" else 50]


def cheek_puff():
    def build(ctx: Context):
        """AU34: the mouth blown out: lips and the skin around them pushed forward 12 mm (as
        ICT-FaceKit's sculpted cheekPuff does), cheeks out 8 mm sideways and 6 mm forward."""
        parts, region = [], np.zeros(ctx.n, bool)
        c = ctx.mouth_centre()
        w = _mouth_falloff(ctx, 2.4)
        blown = np.flatnonzero(w > 0.02)
        parts.append((blown, w[blown, None] * np.array([0, 0, 12.0 * MM])))
        region |= ctx.within(c, 70 * MM) & (ctx.v[:, 1] < ctx.v[[98, 327], 1].mean())
        for side in ("left", "right"):
            cheek = _cheek_centre(ctx, side) + np.array([np.sign(_cheek_centre(ctx, side)[0]) * 4, -18, 0]) * MM
            parts.append(brush(ctx, cheek, 40 * MM, (np.sign(cheek[0]) * 8.0, 0, 6.0)))
            region |= ctx.within(cheek, 50 * MM)
        lips = np.union1d(*_lip_ids(ctx))
        ids, disp = combine(*parts, (lips, np.tile([0, 0, 12.0 * MM], (len(lips), 1))))
        return ids, disp, region
    return build


def cheek_squint(ctx: Context, side: str):
    """AU6: cheek raised 7 mm towards the eye."""
    c = _cheek_centre(ctx, side)
    up, lo = ctx.lids(side)
    ids, disp = combine(brush(ctx, c, 36 * MM, (0, 7.0, 1.5)), (up, np.zeros((len(up), 3))))
    return ids, disp, ctx.within(c, 44 * MM)


def nose_sneer(ctx: Context, side: str):
    """AU9: the nose wing and the skin beside it pulled up 7 mm."""
    wing = ctx.v[327 if side == "left" else 98] + np.array([np.sign(ctx.v[327 if side == "left" else 98][0]) * 4, 4, -2]) * MM
    ids, disp = brush(ctx, wing, 28 * MM, (0, 7.0, 1.0))
    return ids, disp, ctx.within(wing, 36 * MM)


# -- jaw and mouth --------------------------------------------------------------------------

JAW_HINGE_MM = np.array([0.0, 0.0, -35.0])
JAW_OPEN_DEG = 18.0


def _mouth_loop_jaw_weights(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """How much of the jaw's motion each mouth-opening vertex (and the cavity behind it) takes:
    none on the upper lip, all at the middle of the lower lip, tapering to 20 % at the corners
    (real lip corners stretch rather than follow the chin)."""
    loop = ctx.model.parts["mouth_opening"]
    up, lo = ctx.lips()
    v = ctx.v[loop]
    cx, hw = v[:, 0].mean(), 0.5 * np.ptp(v[:, 0])
    t = np.clip(np.abs(v[:, 0] - cx) / hw, 0, 1)
    w = np.where(np.isin(loop, lo), 0.2 + 0.8 * (1 - t ** 2), 0.0)
    w[np.isin(loop, up)] = 0.0
    ids, weights = [loop], [w]
    if "mouth_bag" in ctx.model.parts:
        bag = ctx.model.parts["mouth_bag"]
        rings = (len(bag) - 1) // len(loop)
        ids.append(bag)
        # deeper rings move more and more as one piece (towards the mean weight), so the
        # cavity's back stays a smooth cup instead of turning inside out
        mean = w.mean()
        blend = np.linspace(0.3, 0.85, rings)
        weights.append(np.concatenate([(1 - b) * w + b * mean for b in blend] + [[mean]]))
    return np.concatenate(ids), np.concatenate(weights)


def _jaw_motion(ctx: Context, rot: np.ndarray, shift_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Handles moving the jaw rigidly (rotation about the hinge, then a shift): the chin fully,
    the lower lip and the mouth cavity by their jaw weights, the upper lip not at all; everything
    above the nose base is fixed."""
    v = ctx.v
    hinge = JAW_HINGE_MM * MM
    moved = (v - hinge) @ rot.T + hinge + np.asarray(shift_mm) * MM
    up, lo = ctx.lips()
    mouth_ids, mouth_w = _mouth_loop_jaw_weights(ctx)
    # below the mouth corners the skin takes the lower lip's taper, blending into the whole
    # motion on the chin, so the lower lip moves as one piece and never folds over itself
    loop = ctx.v[ctx.model.parts["mouth_opening"]]
    cx, hw = loop[:, 0].mean(), 0.5 * np.ptp(loop[:, 0])
    y_corner, y_lip = v[[78, 308], 1].mean(), v[lo, 1].min()
    t = np.clip(np.abs(v[:, 0] - cx) / hw, 0, 1)
    chin = np.clip((y_lip - 4 * MM - v[:, 1]) / (10 * MM), 0, 1)
    w = np.maximum(0.2 + 0.8 * (1 - t ** 2), chin)
    below = np.flatnonzero((v[:, 1] < y_corner - 1 * MM) & (np.abs(v[:, 0] - cx) < 1.3 * hw))
    jaw_ids = np.union1d(np.setdiff1d(below, mouth_ids),
                         np.flatnonzero((chin >= 1.0) & (np.abs(v[:, 0] - cx) >= 1.3 * hw)))
    jaw_ids = np.setdiff1d(jaw_ids, np.concatenate([mouth_ids, up]))
    # the upper lip and everything above the mouth-corner line stays (a free upper lip would
    # bulge the other way in the biharmonic fill)
    above = np.flatnonzero((v[:, 1] > y_corner + 0.5 * MM) & (np.abs(v[:, 0] - cx) < 1.3 * hw))
    above = np.setdiff1d(above, mouth_ids)
    ids, disp = combine((above, np.zeros((len(above), 3))), (jaw_ids, w[jaw_ids, None] * (moved - v)[jaw_ids]),
                        (mouth_ids, mouth_w[:, None] * (moved - v)[mouth_ids]))
    region = v[:, 1] < v[[98, 327], 1].mean()
    return ids, disp, region


def jaw_open(ctx: Context):
    """AU26/27: the jaw rotates 18 degrees about a hinge 35 mm behind the face centre."""
    rot = Rotation.from_euler("x", JAW_OPEN_DEG, degrees=True).as_matrix()
    return _jaw_motion(ctx, rot, (0, 0, 0))


def jaw_shift(ctx: Context, side: str):
    """AU30: jaw shifted 7 mm to the subject's side."""
    return _jaw_motion(ctx, np.eye(3), (7.0 if side == "left" else -7.0, 0, 0))


def jaw_forward(ctx: Context):
    """AU29: jaw thrust 9 mm forward."""
    return _jaw_motion(ctx, np.eye(3), (0, 0, 9.0))


def mouth_close(ctx: Context):
    """Lips together while the jaw is open (used with jawOpen, as in ARKit): the lips and the
    cavity undo jawOpen's motion, the lower lip's skin less and less towards the chin, which
    stays open."""
    ids_j, disp_j, region = jaw_open(ctx)
    up, lo = ctx.lips()
    y_lip = ctx.v[lo, 1].min()
    chin = np.clip((y_lip - 4 * MM - ctx.v[ids_j, 1]) / (10 * MM), 0, 1)
    mouth_ids, _ = _mouth_loop_jaw_weights(ctx)
    chin[np.isin(ids_j, mouth_ids)] = 0.0
    return ids_j, -disp_j * (1 - chin)[:, None], region


def _lip_ids(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """Inner contour plus outer lip landmarks: (upper, lower) vertex ids."""
    up, lo = ctx.lips()
    outer_up = np.array([185, 40, 39, 37, 0, 267, 269, 270, 409])
    outer_lo = np.array([146, 91, 181, 84, 17, 314, 405, 321, 375])
    return np.union1d(up, outer_up), np.union1d(lo, outer_lo)


def _mouth_region(ctx: Context, radius_mm: float = 40) -> np.ndarray:
    return ctx.within(ctx.mouth_centre(), radius_mm * MM) & (ctx.v[:, 1] < ctx.v[[98, 327], 1].mean())


def _mouth_falloff(ctx: Context, radius_in_half_widths: float) -> np.ndarray:
    """(n,) weights 1 on the lips, falling smoothly to 0 at ``radius`` half mouth-widths
    sideways and 2.2 times less vertically (so a mouth motion spares the nose)."""
    up, lo = _lip_ids(ctx)
    lips = np.union1d(up, lo)
    c = ctx.mouth_centre()
    hw = 0.5 * np.ptp(ctx.v[lips, 0])
    r = radius_in_half_widths * hw
    d2 = ((ctx.v[:, 0] - c[0]) ** 2 + (2.2 * (ctx.v[:, 1] - c[1])) ** 2) / r ** 2
    w = np.clip((1 - d2) ** 2 / ((1 - (1 / radius_in_half_widths) ** 2) ** 2), 0, 1) * (d2 < 1)
    w[lips] = 1.0
    return w


def mouth_pucker(ctx: Context):
    """AU18: lips drawn towards the centre (corners in 30 % of the half-width) and forward 8 mm."""
    c = ctx.mouth_centre()
    # the skin around the lips is drawn in with them (weight 1 on the lips, smoothly less
    # outwards): a free ring there would bulge the other way and fold at the corners
    w = _mouth_falloff(ctx, 2.0)
    ids = np.flatnonzero((w > 0.02) & (ctx.v[:, 1] < ctx.v[[98, 327], 1].mean()))
    v = ctx.v[ids]
    disp = w[ids, None] * np.column_stack([-(v[:, 0] - c[0]) * 0.3, -(v[:, 1] - c[1]) * 0.1, np.full(len(ids), 8 * MM)])
    return ids, disp, _mouth_region(ctx, 50)


def mouth_funnel(ctx: Context):
    """AU22: lips pushed forward 9 mm and flared into an O (inner contour opens 3 mm)."""
    up, lo = ctx.lips()
    inner = np.union1d(up, lo)
    v, c = ctx.v[inner], ctx.mouth_centre()
    radial = (v - c) * np.array([0.15, 1.0, 0])
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    disp = radial * 3.0 * MM + np.array([0, 0, 9.0]) * MM
    disp[:, 0] -= (v[:, 0] - c[0]) * 0.15
    return inner, disp, _mouth_region(ctx)


def mouth_shift(ctx: Context, side: str):
    """AU14 + AU20 combination: the whole mouth moved 10 mm to the subject's side."""
    up, lo = _lip_ids(ctx)
    ids = np.union1d(up, lo)
    return ids, np.tile([(10.0 if side == "left" else -10.0) * MM, 0, 0], (len(ids), 1)), _mouth_region(ctx, 55)


def _corner(ctx: Context, side: str) -> np.ndarray:
    return ctx.v[mpt.MOUTH_LEFT if side == "left" else mpt.MOUTH_RIGHT]


def _corner_brush(ctx: Context, side: str, disp_mm, radius_mm=20.0):
    c = _corner(ctx, side)
    s = 1.0 if side == "left" else -1.0
    d = np.array(disp_mm, dtype=float) * np.array([s, 1, 1])
    ids, disp = brush(ctx, c, radius_mm * MM, d)
    return ids, disp, c


def mouth_smile(ctx: Context, side: str):
    """AU12: lip corner pulled up 10 mm, out 7 mm and back 3 mm."""
    ids, disp, c = _corner_brush(ctx, side, (7.0, 10.0, -3.0), 30)
    return ids, disp, ctx.within(c, 42 * MM)


def mouth_frown(ctx: Context, side: str):
    """AU15: lip corner pulled down 5 mm."""
    ids, disp, c = _corner_brush(ctx, side, (0.5, -5.0, 0.0))
    return ids, disp, ctx.within(c, 30 * MM)


def mouth_dimple(ctx: Context, side: str):
    """AU14: lip corner drawn back 5 mm and out 4 mm."""
    ids, disp, c = _corner_brush(ctx, side, (4.0, 0.5, -5.0), 22)
    return ids, disp, ctx.within(c, 32 * MM)


def mouth_stretch(ctx: Context, side: str):
    """AU20: lip corner stretched out 8 mm and down 3 mm."""
    ids, disp, c = _corner_brush(ctx, side, (8.0, -3.0, -1.5), 26)
    return ids, disp, ctx.within(c, 38 * MM)


def _half(ctx: Context, ids: np.ndarray, side: str) -> np.ndarray:
    """Weights (k,) for a left/right half of the lips: 1 on that side, 0.5 at the midline."""
    x = ctx.v[ids, 0] / (0.5 * np.ptp(ctx.v[mpt.OUTER_LIPS, 0]))
    s = 1.0 if side == "left" else -1.0
    return np.clip(0.5 + s * x * 1.5, 0, 1)


def mouth_press(ctx: Context, side: str):
    """AU24: lips pressed together on one side: the inner contour stays, the lips' outer edges
    close in on it (upper 2.5 mm down, lower 2.5 mm up) and go back 1 mm, so the lips thin;
    the chin on that side rises 3.5 mm."""
    inner = np.union1d(*ctx.lips())
    outer_up = np.array([185, 40, 39, 37, 0, 267, 269, 270, 409])
    outer_lo = np.array([146, 91, 181, 84, 17, 314, 405, 321, 375])
    wu, wl = _half(ctx, outer_up, side), _half(ctx, outer_lo, side)
    # the chin below that side comes up with the pressed lower lip (as in ICT-FaceKit's shape)
    corner = _corner(ctx, side)
    chin = np.array([corner[0] * 0.6, ctx.v[mpt.CHIN, 1] + 25 * MM, ctx.v[mpt.CHIN, 2]])
    chin_ids, chin_disp = brush(ctx, chin, 30 * MM, (0, 3.5, 2.0))
    ids, disp = combine((chin_ids, chin_disp), (inner, np.zeros((len(inner), 3))),
                        (outer_up, np.outer(wu, [0, -2.5 * MM, -1.0 * MM])),
                        (outer_lo, np.outer(wl, [0, 2.5 * MM, -1.0 * MM])))
    return ids, disp, _mouth_region(ctx, 35) | ctx.within(chin, 38 * MM)


def mouth_lower_down(ctx: Context, side: str):
    """AU16: lower lip pulled down 4.5 mm on one side."""
    up, lo = _lip_ids(ctx)
    w = _half(ctx, lo, side)
    ids, disp = combine((lo, np.outer(w, [0, -4.5 * MM, 0.5 * MM])), (ctx.lips()[0], np.zeros((len(ctx.lips()[0]), 3))))
    return ids, disp, _mouth_region(ctx, 35)


def mouth_upper_up(ctx: Context, side: str):
    """AU10: upper lip raised 6 mm on one side."""
    up, lo = _lip_ids(ctx)
    w = _half(ctx, up, side)
    ids, disp = combine((up, np.outer(w, [0, 6.0 * MM, 1.0 * MM])), (ctx.lips()[1], np.zeros((len(ctx.lips()[1]), 3))))
    return ids, disp, _mouth_region(ctx, 35)


def mouth_roll(ctx: Context, which: str):
    """AU28: one lip rolled in over the teeth: back 7 mm and towards the other lip 2.5 mm."""
    up, lo = _lip_ids(ctx)
    ids = up if which == "upper" else lo
    dy = -2.5 if which == "upper" else 2.5
    w = np.clip(1 - np.abs(ctx.v[ids, 0] - ctx.mouth_centre()[0]) / (0.5 * np.ptp(ctx.v[mpt.OUTER_LIPS, 0])), 0.2, 1)
    other = lo if which == "upper" else up
    combined = combine((other, np.zeros((len(other), 3))), (ids, np.outer(w, [0, dy * MM, -7 * MM])))
    return combined[0], combined[1], _mouth_region(ctx, 32)


def mouth_shrug(ctx: Context, which: str):
    """AU17 (lower: chin up 6 mm and forward 2 mm, lower lip up 2-4 mm) / upper lip raised 2.5 mm."""
    up, lo = _lip_ids(ctx)
    if which == "lower":
        chin = ctx.v[mpt.CHIN] + np.array([0, 22, 4]) * MM
        inner_lo = ctx.lips()[1]
        outer_lo = np.setdiff1d(lo, inner_lo)
        # the chin rises most; the lower lip less (its inner edge 2 mm: more would push it
        # through the upper lip)
        ids, disp = combine(brush(ctx, chin, 32 * MM, (0, 6.0, 2.0)),
                            (outer_lo, np.tile([0, 4.0 * MM, 2 * MM], (len(outer_lo), 1))),
                            (inner_lo, np.tile([0, 2.0 * MM, 1.5 * MM], (len(inner_lo), 1))))
        return ids, disp, ctx.within(chin, 42 * MM)
    ids, disp = combine((up, np.tile([0, 2.5 * MM, 0.8 * MM], (len(up), 1))), (lo, np.zeros((len(lo), 3))))
    return ids, disp, _mouth_region(ctx, 32)


def tongue_out(ctx: Context):
    """tongueOut (AU19): the face opens the jaw a little (a quarter of jawOpen) so the tongue
    (tongue.py, appended to the mesh after rigging) can slide out past the lips."""
    rot = Rotation.from_euler("x", JAW_OPEN_DEG * 0.25, degrees=True).as_matrix()
    return _jaw_motion(ctx, rot, (0, 0, 0))


def _sided(fn, side):
    return lambda ctx: fn(ctx, side)


def _shape_specs() -> list[ShapeSpec]:
    """Left-side (and unsided) specs; right-side shapes are mirrored from the left ones."""
    L = "left"
    return [
        ShapeSpec("browDownLeft", "AU4", _sided(brow_down, L)),
        ShapeSpec("browInnerUp", "AU1", brow_inner_up()),
        ShapeSpec("browOuterUpLeft", "AU2", _sided(brow_outer_up, L)),
        ShapeSpec("cheekPuff", "AU34", cheek_puff()),
        ShapeSpec("cheekSquintLeft", "AU6", _sided(cheek_squint, L)),
        ShapeSpec("eyeBlinkLeft", "AU45", _sided(eye_blink, L)),
        ShapeSpec("eyeLookDownLeft", "AU64", _sided(eye_still, L)),
        ShapeSpec("eyeLookInLeft", "AU61/62", _sided(eye_still, L)),
        ShapeSpec("eyeLookOutLeft", "AU61/62", _sided(eye_still, L)),
        ShapeSpec("eyeLookUpLeft", "AU63", _sided(eye_still, L)),
        ShapeSpec("eyeSquintLeft", "AU7", _sided(eye_squint, L)),
        ShapeSpec("eyeWideLeft", "AU5", _sided(eye_wide, L)),
        ShapeSpec("jawForward", "AU29", jaw_forward),
        ShapeSpec("jawLeft", "AU30", _sided(jaw_shift, L)),
        ShapeSpec("jawOpen", "AU26/27", jaw_open),
        ShapeSpec("mouthClose", "AU26 counter (lips together, jaw open)", mouth_close),
        ShapeSpec("mouthDimpleLeft", "AU14", _sided(mouth_dimple, L)),
        ShapeSpec("mouthFrownLeft", "AU15", _sided(mouth_frown, L)),
        ShapeSpec("mouthFunnel", "AU22", mouth_funnel),
        ShapeSpec("mouthLeft", "AU14+AU20 (one side)", _sided(mouth_shift, L)),
        ShapeSpec("mouthLowerDownLeft", "AU16", _sided(mouth_lower_down, L)),
        ShapeSpec("mouthPressLeft", "AU24", _sided(mouth_press, L)),
        ShapeSpec("mouthPucker", "AU18", mouth_pucker),
        ShapeSpec("mouthRollLower", "AU28 (lower)", lambda c: mouth_roll(c, "lower")),
        ShapeSpec("mouthRollUpper", "AU28 (upper)", lambda c: mouth_roll(c, "upper")),
        ShapeSpec("mouthShrugLower", "AU17", lambda c: mouth_shrug(c, "lower")),
        ShapeSpec("mouthShrugUpper", "AU10 (slight, both sides)", lambda c: mouth_shrug(c, "upper")),
        ShapeSpec("mouthSmileLeft", "AU12", _sided(mouth_smile, L)),
        ShapeSpec("mouthStretchLeft", "AU20", _sided(mouth_stretch, L)),
        ShapeSpec("mouthUpperUpLeft", "AU10", _sided(mouth_upper_up, L)),
        ShapeSpec("noseSneerLeft", "AU9", _sided(nose_sneer, L)),
        ShapeSpec("tongueOut", "AU19", tongue_out),
    ]


MIRROR_PAIRS = {"jawLeft": "jawRight", "mouthLeft": "mouthRight"}


def right_name(name: str) -> str | None:
    """The mirrored shape's name for a left-side shape, else None."""
    if name in MIRROR_PAIRS:
        return MIRROR_PAIRS[name]
    if name.endswith("Left"):
        return name[:-4] + "Right"
    return None


def mirror_displacement(disp: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """The displacement field reflected across x = 0: (n, 3) -> (n, 3)."""
    return disp[mirror] * np.array([-1.0, 1.0, 1.0])


ACTION_UNITS: dict[str, str] = {}


def build_expressions(model: FaceModel) -> dict[str, np.ndarray]:
    """All 52 ARKit shapes as (n, 3) displacements of ``model`` (built-in topology), in ARKit order."""
    ctx = Context(model)
    shapes: dict[str, np.ndarray] = {}
    for spec in _shape_specs():
        ids, disp, region = spec.build(ctx)
        d = solve_shape(ctx, ids, disp, region) if len(ids) else np.zeros((ctx.n, 3))
        if spec.name.endswith("Left") or spec.name in MIRROR_PAIRS:
            shapes[spec.name] = d
            shapes[right_name(spec.name)] = mirror_displacement(d, ctx.mirror)
            ACTION_UNITS[right_name(spec.name)] = spec.au
        else:
            # unsided shapes are symmetrised so that their halves agree exactly
            shapes[spec.name] = 0.5 * (d + mirror_displacement(d, ctx.mirror))
        ACTION_UNITS[spec.name] = spec.au
    missing = set(mpt.ARKIT_NAMES) - set(shapes)
    assert not missing, missing
    return {name: shapes[name] for name in mpt.ARKIT_NAMES}

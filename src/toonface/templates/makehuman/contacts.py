"""The MakeHuman rig's contact steps: where hm08's surfaces touch (the closed lips, the lids at
each eye's corners, the upper lids' folds), displacements are made smooth functions of space, so
the rest head and its shapes keep the template's contacts instead of passing through themselves.

``settle_contacts`` (the rest head).  The rest head is the coarse morphable fit without its
expression (``base``: hm08 plus identity targets, whose lips meet and lids join as MakeHuman
modelled them, free of crossings) plus the fine fit's residual (``fitted - expression -
base``).  That residual is a mesh deformation (fit/fine_head.py's Laplacian fit to the photo's
landmarks), and it carries what the expression fit did not explain: on a smiling, parted mouth
it lifts the upper lip and lowers the lower lip by up to 10 mm (the sample portrait), at an
eye's corner it pulls the upper lid over the lower, and on some faces it presses the upper
lid's fold through the lid (toon_pairs 077559: 42 crossings).  In each contact region (a ball
about the mouth's centre, about each eye's two corners, about the folds' touching points) the
residual is replaced by its fit by a smooth field of space
(:class:`toonface.geom.spatial_field.SpatialField`), blended back towards the region's rim.
Coincident points then move alike: the lips stay closed as hm08 closed them, with their rolls,
the lids join as hm08 joins them, and the broad shape the photo gave (the mouth's width and
height, the eye's slant) is kept, as the field keeps what is coarser than its spacing.  The
mouth's region replaces what the ``close_lips`` and ``untangle_mouth`` steps of lips.py did after
the fact (the sample: 616 vertices moved up to 7.6 mm, then 129 crossings smoothed down to 14);
with a kept expression (``--keep-expression``) the mouth stays as fitted and only the eyes'
regions settle.

``settle_shapes`` (the transferred shapes).  The same at the eyes' and the mouth's corners and
the lids' folds: the sheets meet at a point or a line there, and the transferred shapes moved
one through the other beside it (the sample photo: a blink 7 crossings per eye below the outer
corner; mouthLeft 26 and mouthFunnel 16 at the mouth's corners; eyeWideRight 19 through the
fold), so each shape's displacement there is made a smooth field of space.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from toonface.fit.visemes import viseme_mixes
from toonface.geom.intersections import crossing_vertices, faces_near, unique_edges
from toonface.geom.laplacian import cached_adjacency
from toonface.geom.spatial_field import damp_in_balls, settle_in_balls
from toonface.landmarks import topology as mpt
from toonface.templates.ict.rig import lid_system
from toonface.templates.makehuman.lips import MOVED_M, lip_arcs, lip_gap, visible_faces
from toonface.types import FaceModel


@dataclass(frozen=True)
class ContactRegion:
    """Balls where the template's surfaces touch: values are settled within ``core`` of
    ``centre`` ((3,), or (k, 3) for a union of balls) and blended back to their own by ``rim``
    (metres); ``spacing`` is the field's grid spacing (detail finer than it is smoothed away)."""

    name: str
    centre: np.ndarray
    core: float
    rim: float
    spacing: float


MOUTH = dict(core=0.030, rim=0.045, spacing=0.008)      # the lips' contact reaches ~25 mm to each side
EYE_CORNER = dict(core=0.004, rim=0.010, spacing=0.003)  # the lids meet within a few mm of a corner
SHAPE_CORNER = dict(core=0.002, rim=0.005, spacing=0.002)  # the shapes' corners: tighter, a blink must shut
SHAPE_MOUTH_CORNER = dict(core=0.005, rim=0.012, spacing=0.003)  # where the lips meet at each side


def contact_regions(model: FaceModel, base: np.ndarray, mouth: bool = True,
                    corner: dict = EYE_CORNER, mouth_corner: dict | None = None) -> list[ContactRegion]:
    """The contact regions on ``base`` (the model's vertices without expression): the mouth (unless
    ``mouth`` is False), the two mouth corners when ``mouth_corner`` gives their size, and the
    four eye corners (MediaPipe's corner landmarks' vertices) of the ``corner`` size."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    out = []
    arcs = lip_arcs(model)
    if mouth and arcs is not None:
        out.append(ContactRegion("mouth", base[np.concatenate(arcs)].mean(axis=0), **MOUTH))
    if mouth_corner is not None and arcs is not None:
        for name, k in zip(("right", "left"), arcs[2]):
            out.append(ContactRegion(f"{name}_mouth_corner", base[k], **mouth_corner))
    lv = model.landmark_vertices
    for side, upper in (("left", mpt.LEFT_EYE_UPPER), ("right", mpt.RIGHT_EYE_UPPER)):
        for which, k in (("inner", upper[0]), ("outer", upper[-1])):
            if lv[k] >= 0:
                out.append(ContactRegion(f"{side}_eye_{which}_corner", base[weld[lv[k]]], **corner))
    return out


FOLD_NEAR_M = 0.0025     # two skin points this close in space ...
FOLD_RINGS = 4           # ... but more than this many edges apart on the mesh lie on two sheets
FOLD_EYE_RADIUS_M = 0.02  # searched within this of each eye's centre (the lids' folds)
FOLD = dict(core=0.002, rim=0.005, spacing=0.002)


def fold_pairs(model: FaceModel, vertices: np.ndarray) -> list[np.ndarray]:
    """Per eye (left, right), (k, 2) skin vertex pairs (k may be 0) where two sheets of the outer
    surface about the eyes touch on ``vertices``: within :data:`FOLD_NEAR_M` of each other in
    space but more than :data:`FOLD_RINGS` edges apart on the mesh (the upper lid's fold over
    the lid: the fit tightens it on some faces, and the sample photo's eyeWideRight lifted the
    lid through it, 19 crossings; on toon_pairs 077559 the fold crossed the lid at rest)."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    faces = visible_faces(model)
    adj = cached_adjacency(len(vertices), faces)
    skin = np.unique(faces)
    lv = model.landmark_vertices
    out = []
    for eye in (mpt.LEFT_EYE, mpt.RIGHT_EYE):
        centre = vertices[weld[lv[eye]]].mean(axis=0)
        region = skin[np.linalg.norm(vertices[skin] - centre, axis=1) < FOLD_EYE_RADIUS_M]
        pairs = cKDTree(vertices[region]).query_pairs(FOLD_NEAR_M, output_type="ndarray")
        if len(pairs) == 0:
            out.append(np.zeros((0, 2), np.int64))
            continue
        step = ((adj[region][:, region] + sp.identity(len(region))) > 0).astype(np.float32)
        reach = sp.identity(len(region), dtype=np.float32, format="csr")
        for _ in range(FOLD_RINGS):
            reach = ((reach @ step) > 0).astype(np.float32)
        apart = np.asarray(reach[pairs[:, 0], pairs[:, 1]]).ravel() == 0
        out.append(region[pairs[apart]].reshape(-1, 2))
    return out


def fold_regions(model: FaceModel, base: np.ndarray, *found_on: np.ndarray) -> list[ContactRegion]:
    """The lids' folds found on any of ``found_on`` (a fitted head, its base), one region per
    eye about the pairs' midpoints on ``base``."""
    found = [fold_pairs(model, v) for v in found_on]
    out = []
    for side, per_eye in zip(("left", "right"), zip(*found)):
        ids = np.unique(np.vstack(per_eye), axis=0)
        if len(ids):
            out.append(ContactRegion(f"{side}_eye_fold", 0.5 * (base[ids[:, 0]] + base[ids[:, 1]]), **FOLD))
    return out


def settle_residual(base: np.ndarray, residual: np.ndarray, region: ContactRegion,
                    where: np.ndarray | None = None) -> np.ndarray:
    """``residual`` ((n, 3), or (k, n, 3) shapes) with its values within ``region`` of ``base``
    replaced by their smooth field of space, blended back towards the rim
    (:func:`toonface.geom.spatial_field.settle_in_balls`; ``where``: the vertices that take
    part)."""
    return settle_in_balls(base, residual, region.centre, region.core, region.rim, region.spacing, where)


def settle_contacts(model: FaceModel, base: np.ndarray, rest: np.ndarray, mouth: bool = True
                    ) -> tuple[np.ndarray, dict | None]:
    """The rig's ``settle_contacts`` step: ``rest`` (the fitted head, expression removed or kept)
    with the residual over ``base`` settled in every contact region (see the module docstring).
    Returns the vertices (UV-seam copies equal) and the correction record (regions, vertices
    moved, the largest move, the inner lips' widest gap before and after), or None when no
    region applies."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    reps = np.unique(weld)
    regions = contact_regions(model, base, mouth)
    regions += fold_regions(model, base, base, rest)
    if not regions:
        return rest, None
    b = np.asarray(base, np.float64)[reps]
    residual = np.asarray(rest, np.float64)[reps] - b
    for region in regions:
        residual = settle_residual(b, residual, region)
    out = np.array(rest, dtype=np.float64, copy=True)
    out[reps] = b + residual
    out = out[weld]
    moved = np.linalg.norm(out - rest, axis=1)
    record = {"step": "settle_contacts", "regions": [r.name for r in regions],
              "vertices_moved": int((moved[reps] > MOVED_M).sum()),
              "max_move_mm": round(float(moved.max()) * 1e3, 2)}
    arcs = lip_arcs(model)
    if arcs is not None:
        upper, lower, _ = arcs
        record["lip_gap_mm"] = round(float(lip_gap(rest, upper, lower).max()) * 1e3, 2)
        record["lip_gap_after_mm"] = round(float(lip_gap(out, upper, lower).max()) * 1e3, 2)
    return out, record


RIGID_PARTS = ("teeth", "gums_tongue")   # move as wholes in the shapes (jawOpen's lower teeth): left out


def rigid_vertices(model: FaceModel) -> np.ndarray:
    """(n,) bool: the vertices of :data:`RIGID_PARTS`, which the settling steps leave out."""
    rigid = np.zeros(len(model.vertices), bool)
    for part in RIGID_PARTS:
        if part in model.parts:
            rigid[model.parts[part]] = True
    return rigid


# balls about the vertices of the rest head's remaining crossings (growing by half each round)
CROSSING = dict(core=0.003, rim=0.008, spacing=0.002)
CROSSING_ROUNDS = 3


def settle_crossings(model: FaceModel, base: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, dict | None]:
    """The rig's ``settle_crossings`` step: where the rest head's outer surface still passes
    through itself after ``settle_contacts``, its displacement is made a smooth field of space in
    balls about the crossings' vertices (:data:`CROSSING`, growing by half each round, at most
    :data:`CROSSING_ROUNDS` rounds of search and settle; the teeth and tongue left out).  The
    first round settles the fine residual over ``base``, as ``settle_contacts`` does; the later
    ones the whole displacement from hm08's mean head (``model.vertices``), for a coarse fit
    that crosses itself (a strong caricature's identity: caricature 18 of the evaluation set, 46
    crossings in ``base``).

    These are the places no contact region foresees: on 11 of the 66 evaluation faces the fit
    pressed an upper lid's fold or a brow through the lid by more than the fold search sees
    (3-46 crossings, 5-10 mm above the eyes' corners).  A head without crossings is returned
    as it is (one search).  Returns the vertices (UV-seam copies equal) and the record
    (crossings before and after, rounds, vertices moved, largest move), or None when clean."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    reps = np.unique(weld)
    faces = visible_faces(model)
    rigid = rigid_vertices(model)[reps]
    out = np.array(rest, dtype=np.float64, copy=True)
    count, ids = crossing_vertices(out, faces)
    before, rounds = count, 0
    while count and rounds < CROSSING_ROUNDS:
        reference = np.asarray(base if rounds == 0 else model.vertices, np.float64)
        grow = 1.5 ** rounds
        moved = settle_in_balls(reference[reps], out[reps] - reference[reps], reference[ids], CROSSING["core"] * grow,
                                CROSSING["rim"] * grow, CROSSING["spacing"], where=~rigid)
        out[reps] = reference[reps] + moved
        out = out[weld]
        rounds += 1
        count, ids = crossing_vertices(out, faces)
    if not before:
        return rest, None
    shift = np.linalg.norm(out - rest, axis=1)
    return out, {"step": "settle_crossings", "crossings_before": before, "crossings_after": count,
                 "rounds": rounds, "vertices_moved": int((shift[reps] > MOVED_M).sum()),
                 "max_move_mm": round(float(shift.max()) * 1e3, 2)}


def settle_shapes(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray]
                  ) -> tuple[dict[str, np.ndarray], dict | None]:
    """The rig's ``settle_shapes`` step: every shape's displacement (n, 3) replaced by its smooth
    field of space, blended back by the rims, within
    - the eye-corner regions of ``rest``: the blinks' :data:`SHAPE_CORNER` (within 2 mm,
      blended out by 5 mm, so they still shut the lids beside the corners), the others'
      :data:`EYE_CORNER`;
    - for all but the blinks, the mouth's corners (:data:`SHAPE_MOUTH_CORNER`) and the lids'
      folds (:func:`fold_pairs`);
    the teeth and tongue (:data:`RIGID_PARTS`) left out.  One factorisation per region and
    group serves all its shapes.  Returns the shapes and the correction record (shapes changed,
    the largest change), or None when nothing changed."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    reps = np.unique(weld)
    base = np.asarray(rest, np.float64)[reps]
    names = list(expressions)
    disp = np.stack([np.asarray(expressions[n], np.float64)[reps] for n in names])      # (k, m, 3)
    out = disp.copy()
    rigid = rigid_vertices(model)[reps]
    blinks = np.array([n.startswith("eyeBlink") for n in names])
    # the blinks within the tight corner balls (they must shut beside the corners), every other
    # shape within the rest head's (EYE_CORNER: cheekSquint lifted the lower lid's skin into the
    # upper lid's fold 5 mm beyond the outer corner); the mouth's corners alike for all
    fold_zone = fold_regions(model, rest, rest)
    for group, corner in ((blinks, SHAPE_CORNER), (~blinks, EYE_CORNER)):
        mouth_corner = SHAPE_MOUTH_CORNER if corner is EYE_CORNER else None
        zones = contact_regions(model, rest, mouth=False, corner=corner, mouth_corner=mouth_corner)
        for region in zones + (fold_zone if corner is EYE_CORNER else []):
            out[group] = settle_residual(base, out[group], region, where=~rigid)
    change = np.linalg.norm(out - disp, axis=2).max(axis=1)
    changed = [n for n, c in zip(names, change) if c > MOVED_M]
    result = dict(expressions)
    for i, n in enumerate(names):
        if change[i] > 0:
            full = np.array(expressions[n], dtype=np.float64, copy=True)
            full[reps] = out[i]
            result[n] = full[weld]
    if not changed:
        return result, None
    return result, {"step": "settle_shapes", "shapes_changed": len(changed),
                    "max_change_mm": round(float(change.max()) * 1e3, 2)}


# the common poses kept from passing through themselves (the blinks' are left to their contact
# rows: settling them near a crossing would part the shut lids): a smile, a smile spoken, a kiss
# with raised brows, the "oo" of speech, closed lips on an open jaw (ARKit's mouthClose), and
# the lips' rolls alone (the upper roll turned its front down through the lower lip: 20
# crossings on the mean head), and the lids' and brows' shapes that lift a lid through its fold
# or press the brow into it (the toon-styled sample: eyeWideRight 21, browDownRight 10)
CHECKED_MIXES = (("mouthSmileLeft", "mouthSmileRight"), ("jawOpen", "mouthSmileLeft", "mouthSmileRight"),
                 ("mouthPucker", "browInnerUp"), ("jawOpen", "mouthFunnel"), ("jawOpen", "mouthClose"),
                 ("mouthRollUpper",), ("mouthRollLower",),
                 ("eyeWideLeft",), ("eyeWideRight",), ("browDownLeft",), ("browDownRight",))
BLINK = ("eyeBlinkLeft", "eyeBlinkRight")
# every other shape alone too (on the 66 evaluation faces, before: mouthShrugLower crossed on 6,
# mouthRollUpper 4, jawLeft 2, eyeLookUpRight 2 and eight more on one each, up to 22 crossings),
# but mouthClose, which closes the lips that jawOpen parts and so crosses alone by ARKit's design
CROSSING_BY_DESIGN = ("mouthClose",)
# each blink alone, first: on fitted faces its upper lid folded over itself 5-8 mm from the outer
# corner, past the corner balls of settle_shapes (breakingbad 17 crossings, HELEN 3248183827 6;
# 14 over the mean bust and four fitted faces, now 0): only the closing lid (what the blink
# moves farther than BLINK_LID_M) settles, so the lower lid it closes onto stays where it is,
# and the rims stay where the contact rows put them
BLINK_LID_M = 5e-4
# a shut blink with a shape that moves the lower lid or the cheek below it: that shape settles in
# the space of the shut lids (the mix's blinked positions), where the two lids lie side by side,
# so it moves them alike there and the mix keeps the blink's clean closure.  A smile (laughing:
# its raised cheeks pushed the lower lids through the shut upper ones 2-7 mm from the corners;
# the bench's blink+jawOpen+smile pose was clean on 32 of 66 faces) hardly moves the lids, nor
# does cheekSquint much (its lower lid rose 0.4-1 mm and crossed the shut lid 7-15 mm from the
# corners: 66 crossings over the sample, the mean bust and four fitted faces -> 3), so this
# changes them little with the eyes open
BLINK_SHUT_MIXES = (BLINK + ("mouthSmileLeft", "mouthSmileRight"),
                    BLINK + ("jawOpen", "mouthSmileLeft", "mouthSmileRight"),
                    BLINK + ("cheekSquintLeft", "cheekSquintRight"),
                    BLINK + ("browDownLeft", "browDownRight"))
# a shut blink with a shape that narrows the open eye: the same, but only within BLINK_CORNER_M
# of the eyes' corners, where the lids meet and the shut lids still crossed (overlapping beyond
# LID_CORNER_M, the lower lid rises behind the upper one).  Settled in the shut lids' space
# everywhere these mixes came out clean as well, but the shapes lost what they do to an open
# eye (eyeSquint then raised the upper lid with the lower one: the sample's eye narrowed by
# 0.03 mm instead of 2.04); within 8 mm of the corners the middle of the lid keeps its motion
# (eyeSquint narrows the middle fifth by 4.08 mm as before, the fifths at the corners by 0.5 and
# 0.3 mm instead of 1.9 and 1.4) and the mixes are nearly clean (+eyeSquint 372 -> 4,
# +eyeLookDown 189 -> 0)
BLINK_CORNER_MIXES = tuple(BLINK + (f"{s}Left", f"{s}Right") for s in ("eyeSquint", "eyeLookDown"))
BLINK_CORNER_M = 0.008
# a pose's settling rounds: balls growing by MIX_GROWTH a round for the first MIX_GROWN_AFTER
# rounds, then about the new crossings at that size
MIX_ROUNDS = 5
MIX_GROWTH = 1.5
MIX_GROWN_AFTER = 2
MIX_ALTERNATIONS = 3
MIX_DAMPING = (0.7, 0.4, 0.0, 0.0)
# the most damping may take off a vertex's motion: a residual crossing, not the shape (on the 66
# evaluation faces it took at most 1.94 mm; a trial that ran the mixes after another step would
# have damped caricature 20's jawOpen + mouthClose by 47 mm, its mouth then barely opening)
MIX_DAMP_MAX_M = 0.006


def pose_list(shapes) -> list[tuple[str, dict[str, float], str]]:
    """The poses ``settle_mixes`` checks, in its order, of the names in ``shapes``: (label, ARKit
    name -> weight, kind).  Each blink alone, every other shape alone but
    :data:`CROSSING_BY_DESIGN`, :data:`CHECKED_MIXES`, the visemes at their weights (as the glb's
    morph targets play them), then :data:`BLINK_SHUT_MIXES` (kind ``"shut"``: settled against
    the shut lids) and :data:`BLINK_CORNER_MIXES` (``"corner"``: the same near the eyes'
    corners); the others are ``"plain"``."""
    singles = [(n,) for n in mpt.ARKIT_NAMES if n not in BLINK + CROSSING_BY_DESIGN and (n,) not in CHECKED_MIXES]
    poses = ([("+".join(m), dict.fromkeys(m, 1.0), "plain") for m in [(b,) for b in BLINK] + singles + list(CHECKED_MIXES)]
             + [(name, mix, "plain") for name, mix in viseme_mixes().items() if mix]
             + [("+".join(m), dict.fromkeys(m, 1.0), "shut") for m in BLINK_SHUT_MIXES]
             + [("+".join(m), dict.fromkeys(m, 1.0), "corner") for m in BLINK_CORNER_MIXES])
    return [pose for pose in poses if all(n in shapes for n in pose[1])]


def settle_mixes(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray]
                 ) -> tuple[dict[str, np.ndarray], dict | None]:
    """The rig's ``settle_mixes`` step: each pose posed on ``rest`` and searched; where its outer
    surface passes through itself, shapes of the pose have their displacement settled in the
    balls :data:`CROSSING` about the crossings' vertices (growing by :data:`MIX_GROWTH` a round
    for :data:`MIX_GROWN_AFTER` rounds, at most :data:`MIX_ROUNDS` rounds), the teeth and tongue
    left rigid.  The settling is linear, so settling each shape settles any weighted sum: the
    mix moves points at one place alike there, as each of its shapes does.  The poses, in this
    order:

    - each blink alone, its closing lid only (:data:`BLINK_LID_M`), the lids' rims held;
    - every other shape alone but :data:`CROSSING_BY_DESIGN`;
    - :data:`CHECKED_MIXES`, every shape of the mix (on the evaluation set a smile still pressed
      the lips' middles through each other on 8 of 66 faces, 3-13 crossings, and
      jawOpen+mouthFunnel crossed on caricature 20, 22);
    - the visemes (fit/visemes.py), each at its weights, as the glb's morph targets play them
      (viseme_PP crossed on 3 of 66 faces, up to 17 times);
    - :data:`BLINK_SHUT_MIXES`: the shapes that are not blinks, in the space of the shut lids;
    - :data:`BLINK_CORNER_MIXES`: the same within :data:`BLINK_CORNER_M` of the eyes' corners.

    Where settling leaves a pose crossing, its shapes' motion is damped about what still crosses
    (:data:`MIX_DAMPING`, the factors in turn; never a blink's, and not where that would take
    more than :data:`MIX_DAMP_MAX_M` off a vertex's motion), and the record's ``damped_mm``
    names the pose with the most the damping took off a vertex's motion (mm).  A mix's shape that then crosses alone more than it did is settled alone in
    the rest head's space, and the mix settled again, at most :data:`MIX_ALTERNATIONS` times;
    kept is the state with the fewest mix crossings whose shapes cross alone no more than they
    did (if none, those that do go back to what they were).  A pose whose settling leaves as
    many crossings or more keeps its shapes as they were.  Every pose is searched once first
    (two at a time, each among the triangles near what it moves); a pose whose shapes an earlier
    one changed is searched again.  Returns the shapes and the record (per pose that crossed:
    crossings before and after; ``damped_mm``), or None when every pose was clean."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    reps = np.unique(weld)
    faces = visible_faces(model)
    edges = unique_edges(faces)
    rigid = rigid_vertices(model)
    base = np.asarray(rest, np.float64)
    pad = 4.0 * float(np.median(np.linalg.norm(base[edges[:, 0]] - base[edges[:, 1]], axis=1)))
    out = dict(expressions)
    found, damped = {}, {}
    # the rest head's own crossings (none, once settle_crossings has cleared it) are searched
    # in every pose; elsewhere only what a pose moves can cross
    still_crossing = np.zeros(len(base), bool)
    still_crossing[crossing_vertices(base, faces)[1]] = True

    def crossing(mix, shapes=None) -> tuple[int, np.ndarray]:
        """The number of crossings of ``mix`` (name -> weight) posed on ``out`` (or ``shapes``)
        and their vertices: only the triangles near what it moves are searched, and only the
        crossings that involve what it moves."""
        posed = base + sum(w * (out if shapes is None else shapes)[n] for n, w in mix.items())
        moving = np.any(posed != base, axis=1) | still_crossing
        near = faces_near(posed, faces, np.abs(posed - base).max(axis=1) > MOVED_M, pad)
        return crossing_vertices(posed, faces[near], moving)

    # the lids' rims, where a shut blink's lids meet: a blink's settling leaves them be (settled
    # too, the closing lid's field lifted the rim at the corners: caricature 5 showed its eyeball
    # through a slit at each inner corner from the front, 16 pixels where there were none)
    rims = np.zeros(len(base), bool)
    corners = []
    for side in ("Left", "Right"):
        lids = lid_system(model, side)
        if lids is not None:
            up, lo = lids.strips[0]
            rims[lids.ids[up]] = rims[lids.ids[lo]] = True
            corners.append(base[lids.ids[lids.corners]])
    rims = rims[weld]
    near_corner = np.zeros(len(base), bool)
    if corners:
        near_corner = cKDTree(np.concatenate(corners)).query(base)[0] < BLINK_CORNER_M
    poses = pose_list(out)

    def settle(mix, movers, where, space, count, ids, label=None) -> int:
        """``movers`` of ``mix`` settled in ``space`` about its crossings (``count`` of them,
        at ``ids``), round after round while it crosses, then damped (:data:`MIX_DAMPING`)
        where it still does (noted in ``damped`` under ``label``, else the shapes' names
        joined: the most it took off a vertex's motion, mm); returns the crossings left."""
        rounds = 0
        while count and rounds < MIX_ROUNDS:
            grow = MIX_GROWTH ** min(rounds, MIX_GROWN_AFTER)
            stack = np.stack([np.asarray(out[n], np.float64)[reps] for n in movers])
            settled = settle_in_balls(space[reps], stack, space[ids], CROSSING["core"] * grow, CROSSING["rim"] * grow,
                                      CROSSING["spacing"], where=where[reps])
            put(movers, settled)
            rounds += 1
            count, ids = crossing(mix)
        if count and not any(n in BLINK for n in movers):
            # what settling leaves is damped: the movers' motion scaled down about the crossings,
            # wherever they are (a corner mix's too: blink + eyeLookDown still crossed 6-11 mm
            # from caricature 21's outer corner); a blink is never damped, its lids must shut
            undamped = np.stack([np.asarray(out[n], np.float64)[reps] for n in movers])
            stack = undamped
            for factor in MIX_DAMPING:
                stack = damp_in_balls(space[reps], stack, space[ids], CROSSING["core"], CROSSING["rim"], factor,
                                      where=~rigid[reps])
                put(movers, stack)
                count, ids = crossing(mix)
                if not count:
                    break
            took = float(np.linalg.norm(stack - undamped, axis=2).max())
            if took > MIX_DAMP_MAX_M:
                put(movers, undamped)      # it would take the shape away, not a residual: as settled
                count, ids = crossing(mix)
            else:
                key = label or "+".join(mix)
                damped[key] = round(max(damped.get(key, 0.0), took * 1e3), 2)
        return count

    def put(movers, stack) -> None:
        """The (k, m, 3) welded displacements ``stack`` of ``movers`` written back to ``out``."""
        for n, d in zip(movers, stack):
            full = np.array(out[n], dtype=np.float64, copy=True)
            full[reps] = d
            out[n] = full[weld]

    def worse_alone(movers, kept, was) -> list:
        """(name, count, ids) of each of ``movers`` that crosses alone more than it did as
        ``kept`` (``was``: name -> that count, filled as needed)."""
        worse = []
        for n in movers:
            alone, alone_ids = crossing({n: 1.0})
            if alone and n not in was:
                was[n] = crossing({n: 1.0}, kept)[0]
            if alone > was.get(n, 0):
                worse.append((n, alone, alone_ids))
        return worse

    with ThreadPoolExecutor(max_workers=2) as pool:       # the search lets go of the GIL
        first = list(pool.map(crossing, [mix for _, mix, _ in poses]))
    for (label, mix, kind), (count, ids) in zip(poses, first):
        if any(out[n] is not expressions[n] for n in mix):      # an earlier pose changed one of its shapes
            count, ids = crossing(mix)
        if not count:
            continue
        movers, where, space = list(mix), ~rigid, base
        if len(mix) == 1 and label in BLINK:
            where = where & (np.linalg.norm(out[label], axis=1) > BLINK_LID_M) & ~rims
        elif kind in ("shut", "corner"):
            movers = [n for n in mix if n not in BLINK]
            space = base + sum(out[n] for n in mix if n in BLINK)
            if kind == "corner":
                where = where & near_corner
        before, kept = count, {n: out[n] for n in movers}
        count = settle(mix, movers, where, space, count, ids, label)
        if count < before and len(mix) > 1:
            # settled for a mix (against the shut lids, say), a shape must not cross alone: a
            # shape that now does (eyeSquint at an eye's corner on 8 of 66 faces, when not
            # checked) is settled alone in the rest head's space, and the mix settled again
            # (clearing one undid the other at caricature 15's inner corner: eyeSquintLeft
            # alone 6 -> 0, then the mix 0 -> 11), at most MIX_ALTERNATIONS times.  Kept: the
            # state with the fewest mix crossings whose shapes cross alone no more than they
            # did; if none, the shapes that cross alone more go back to what they were
            was: dict = {}
            best = None
            for attempt in range(MIX_ALTERNATIONS + 1):
                worse = worse_alone(movers, kept, was)
                if not worse and (best is None or count < best[0]):
                    best = (count, {n: out[n] for n in movers})
                if not worse and not count or attempt == MIX_ALTERNATIONS:
                    break
                for n, alone, alone_ids in worse:
                    settle({n: 1.0}, [n], ~rigid, base, alone, alone_ids)
                count, ids = crossing(mix)
                if count:
                    count = settle(mix, movers, where, space, count, ids, label)
            if best is not None:
                count = best[0]
                out.update(best[1])
            else:
                for n, _, _ in worse_alone(movers, kept, was):
                    out[n] = kept[n]
                    damped.pop(n, None)
                count = crossing(mix)[0]
        if count >= before:
            out.update(kept)          # settling did not help (a blink mix can get worse): as it was
            count = before
            damped.pop(label, None)
        found[label] = [before, count]
    if not found:
        return out, None
    return out, {"step": "settle_mixes", "mixes": found, **({"damped_mm": damped} if damped else {})}

"""The rig stage (paper Sec. 3.3): the template's expression shapes moved onto the user's face by
deformation transfer, the input's own expression removed, and the eyeballs' gaze shapes.

    template neutral S0 + shapes S_i --deformation transfer--> user's shapes S_i' on S0'
    detected expression beta0 --neutralise--> rest face S0' - B' beta0
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
from scipy.optimize import lsq_linear
from scipy.spatial.transform import Rotation

from . import mediapipe_topology as mpt
from .deformation_transfer import transfer, transfer_system
from .fsutil import load_npz_cache, save_npz_cache
from .types import Eyeball, FaceModel

EXPRESSIONS_VERSION = 24
NEUTRALISE_PRIOR = 3.0          # weight of MediaPipe's scores against the landmark refit
NEUTRALISE_MIN_SCORE = 0.1      # shapes scored below this are not removed at all
# eyeball turns for eyeLook* at weight 1 (degrees), as ARKit's ranges roughly span
GAZE_DEG = {"Up": 20.0, "Down": 25.0, "In": 25.0, "Out": 25.0}
# shapes whose rest-pose trace is removed when neutralising: not gaze or tongue (no face trace),
# and not the eye-aperture shapes (a squint's lids are painted in the texture; opening them at
# rest reveals bare eyeball where the photo shows lid)
NEUTRALISED = tuple(n for n in mpt.ARKIT_NAMES if not n.startswith(("eyeLook", "eyeSquint", "eyeWide", "cheekSquint"))
                    and n != "tongueOut")


@dataclass(frozen=True)
class RigResult:
    """neutral (n, 3): the rest face; expressions: name -> (n, 3) displacement (52, ARKit order);
    removed: the expression weights taken out of the input (empty when kept)."""

    neutral: np.ndarray
    expressions: dict[str, np.ndarray]
    removed: dict[str, float]


def template_expressions(model: FaceModel) -> dict[str, np.ndarray]:
    """The template's own shapes: ICT's sculpted ones, or the built-in's authored ones (cached)."""
    if model.expressions:
        return dict(model.expressions)
    from .expressions_builtin import build_expressions
    from .template_builtin import cache_dir

    key = hashlib.sha256(f"{model.version}:{len(model.vertices)}:{EXPRESSIONS_VERSION}".encode()).hexdigest()[:16]
    path = cache_dir() / f"expressions-{key}.npz"
    cached = load_npz_cache(path)
    if cached is not None and set(mpt.ARKIT_NAMES) <= set(cached):
        return {n: cached[n] for n in mpt.ARKIT_NAMES}
    shapes = build_expressions(model)
    normals = np.cross(model.vertices[model.faces[:, 1]] - model.vertices[model.faces[:, 0]],
                       model.vertices[model.faces[:, 2]] - model.vertices[model.faces[:, 0]])
    shapes = {n: d if n in UNFOLD_EXEMPT else unfold(model, model.vertices, d, normals) for n, d in shapes.items()}
    save_npz_cache(path, shapes)
    return shapes


def transfer_expressions(model: FaceModel, neutral: np.ndarray, shapes: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Paper Eq. 14-16 for all shapes at once: one factorisation for the user's face."""
    names = list(shapes)
    source = np.stack([model.vertices + shapes[n] for n in names])
    system = transfer_system(neutral, model.faces, model.vertices)
    disp = transfer(model.vertices, source, neutral, model.faces, system)
    out = {}
    for name, d in zip(names, disp):
        out[name] = d * locality_mask(model, shapes[name])[:, None]
    if model.identity_basis is None and "left_eye_opening" in model.parts:
        out = enforce_contacts(model, neutral, out)
    normals = np.cross(neutral[model.faces[:, 1]] - neutral[model.faces[:, 0]],
                       neutral[model.faces[:, 2]] - neutral[model.faces[:, 0]])
    return {name: d if name in UNFOLD_EXEMPT else unfold(model, neutral, d, normals) for name, d in out.items()}


# shapes that fold the surface by design: mouthClose alone pushes the lips through each other
# (ARKit plays it only on top of jawOpen) and the rolls turn a lip over the teeth
UNFOLD_EXEMPT = ("mouthClose", "mouthRollLower", "mouthRollUpper")


UNFOLD_ROUNDS = 30


def flipped_triangles(rest: np.ndarray, posed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangles whose normal turned over from ``rest`` to ``posed`` (slivers under a tenth of
    the median area are ignored: their normals mean nothing)."""
    e1, e2 = rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]]
    n0 = np.cross(e1, e2)
    n1 = np.cross(posed[faces[:, 1]] - posed[faces[:, 0]], posed[faces[:, 2]] - posed[faces[:, 0]])
    area = np.linalg.norm(n0, axis=1)
    return np.flatnonzero((np.einsum("ij,ij->i", n0, n1) <= 0) & (area > 0.1 * np.median(area)))


def unfold(model: FaceModel, rest: np.ndarray, disp: np.ndarray, rest_normals: np.ndarray | None = None) -> np.ndarray:
    """Smooth a shape's displacement where it folds triangles over (eye corners of extreme
    drawn eyes, mostly): the folded triangles' vertices and their neighbours that the shape
    moves take the mean displacement of their neighbours, round after round, until nothing is
    folded (or ``UNFOLD_ROUNDS`` pass).  Only the triangles the shape moves are checked."""
    moved = np.any(disp != 0, axis=1)
    tri = np.flatnonzero(moved[model.faces].any(axis=1))
    if len(tri) == 0:
        return disp
    faces = model.faces[tri]
    if rest_normals is None:
        rest_normals = np.cross(rest[model.faces[:, 1]] - rest[model.faces[:, 0]],
                                rest[model.faces[:, 2]] - rest[model.faces[:, 0]])
    area = np.linalg.norm(rest_normals, axis=1)
    n0 = rest_normals[tri]
    valid = area[tri] > 0.1 * np.median(area)

    def folded(d):
        p = rest + d
        n1 = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
        return np.flatnonzero((np.einsum("ij,ij->i", n0, n1) <= 0) & valid)

    bad = folded(disp)
    if len(bad) == 0:
        return disp
    adj = _adjacency_cached(model)
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)
    disp = disp.copy()
    for _ in range(UNFOLD_ROUNDS):
        verts = np.unique(faces[bad])
        ring = np.unique(np.concatenate([verts, adj[verts].indices]))
        ring = ring[moved[ring]]          # never moves what the shape leaves still (locality)
        disp[ring] = (adj[ring] @ disp) / deg[ring, None]
        bad = folded(disp)
        if len(bad) == 0:
            break
    return disp
    adj = _adjacency_cached(model)
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)
    disp = disp.copy()
    for _ in range(UNFOLD_ROUNDS):
        verts = np.unique(model.faces[bad])
        ring = np.unique(np.concatenate([verts, adj[verts].indices]))
        disp[ring] = (adj[ring] @ disp) / deg[ring, None]
        bad = flipped_triangles(rest, rest + disp, model.faces)
        if len(bad) == 0:
            break
    return disp


LOCAL_RINGS = (3, 6)   # full weight within 3 rings of what the template moves, none past 9


def locality_mask(model: FaceModel, template_shape: np.ndarray) -> np.ndarray:
    """(n,) weights keeping a transferred shape where its template moves: 1 on the template's
    support grown by ``LOCAL_RINGS[0]`` vertex rings, fading to 0 over ``LOCAL_RINGS[1]`` more.
    The least-squares transfer spreads sub-millimetre drift over the whole face otherwise."""
    support = np.any(template_shape != 0, axis=1)
    if not support.any():
        return np.zeros(len(support))
    if support.all():
        return np.ones(len(support))
    adj = _adjacency_cached(model)
    reached = support.copy()
    weight = support.astype(float)
    full, fade = LOCAL_RINGS
    for ring in range(1, full + fade + 1):
        grown = reached | (adj @ reached.astype(float) > 0)
        new = grown & ~reached
        weight[new] = 1.0 if ring <= full else 1.0 - (ring - full) / (fade + 1)
        reached = grown
    return weight


_ADJ: dict = {}


def _adjacency_cached(model: FaceModel):
    from .laplacian import adjacency

    key = (id(model.faces), len(model.vertices))
    if key not in _ADJ:
        _ADJ.clear()
        _ADJ[key] = adjacency(len(model.vertices), model.faces)
    return _ADJ[key]


def enforce_contacts(model: FaceModel, neutral: np.ndarray, shapes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Transferred gradients close a lid only as far as the template's lid did; on a face with
    taller eyes that leaves a gap.  For the contact shapes (blinks) the transferred result gets
    a biharmonic correction so its handles land exactly where the lids meet on *this* face."""
    from .expressions_builtin import CONTACT_SHAPES, Context, contact_handles, solve_shape

    ctx = Context(replace(model, vertices=neutral))
    for name in CONTACT_SHAPES:
        if name not in shapes:
            continue
        ids, target, region = contact_handles(ctx, name)
        shapes[name] = shapes[name] + solve_shape(ctx, ids, target - shapes[name][ids], region)
    return shapes


def estimate_expression(model: FaceModel, neutral: np.ndarray, template_shapes: Mapping[str, np.ndarray],
                        scores: Mapping[str, float]) -> dict[str, float]:
    """Expression weights present in the fitted face: MediaPipe's scores refined by a bounded
    least-squares fit of the landmark vertices' offsets from the template (the fitted face
    aligned to the template by a similarity on the expression-stable landmarks) to the
    template's shapes, with the scores as a prior.  Returns name -> weight in [0, 1]."""
    from .coarse import estimate_similarity_weighted

    names = [n for n in NEUTRALISED if n in template_shapes and scores.get(n, 0.0) >= NEUTRALISE_MIN_SCORE]
    if not names:
        return {}
    prior = np.array([scores[n] for n in names])
    ids = np.concatenate([mpt.LEFT_EYE, mpt.RIGHT_EYE, mpt.INNER_LIPS, mpt.OUTER_LIPS, mpt.LEFT_BROW, mpt.RIGHT_BROW])
    lmv = model.landmark_vertices[ids]
    lmv = lmv[lmv >= 0]
    stable = model.landmark_vertices[model.pose_landmarks] if model.pose_landmarks is not None else lmv
    pose = estimate_similarity_weighted(neutral[stable], model.vertices[stable])
    offset = (pose.to_camera(neutral[lmv]) - model.vertices[lmv]).ravel()
    a = np.stack([template_shapes[n][lmv].ravel() for n in names], axis=1)
    scale = np.linalg.norm(a, axis=0).mean() + 1e-12
    a_aug = np.vstack([a, NEUTRALISE_PRIOR * scale * np.eye(len(names))])
    b_aug = np.concatenate([offset, NEUTRALISE_PRIOR * scale * prior])
    sol = lsq_linear(a_aug, b_aug, bounds=(0.0, 1.0), method="bvls")
    return {n: float(w) for n, w in zip(names, sol.x) if w > 1e-3}


def gaze_shapes(eye: Eyeball) -> dict[str, np.ndarray]:
    """eyeLook{Up,Down,In,Out}{Left,Right} as displacements of the eyeball's vertices: the
    sphere turned about its centre (In = towards the nose)."""
    side = "Left" if eye.side == "left" else "Right"
    inward = -1.0 if eye.side == "left" else 1.0   # the left eye sits at +x, so "in" is -x
    turns = {
        "Up": ("x", -GAZE_DEG["Up"]), "Down": ("x", GAZE_DEG["Down"]),
        "In": ("y", inward * GAZE_DEG["In"]), "Out": ("y", -inward * GAZE_DEG["Out"]),
    }
    out = {}
    for direction, (axis, deg) in turns.items():
        rot = Rotation.from_euler(axis, deg, degrees=True).as_matrix()
        turned = (eye.vertices - eye.center) @ rot.T + eye.center
        out[f"eyeLook{direction}{side}"] = turned - eye.vertices
    return out


def rig_face(model: FaceModel, neutral: np.ndarray, scores: Mapping[str, float],
             keep_expression: bool = False) -> RigResult:
    """Transfer the template's 52 shapes onto the rest face, after removing the detected
    expression from ``neutral`` (the fitted face) unless ``keep_expression``."""
    shapes = template_expressions(model)
    removed: dict[str, float] = {}
    rest = neutral
    if not keep_expression:
        removed = estimate_expression(model, neutral, shapes, scores)
        if removed:
            # the detected expression as one template shape, moved onto this face and taken off
            combined = sum(w * shapes[name] for name, w in removed.items())
            taken = transfer_expressions(model, neutral, {"_detected": combined})["_detected"]
            scale = removal_that_keeps_lips_apart(model, neutral, taken)
            if scale < 1.0:
                removed = {k: round(w * scale, 4) for k, w in removed.items()}
            rest = neutral - scale * taken
        rest, closed = close_open_mouth(model, rest)
        if closed:
            removed["lips_met_mm"] = closed   # > 0: gap closed, < 0: crossing undone
        rest = untangle_mouth(model, rest)
    basis = transfer_expressions(model, rest, shapes)
    full = {n: basis.get(n, np.zeros_like(neutral)) for n in mpt.ARKIT_NAMES}
    return RigResult(rest, full, removed)


def removal_that_keeps_lips_apart(model: FaceModel, neutral: np.ndarray, taken: np.ndarray) -> float:
    """The largest fraction (0..1) of the removal ``taken`` that leaves the lips uncrossed.
    An exaggerated drawn mouth can look to the fit like far more jawOpen than the template's
    shape means; taking all of it off would push the lower lip through the upper one."""
    from .expressions_builtin import Context, lip_gap

    if "mouth_opening" not in model.parts:
        return 1.0
    ctx = Context(replace(model, vertices=neutral))
    if lip_gap(ctx, neutral - taken)[1] >= -LIP_CROSSING_TO_FIX:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if lip_gap(ctx, neutral - mid * taken)[1] >= -LIP_CROSSING_TO_FIX:
            lo = mid
        else:
            hi = mid
    return lo


UNTANGLE_RADIUS = 0.75   # mouth widths around the lips searched for surfaces passing through each other


def untangle_mouth(model: FaceModel, vertices: np.ndarray) -> np.ndarray:
    """Where taking the expression off and closing the lips made the lip corners (or the
    cavity behind them) pass through each other, smooth them apart (intersections.untangle)."""
    from .intersections import untangle

    if "mouth_opening" not in model.parts:
        return vertices
    lips = vertices[mpt.INNER_LIPS]
    movable = np.linalg.norm(vertices - lips.mean(axis=0), axis=1) < UNTANGLE_RADIUS * np.ptp(lips[:, 0])
    if "mouth_bag" in model.parts:
        movable[model.parts["mouth_bag"]] = True
    return untangle(vertices, model.faces, movable)[0]


LIP_GAP_TO_CLOSE = 0.06   # of the mouth width: a rest mouth open wider than this is closed


LIP_CROSSING_TO_FIX = 0.0005  # metres: lips crossed by more than this are brought together


def close_open_mouth(model: FaceModel, vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Close lips that are still apart after the expression is removed (a photo showing teeth),
    or that crossed (an over-removed open mouth): the inner lip contours meet half way, the
    mouth region follows (biharmonic fill).  Returns the vertices and the largest lip gap or
    crossing fixed, in millimetres (0 when nothing was done)."""
    from .expressions_builtin import Context, close_lips_handles, lip_gap, solve_shape

    if "mouth_opening" not in model.parts:
        return vertices, 0.0
    ctx = Context(replace(model, vertices=vertices))
    widest, narrowest = lip_gap(ctx)
    width = float(np.ptp(vertices[mpt.INNER_LIPS, 0]))
    if widest <= LIP_GAP_TO_CLOSE * width and narrowest >= -LIP_CROSSING_TO_FIX:
        return vertices, 0.0
    ids, disp, region = close_lips_handles(ctx)
    fixed = widest if widest > LIP_GAP_TO_CLOSE * width else narrowest
    return vertices + solve_shape(ctx, ids, disp, region), round(fixed * 1000, 2)


def rig_eyeballs(eyeballs: tuple[Eyeball, ...]) -> tuple[Eyeball, ...]:
    return tuple(replace(e, expressions=gaze_shapes(e)) for e in eyeballs)

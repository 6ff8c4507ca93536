"""The rig stage (paper Sec. 3.3): the template's expression shapes moved onto the user's face by
deformation transfer, the input's own expression removed, and the eyeballs' gaze shapes.

    template neutral S0 + shapes S_i --deformation transfer--> user's shapes S_i' on S0'
    detected expression beta0 --neutralise--> rest face S0' - B' beta0
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
from scipy.optimize import lsq_linear
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.crossing_search import pose_motion
from toonface.geom.deformation_transfer import (
    SourceGradients,
    frames,
    source_gradients,
    transfer,
    transfer_system,
)
from toonface.geom.folds import moved_turned_over, turned_over
from toonface.geom.intersections import (
    crossing_vertices,
    faces_near,
    patch_from_template,
    smoothing_neighbours,
    untangle,
    untangle_rows,
    untangle_start,
)
from toonface.geom.laplacian import (
    cached_adjacency,
    cached_bilaplacian,
    cached_bilaplacian_solver,
    cached_degrees,
    ring_weights,
)
from toonface.geom.memo import IdentityCache
from toonface.geom.spatial_field import settle_in_balls
from toonface.io.files import cache_dir, load_npz_cache, save_npz_cache
from toonface.landmarks import topology as mpt
from toonface.templates.builtin.expressions import (
    CONTACT_SHAPES,
    Context,
    build_expressions,
    close_lips_handles,
    contact_handles,
    lip_gap,
    loop_arc,
    solve_shape,
)
from toonface.templates.builtin.mesh import mouth_bag_rings
from toonface.types import Eyeball, FaceModel

EXPRESSIONS_VERSION = 30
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
    removed: the expression weights taken out of the input (empty when kept); corrections: the
    correction steps of :data:`CORRECTION_STEPS` that changed something, in the order they ran,
    each a plain dict (``step``, vertices moved, the largest move in mm, shapes touched)."""

    neutral: np.ndarray
    expressions: dict[str, np.ndarray]
    removed: dict[str, float]
    corrections: tuple[dict, ...] = ()


# the passes that still correct the rig after its solves, in the order rig_face runs them
# (rest face, then shapes); each that changes something is reported in RigResult.corrections
CORRECTION_STEPS = ("limit_removal", "close_lips", "untangle_rest", "order_rest_lips", "rebuild_cavity",
                    "untangle_cavity", "mend_shapes", "unfold_mended", "mend_mixes")


def correction_record(step: str, before: np.ndarray, after: np.ndarray, **info) -> dict | None:
    """What a correction step did to a rest face (n, 3), as a report entry; None if nothing."""
    moved = np.linalg.norm(after - before, axis=1)
    count = int((moved > 1e-6).sum())
    if not count:
        return None
    return {"step": step, "vertices_moved": count, "max_move_mm": round(float(moved.max()) * 1000, 3), **info}


def shape_corrections(step: str, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray]) -> dict | None:
    """What a correction step did to the shapes, as a report entry; None if nothing."""
    touched = {}
    for name, d in after.items():
        if d is before[name]:
            continue
        diff = d - before[name]
        moved = np.linalg.norm(diff[np.any(diff != 0, axis=1)], axis=1)     # the rows it changed
        if (moved > 1e-6).any():
            touched[name] = {"vertices_moved": int((moved > 1e-6).sum()),
                             "max_move_mm": round(float(moved.max()) * 1000, 3)}
    return {"step": step, "shapes": touched} if touched else None


_TEMPLATE_SHAPES: OrderedDict = OrderedDict()    # cache key -> the template's shapes (last few templates)
_GRADIENTS = IdentityCache()                     # the template side of the transfer, per set of shapes
_MASKS = IdentityCache()                         # locality_masks of the template's own shapes
_INVERSES = IdentityCache()                      # the template's inverted triangle frames


def template_expressions(model: FaceModel) -> dict[str, np.ndarray]:
    """The template's own shapes: ICT's sculpted ones, or the built-in's authored ones (cached
    on disk, and in this process once read: the same read-only arrays every call)."""
    if model.expressions:
        return dict(model.expressions)

    key = hashlib.sha256(f"{model.version}:{len(model.vertices)}:{EXPRESSIONS_VERSION}".encode()).hexdigest()[:16]
    if key in _TEMPLATE_SHAPES:
        return dict(_TEMPLATE_SHAPES[key])
    path = cache_dir() / f"expressions-{key}.npz"
    cached = load_npz_cache(path)
    if cached is not None and set(mpt.ARKIT_NAMES) <= set(cached):
        shapes = {n: cached[n] for n in mpt.ARKIT_NAMES}
    else:
        shapes = build_expressions(model)
        normals = np.cross(model.vertices[model.faces[:, 1]] - model.vertices[model.faces[:, 0]],
                           model.vertices[model.faces[:, 2]] - model.vertices[model.faces[:, 0]])
        shapes = {n: d if n in UNFOLD_EXEMPT else unfold(model, model.vertices, d, normals) for n, d in shapes.items()}
        if "mouth_bag" in model.parts:
            # the authored shapes themselves keep the lips in order and the surface uncrossed
            # (a pressed or shrugged lip pushed through the other one; measured per shape)
            shapes = keep_lips_in_order(model, model.vertices, shapes)
        save_npz_cache(path, shapes)
    for d in shapes.values():
        d.setflags(write=False)      # shared by every later call in this process
    _TEMPLATE_SHAPES[key] = shapes
    while len(_TEMPLATE_SHAPES) > 2:
        _TEMPLATE_SHAPES.popitem(last=False)
    return dict(shapes)


def template_frame_inverses(model: FaceModel) -> np.ndarray:
    """The template's triangle frames inverted (Eq. 15's ``V_j^-1``), once per template."""
    return _INVERSES.get([model.vertices, model.faces], lambda: np.linalg.inv(frames(model.vertices, model.faces)))


def template_gradients(model: FaceModel, shapes: Mapping[str, np.ndarray]) -> SourceGradients:
    """The source side of the transfer (Eq. 15: each shape's gradients on the template) for
    ``shapes`` in their order; computed once while the same arrays are passed (the template's
    own shapes from ``template_expressions``), since it depends on the template only."""
    names = list(shapes)
    return _GRADIENTS.get([model.vertices, model.faces] + [shapes[n] for n in names],
                          lambda: source_gradients(model.vertices, np.stack([model.vertices + shapes[n] for n in names]),
                                                   model.faces, template_frame_inverses(model)), extra=tuple(names))


def transfer_expressions(model: FaceModel, neutral: np.ndarray, shapes: Mapping[str, np.ndarray],
                         gradients: SourceGradients | None = None, corners: bool = False) -> dict[str, np.ndarray]:
    """Paper Eq. 14-16 for all shapes at once: one factorisation for the user's face.
    ``gradients``: ``template_gradients(model, shapes)`` when the caller has them.  Then the
    built-in's contacts: the lids' (``enforce_contacts``), with ``corners`` the lips' corners
    (``settle_mouth_corners``), and the lips' order (``keep_lips_in_order``, last, so it holds)."""
    names = list(shapes)
    if gradients is None:
        source = np.stack([model.vertices + shapes[n] for n in names])
        gradients = source_gradients(model.vertices, source, model.faces, template_frame_inverses(model))
    system = transfer_system(neutral, model.faces, model.vertices)
    disp = transfer(model.vertices, None, neutral, model.faces, system, gradients)
    masks = locality_masks(model, [shapes[n] for n in names])
    out = {name: d * m[:, None] for name, d, m in zip(names, disp, masks)}
    if model.identity_basis is None and "left_eye_opening" in model.parts:
        out = enforce_contacts(model, neutral, out)
    if corners and model.identity_basis is None and "mouth_opening" in model.parts:
        out = settle_mouth_corners(model, neutral, out)
    if model.identity_basis is None and "mouth_opening" in model.parts:
        out = keep_lips_in_order(model, neutral, out)
    normals = np.cross(neutral[model.faces[:, 1]] - neutral[model.faces[:, 0]],
                       neutral[model.faces[:, 2]] - neutral[model.faces[:, 0]])
    return unfold_shapes(model, neutral, out, normals, [n for n in out if n not in UNFOLD_EXEMPT])


def unfold_shapes(model: FaceModel, rest: np.ndarray, shapes: Mapping[str, np.ndarray], normals: np.ndarray,
                  names: list[str]) -> dict[str, np.ndarray]:
    """``shapes`` with those in ``names`` unfolded (``unfold``, each on its own: two at a time);
    the others as they are."""
    _adjacency_cached(model)     # built here, once, not by two threads at once
    valid = sizeable_triangles(normals)
    with ThreadPoolExecutor(max_workers=2) as pool:
        done = dict(zip(names, pool.map(lambda n: unfold(model, rest, shapes[n], normals, valid), names)))
    return {n: done.get(n, d) for n, d in shapes.items()}


# shapes that fold the surface by design: mouthClose alone pushes the lips through each other
# (ARKit plays it only on top of jawOpen) and the rolls turn a lip over the teeth
UNFOLD_EXEMPT = ("mouthClose", "mouthRollLower", "mouthRollUpper")


UNFOLD_ROUNDS = 30


def sizeable_triangles(rest_normals: np.ndarray) -> np.ndarray:
    """(f,) bool: triangles of at least a tenth of the median area (``rest_normals``: their
    unnormalised normals); a sliver's normal means nothing, so its turning over is not a fold."""
    area = np.linalg.norm(rest_normals, axis=1)
    return area > 0.1 * np.median(area)


def flipped_triangles(rest: np.ndarray, posed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangles whose normal turned over from ``rest`` to ``posed`` (slivers under a tenth of
    the median area are ignored: their normals mean nothing)."""
    e1, e2 = rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]]
    n0 = np.cross(e1, e2)
    n1 = np.cross(posed[faces[:, 1]] - posed[faces[:, 0]], posed[faces[:, 2]] - posed[faces[:, 0]])
    return np.flatnonzero((np.einsum("ij,ij->i", n0, n1) <= 0) & sizeable_triangles(n0))


def unfold(model: FaceModel, rest: np.ndarray, disp: np.ndarray, rest_normals: np.ndarray | None = None,
           sizeable: np.ndarray | None = None) -> np.ndarray:
    """Smooth a shape's displacement where it folds triangles over (eye corners of extreme
    drawn eyes, mostly): the folded triangles' vertices and their neighbours that the shape
    moves take the mean displacement of their neighbours, round after round, until nothing is
    folded (or ``UNFOLD_ROUNDS`` pass).  Only the triangles the shape moves are checked.
    ``rest_normals`` and ``sizeable`` (``sizeable_triangles`` of them), when the caller has them
    for many shapes."""
    if rest_normals is None:
        rest_normals = np.cross(rest[model.faces[:, 1]] - rest[model.faces[:, 0]],
                                rest[model.faces[:, 2]] - rest[model.faces[:, 0]])
    if sizeable is None:
        sizeable = sizeable_triangles(rest_normals)
    # most shapes fold nothing: one compiled pass over the triangles they move tells
    first = moved_turned_over(np.ascontiguousarray(rest_normals), sizeable, np.ascontiguousarray(rest, np.float64),
                              np.ascontiguousarray(disp, np.float64), model.faces)
    if len(first) == 0:
        return disp
    moved = np.any(disp != 0, axis=1)
    tri = np.flatnonzero(moved[model.faces].any(axis=1))
    faces = model.faces[tri]
    n0 = np.ascontiguousarray(rest_normals[tri])
    valid = sizeable[tri]

    def folded(d):
        return turned_over(n0, valid, np.ascontiguousarray(rest + d), faces)

    bad = np.searchsorted(tri, first)     # the same rows, among the moved triangles
    adj = _adjacency_cached(model)
    deg = cached_degrees(len(model.vertices), model.faces)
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


LOCAL_RINGS = (3, 6)   # full weight within 3 rings of what the template moves, none past 9


def locality_masks(model: FaceModel, template_shapes: list[np.ndarray]) -> np.ndarray:
    """(k, n) weights keeping each transferred shape where its template moves: 1 on the
    template's support grown by ``LOCAL_RINGS[0]`` vertex rings, fading to 0 over
    ``LOCAL_RINGS[1]`` more (geom.laplacian.ring_weights; a shape that moves everything keeps
    everything, one that moves nothing keeps nothing).  The least-squares transfer spreads
    sub-millimetre drift over the whole face otherwise.  The template's own (read-only) shapes'
    masks are computed once per process."""
    if not template_shapes:
        return np.zeros((0, len(model.vertices)))
    hit = _MASKS.lookup([model.faces] + list(template_shapes))
    if hit is not None:
        return hit
    support = np.stack([np.any(d != 0, axis=1) for d in template_shapes], axis=1)     # (n, k)
    masks = ring_weights(_adjacency_cached(model), support, *LOCAL_RINGS).T
    masks.setflags(write=False)
    if all(not d.flags.writeable for d in template_shapes):
        # the template's own read-only shapes (template_expressions): the same masks for every face
        _MASKS.put([model.faces] + list(template_shapes), masks)
    return masks


LIP_ORDER_EXEMPT = UNFOLD_EXEMPT + ("_detected",)
LIP_ORDER_ROUNDS = 3
LIP_ORDER_REGION_MM = 45.0


def lip_gap_change(up: np.ndarray, lo: np.ndarray, rest: np.ndarray, disp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How much a displacement ``disp`` (n, 3) opens the lips (+) or closes them (-): for
    each upper inner-lip vertex, its vertical motion less the lower contour's at the same rest
    x; for each lower vertex, the upper contour's less its own.  Linear in ``disp``."""
    ux, lx = rest[up, 0], rest[lo, 0]
    ou, ol = np.argsort(ux), np.argsort(lx)
    du, dl = disp[up, 1], disp[lo, 1]
    at_up = du - np.interp(ux, lx[ol], dl[ol])
    at_lo = np.interp(lx, ux[ou], du[ou]) - dl
    return at_up, at_lo


class _LipFill:
    """Moves the inner lip contours apart where they would pass each other, the mouth region
    following (biharmonic fill with the contours, the cavity and everything outside the mouth
    region fixed: one factorisation serves every shape)."""

    def __init__(self, model: FaceModel, rest: np.ndarray):

        self.model = model
        self.loop = np.asarray(model.parts["mouth_opening"])
        up, lo = loop_arc(self.loop, 78, 308, 13), loop_arc(self.loop, 78, 308, 14)
        self.up, self.lo = up[1:-1], lo[1:-1]      # the corners are one vertex, shared by both lips
        self.bag = np.asarray(model.parts.get("mouth_bag", np.zeros(0, np.int64)))
        centre = rest[mpt.INNER_LIPS].mean(axis=0)
        region = np.linalg.norm(rest - centre, axis=1) < LIP_ORDER_REGION_MM * 1e-3
        self.fixed = np.unique(np.concatenate([self.loop, self.bag, np.flatnonzero(~region)]))
        pos = {int(v): i for i, v in enumerate(self.fixed)}
        self.loop_rows = np.array([pos[int(v)] for v in self.loop])
        self.bag_rows = np.array([pos[int(v)] for v in self.bag], dtype=np.int64)
        self.n = len(rest)
        self._solver = None

    def handles(self, deficit_up: np.ndarray, deficit_lo: np.ndarray) -> np.ndarray:
        """(len(fixed), 3) handle values: each contour moves half the deficit (a little more,
        so the lips end just apart); the cavity rings hang from the lips as in the template."""
        corr = np.zeros((self.n, 3))
        corr[self.up, 1] = 0.5 * deficit_up * 1.05
        corr[self.lo, 1] = -0.5 * deficit_lo * 1.05
        block = np.zeros((len(self.fixed), 3))
        block[self.loop_rows] = corr[self.loop]
        if len(self.bag_rows):
            rings = len(self.bag) // len(self.loop)
            block[self.bag_rows[: rings * len(self.loop)]] = np.tile(corr[self.loop], (rings, 1))
            block[self.bag_rows[rings * len(self.loop):]] = corr[self.loop].mean(axis=0)
        return block

    def fill(self, blocks: list[np.ndarray]) -> list[np.ndarray]:

        if self._solver is None:            # factored once per fixed set, whatever the rounds and shapes
            self._solver = cached_bilaplacian_solver(self.n, self.model.faces, self.fixed)
        out = self._solver.solve(np.hstack(blocks))
        return [out[:, 3 * i:3 * i + 3] for i in range(len(blocks))]


def keep_lips_in_order(model: FaceModel, rest: np.ndarray, shapes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """No shape brings the inner lip contours closer together than at rest (the rolls and
    mouthClose excepted: closing onto jawOpen is their job).  On closed rest lips any
    differential motion of the two contours passes one lip through the other (a smile's
    corners, mostly); where a shape would, both contours move apart by half the deficit each
    and the mouth region follows (``_LipFill``).  Because every shape then opens or keeps the
    gap, so does every mix of them."""
    names = [n for n in shapes if n not in LIP_ORDER_EXEMPT]
    if not names:
        return shapes
    lf = _LipFill(model, rest)
    out = dict(shapes)
    for _ in range(LIP_ORDER_ROUNDS):
        todo, blocks = [], []
        for name in names:
            at_up, at_lo = lip_gap_change(lf.up, lf.lo, rest, out[name])
            if min(at_up.min(initial=0), at_lo.min(initial=0)) > -1e-6:
                continue
            todo.append(name)
            blocks.append(lf.handles(np.maximum(0.0, -at_up), np.maximum(0.0, -at_lo)))
        if not todo:
            break
        for name, fill in zip(todo, lf.fill(blocks)):
            out[name] = out[name] + fill
    return out


LIP_CLEARANCE_MM = 0.05


def order_rest_lips(model: FaceModel, vertices: np.ndarray) -> np.ndarray:
    """The rest face's upper inner lip lies above the lower one everywhere, the corners
    included (``lip_gap`` and the closing step look only at the middle 70 %): where the
    contours cross, they move apart to ``LIP_CLEARANCE_MM`` (``_LipFill``).  Otherwise the
    cavity, which opens from the lips, starts out through the other lip."""
    if "mouth_opening" not in model.parts:
        return vertices
    v = vertices
    for _ in range(LIP_ORDER_ROUNDS):
        lf = _LipFill(model, v)
        gap_u, gap_l = lip_gap_change(lf.up, lf.lo, v, v)     # the gap itself: "opened" from 0
        need = LIP_CLEARANCE_MM * 1e-3
        if min(gap_u.min(), gap_l.min()) >= 0.5 * need:
            break
        v = v + lf.fill([lf.handles(np.maximum(0.0, need - gap_u), np.maximum(0.0, need - gap_l))])[0]
    return v


def _adjacency_cached(model: FaceModel):
    """The template's vertex adjacency, built once per topology (geom.laplacian's cache)."""
    return cached_adjacency(len(model.vertices), model.faces)


def _bilaplacian_cached(model: FaceModel):
    """The template's uniform bi-Laplacian, built once per topology."""
    return cached_bilaplacian(len(model.vertices), model.faces)


def enforce_contacts(model: FaceModel, neutral: np.ndarray, shapes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Transferred gradients close a lid only as far as the template's lid did; on a face with
    taller eyes that leaves a gap.  For the contact shapes (blinks) the transferred result gets
    a biharmonic correction so its handles land exactly where the lids meet on *this* face."""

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
    expression from ``neutral`` (the fitted face) unless ``keep_expression``.  Runs with one
    BLAS thread: the rig's own threads and its sparse solves share the machine's cores."""
    with threadpool_limits(1, user_api="blas"):
        return _rig_face(model, neutral, scores, keep_expression)


def _rig_face(model: FaceModel, neutral: np.ndarray, scores: Mapping[str, float],
              keep_expression: bool) -> RigResult:
    shapes = template_expressions(model)
    removed: dict[str, float] = {}
    corrections: list[dict | None] = []
    known_clean: dict = {}
    uncrossed = None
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
                corrections.append({"step": "limit_removal", "scale": round(scale, 4)})
            rest = neutral - scale * taken
        # closing a wide-open mouth can fold the lip corners; putting the template's surface
        # back there reopens the lips a little: close and untangle again, a few times at most
        for attempt in range(CLOSE_ATTEMPTS):
            before = rest
            rest, closed = close_open_mouth(model, rest)
            if closed and attempt == 0:
                removed["lips_met_mm"] = closed   # > 0: gap closed, < 0: crossing undone
            corrections.append(correction_record("close_lips", before, rest, attempt=attempt))
            if attempt and not closed:
                break             # nothing left to close: the last attempt's face is untangled
            before = rest
            rest, left = untangle_rest(model, rest)
            uncrossed = rest if left == 0 else None       # no crossing left outside the cavity
            corrections.append(correction_record("untangle_rest", before, rest, attempt=attempt))
            if not closed:
                break
        before = rest
        rest = order_rest_lips(model, rest)
        corrections.append(correction_record("order_rest_lips", before, rest))
        before = rest
        rest = rebuild_mouth_bag(model, rest)
        corrections.append(correction_record("rebuild_cavity", before, rest))
        before = rest
        rest, left = untangle_rest(model, rest, cavity=True, uncrossed=uncrossed)
        corrections.append(correction_record("untangle_cavity", before, rest))
        if left == 0:
            # every triangle searched and none crossing: the shapes' checks need not search the
            # rest face again for crossings of its own
            known_clean = {"rest": (rest, np.zeros(0, np.int64))}
    basis = transfer_expressions(model, rest, shapes, template_gradients(model, shapes), corners=True)
    if model.identity_basis is None and "mouth_bag" in model.parts and MEND_SHAPES:
        clean: dict = dict(known_clean)
        mended = untangle_shapes(model, rest, basis, shapes, clean=clean)
        corrections.append(shape_corrections("mend_shapes", basis, mended))
        # smoothing a crossing apart can fold triangles over: unfold what the mending changed,
        # then mend the mixes once more (unfolding can undo a mix's mending)
        normals = np.cross(rest[model.faces[:, 1]] - rest[model.faces[:, 0]], rest[model.faces[:, 2]] - rest[model.faces[:, 0]])
        unfolded = unfold_shapes(model, rest, mended, normals,
                                 [n for n, d in mended.items() if n not in UNFOLD_EXEMPT and d is not basis[n]])
        corrections.append(shape_corrections("unfold_mended", mended, unfolded))
        basis = untangle_shapes(model, rest, unfolded, shapes, singles=False, clean=clean)
        corrections.append(shape_corrections("mend_mixes", unfolded, basis))
    full = {n: basis.get(n, np.zeros_like(neutral)) for n in mpt.ARKIT_NAMES}
    return RigResult(rest, full, removed, tuple(c for c in corrections if c))


# where the lips meet at each side, every shape's motion is made one smooth field of space
# (geom/spatial_field.settle_in_balls): within CORNER_CORE_MW of the corner, blended out by
# CORNER_RIM_MW (mouth widths), on a CORNER_SPACING_MW grid
CORNER_CORE_MW, CORNER_RIM_MW, CORNER_SPACING_MW = 0.10, 0.24, 0.06
# the lips part at the corners by design in these (settled, jawOpen stretched the corners:
# fold-free on 38 of the 66 evaldata faces instead of 49, and one face's open mouth crossed)
CORNER_EXEMPT = ("jawOpen", "mouthClose")


def settle_mouth_corners(model: FaceModel, rest: np.ndarray, shapes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each shape's displacement about the two inner-lip
    corners (MediaPipe 78 and 308) made a smooth field of space, so the upper and the lower lip
    move alike where they meet.  The transferred shapes moved one lip through the other beside
    the corners (the sample: jawForward 78 crossings, jawRight 48, mouthPressRight 53,
    mouthRollUpper 106, mouthShrugLower 17, all within about 3 mm of a corner), which the
    mending then smoothed apart round after round.  Part of the transfer, before
    ``keep_lips_in_order`` (whose rows must hold on the result); :data:`CORNER_EXEMPT` part
    the lips there by design and are left as they are.  The shapes that move nothing there are
    returned as they are (the same arrays)."""
    corners = rest[mpt.INNER_LIPS[[0, 10]]]
    width = float(np.linalg.norm(corners[0] - corners[1]))
    names = [n for n in shapes if n not in CORNER_EXEMPT]
    out = dict(shapes)
    if not names:
        return out
    # only the vertices within the balls' rim take part: settled on those alone (the same field,
    # fitted to the same points in the same order), put back into copies of the shapes they change
    near = np.flatnonzero(np.linalg.norm(rest[:, None, :] - corners[None], axis=2).min(axis=1)
                          < 1.001 * CORNER_RIM_MW * width)     # a hair wide: settle_in_balls decides
    settled = settle_in_balls(rest[near], np.stack([shapes[n][near] for n in names]), corners, CORNER_CORE_MW * width,
                              CORNER_RIM_MW * width, CORNER_SPACING_MW * width)
    for name, d in zip(names, settled):
        if not np.array_equal(d, shapes[name][near]):
            out[name] = shapes[name].copy()
            out[name][near] = d
    return out


def removal_that_keeps_lips_apart(model: FaceModel, neutral: np.ndarray, taken: np.ndarray) -> float:
    """The largest fraction (0..1) of the removal ``taken`` that leaves the lips uncrossed.
    An exaggerated drawn mouth can look to the fit like far more jawOpen than the template's
    shape means; taking all of it off would push the lower lip through the upper one."""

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


CLOSE_ATTEMPTS = 3
# combinations checked (and corrected) after transfer, besides every shape alone: the ones
# the rig is asked to keep clean, and the smile and jaw mixes that speech and laughter make
# (in this order: a larger mix is corrected after the smaller ones it contains, and its
# correction goes to the shapes it adds to the largest of those).  jawOpen+mouthFunnel (the
# "oo" of speech) comes before jawOpen alone, so its correction is shared by jawOpen and
# mouthFunnel (given to mouthFunnel alone, it made that shape close the sample's lips past
# each other by 0.4 mm); jawOpen alone comes before jawOpen+mouthClose (ARKit's closed lips on
# an open jaw), so that mix corrects mouthClose only
CHECKED_COMBOS = (
    ("mouthSmileLeft", "mouthSmileRight"),
    ("jawOpen", "mouthFunnel"),
    ("jawOpen",),
    ("jawOpen", "mouthClose"),
    ("jawOpen", "mouthSmileLeft", "mouthSmileRight"),
    ("eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthSmileLeft", "mouthSmileRight"),
    ("mouthPucker", "browInnerUp"),
)
# mouth widths around the mouth searched for crossings: the lips, their corners and the
# nostrils; for the jaw's shapes and for the mixes the cheeks and jaw line too
CHECK_RADIUS = {"mouth": 1.0, "wide": 1.9}
MEND_SHAPES = True       # untangle_shapes after transfer (the built-in template's faces)
MOVED_MM = 0.05          # a vertex a pose moves less than this counts as still
MIX_PASSES = 2           # rounds of (shapes alone in the mixes, then the mixes) after the first
# a posed shape's crossings are smoothed apart in small steps: a step of 0.8 (the rest face's)
# cleared as many but folded three times the triangles over (lip rims, measured on 66 faces)
MEND_STEP = 0.3
MEND_ROUNDS = 40
MEND_PATIENCE = 8


def untangle_shapes(model: FaceModel, rest: np.ndarray, shapes: dict[str, np.ndarray],
                    template_shapes: Mapping[str, np.ndarray], singles: bool = True,
                    clean: dict | None = None) -> dict[str, np.ndarray]:
    """Each shape that moves the mouth region, at weight 1, and each mix in ``CHECKED_COMBOS``
    is searched for the surface around the mouth (``CHECK_RADIUS``; the cavity included)
    passing through itself.  Where it does, it is smoothed apart (``smooth_apart``: the hidden
    cavity and the lips' seam give way first, the lips only where that is not enough), and the
    correction goes back into the shape; a mix's goes to the shapes it adds to the smaller mix
    before it, shared by how far each moves each vertex.  Shapes that fold by design
    (UNFOLD_EXEMPT) are not checked alone (mouthClose crosses the lips without jawOpen), only in
    mixes.  ``template_shapes`` tell which shapes move the lips.  ``singles=False`` skips the
    first check of every shape alone: the mixes only, and the shapes in them.
    ``clean`` (pass the same dict to several calls) remembers the poses found clean, or left
    clean by their correction (no crossing left in the search that smoothed them), with the
    shape arrays they were clean with: a pose whose shapes are still those very arrays is not
    searched again; under the key ``"rest"`` it also keeps the rest face's own crossing
    vertices (searched once per ``rest``), which every pose's search includes, and under
    ``"moves_lips"`` the shapes that move the lips (worked out once per ``rest``).

    Smoothing, not the template's surface (``patch_from_template``, as for the rest face):
    the template's lips are 4-5 mm apart, and patches of it reopened the closed lips of a smile
    until MediaPipe no longer read it as one (0.40 -> 0.03 on the sample).

    A linear rig cannot be clean in every mix: these are the poses checked, and a correction
    for a mix can undo a shape alone (the shapes in the mixes are checked once more, and the
    mixes last)."""

    bag = model.parts["mouth_bag"]
    free = np.zeros(len(rest), bool)
    free[bag] = True
    seam = np.zeros(len(rest), bool)
    seam[model.parts["mouth_opening"]] = True
    lips = rest[mpt.INNER_LIPS]
    dist = np.linalg.norm(rest - lips.mean(axis=0), axis=1) / np.ptp(lips[:, 0])
    edge = float(np.median(np.linalg.norm(rest[model.faces[:, 0]] - rest[model.faces[:, 1]], axis=1)))
    searches = {}
    for radius in set(CHECK_RADIUS.values()):
        near = dist < radius
        # the cavity is searched too (jawOpen shows it), and always solved for, never held
        faces = model.faces[(near | free)[model.faces].all(axis=1)]
        searches[radius] = (faces, near & ~free)
    known = {} if clean is None else clean
    seen_lips = known.get("moves_lips")
    if seen_lips is not None and seen_lips[0] is rest and seen_lips[1] is template_shapes:
        moves_lips = seen_lips[2]             # worked out by an earlier call on this rest face
    else:
        near_mouth = dist < CHECK_RADIUS["mouth"]
        moves_lips = {n for n in shapes
                      if np.linalg.norm(template_shapes[n][near_mouth & ~free], axis=1).max() > 1e-4}
        known["moves_lips"] = (rest, template_shapes, moves_lips)
    # a pose can cross only where it moves something: the rest face crosses nowhere else (its
    # own crossings, if any are left, are searched in every pose, as everything used to be)
    if known.get("rest", (None,))[0] is not rest:
        known["rest"] = (rest, crossing_vertices(rest, searches[CHECK_RADIUS["wide"]][0])[1])
    rest_crossing = np.zeros(len(rest), bool)
    rest_crossing[known["rest"][1]] = True

    def mend(group, out):
        """The correction (n, 3) that clears ``group`` posed on ``out`` (zeros when clean), and
        whether the pose is clean with it (no crossing left among the faces searched)."""
        seen = known.get(group)
        if seen is not None and all(a is out[n] for a, n in zip(seen, group)):
            return np.zeros_like(rest), True
        posed = rest + sum(out[n] for n in group)
        wide = len(group) > 1 or group[0].startswith("jaw")
        faces, movable = searches[CHECK_RADIUS["wide" if wide else "mouth"]]
        # the rest face is clean: only what this pose moves (and what lies near it) can cross
        far, moving = pose_motion(posed, rest, MOVED_MM * 1e-3)
        near = faces_near(posed, faces, far & movable, 4 * edge)
        if len(near) < 0.7 * len(faces):
            faces = faces[near]
        moving |= rest_crossing
        mended, left = smooth_apart(posed, faces, movable | free, free, seam, moving)
        delta = mended - posed
        if not np.any(delta):
            known[group] = tuple(out[n] for n in group)
        return delta, left == 0

    def corrected(group, delta, cleared):
        """After ``group``'s correction went into ``out``: a pose it cleared is known clean with
        the shapes as they are now (the search that cleared it is the one a check would run)."""
        if cleared:
            known[group] = tuple(out[n] for n in group)

    out = dict(shapes)
    alone = [n for n in shapes if n in moves_lips and n not in UNFOLD_EXEMPT] if singles else []
    # the shapes alone are independent of each other: two at a time (numpy and the compiled
    # crossing search let go of the GIL)
    with ThreadPoolExecutor(max_workers=2) as pool:
        for name, (delta, cleared) in zip(alone, pool.map(lambda n: mend((n,), shapes), alone)):
            out[name] = out[name] + delta
            corrected((name,), delta, cleared)
        # the mixes in order, smallest first: each one's correction goes to the shapes it adds to
        # the mixes before it (those are clean already and stay so).  Then the shapes alone in the
        # mixes are checked again (a mix's correction may have undone one), and the mixes once more
        # if that changed anything: the mixes are mended last
        mixes = [g for g in CHECKED_COMBOS if all(n in out for n in g)]
        members = sorted({n for g in mixes for n in g if n in moves_lips and n not in UNFOLD_EXEMPT}, key=list(out).index)

        def mend_mixes() -> bool:
            changed, done = False, []
            for group in mixes:
                delta, cleared = mend(group, out)
                if np.any(delta):
                    changed = True
                    inner = max((d for d in done if set(d) < set(group)), key=len, default=())
                    takers = [n for n in group if n not in inner and n in moves_lips] or list(group)
                    for n, w in zip(takers, _shares(out, takers)):
                        out[n] = out[n] + w[:, None] * delta
                    corrected(group, delta, cleared)
                done.append(group)
            return changed

        mend_mixes()
        for _ in range(MIX_PASSES):
            changed = False
            # each shape alone again: independent of each other, two at a time too
            current = dict(out)
            for name, (delta, cleared) in zip(members, pool.map(lambda n: mend((n,), current), members)):
                if np.any(delta):
                    out[name] = out[name] + delta
                    corrected((name,), delta, cleared)
                    changed = True
            if not changed or not mend_mixes():
                break
    return out


def smooth_apart(vertices: np.ndarray, faces: np.ndarray, movable: np.ndarray, hidden: np.ndarray,
                 seam: np.ndarray, moving: np.ndarray | None = None) -> np.ndarray:
    """A posed face's crossings among ``faces`` smoothed apart (intersections.untangle, steps of
    ``MEND_STEP``).  A route is two passes: first only the hidden vertices of the crossings that
    involve hidden ones move, then every ``movable`` vertex of what is left.  Three routes are
    tried in turn, and the first that clears the pose (else the one leaving fewest) is kept:

    1. hidden = the cavity (``hidden``) and the line where the lips meet (``seam``), and a vertex
       outside the cavity is smoothed among its neighbours outside it only (untangle's
       ``behind``);
    2. the same hidden set, plain smoothing;
    3. the cavity alone hidden, plain smoothing.

    The seam counts as hidden because, with the lips closed, the cavity's first ring crosses
    the lip surface right at it (the lips' inner rim rolls over the seam at a corner): moving
    the cavity alone cannot clear that, and with the lips closed the seam is out of sight.
    Smoothing the lips among their own neighbours keeps them from being pulled into the cavity
    (which folded their rims); where that does not clear a pose, the plainer routes may.
    Measured on the 66 evaldata avatars (bench_intersections --all): the cavity-only route
    alone left the cavity crossing the lips on 7-10 of them.

    ``moving`` (n,) bool: the vertices the pose moves off a clean rest face
    (``untangle_start``): the first search looks only at crossings that involve them.
    Returns the vertices and the number of crossings left among the triangles searched."""

    neighbours: dict[bool, tuple] = {}     # the routes' two smoothing adjacencies, built once
    start = untangle_start(vertices, faces, movable, moving)    # and their first passes' first search
    if not movable.any() or len(start[3]) == 0:
        return np.array(vertices, dtype=np.float64), 0

    def route(moves_first: np.ndarray, front_only: bool) -> tuple[np.ndarray, int]:
        behind = hidden if front_only else None
        if front_only not in neighbours:
            neighbours[front_only] = smoothing_neighbours(len(vertices), faces, behind)
        out, left = untangle(vertices, faces, movable, rounds=MEND_ROUNDS, step=MEND_STEP, hidden=moves_first,
                             behind=behind, patience=MEND_PATIENCE, neighbours=neighbours[front_only],
                             start=start)
        if left:
            out, left = untangle(out, faces, movable, rounds=MEND_ROUNDS, step=MEND_STEP, behind=behind,
                                 patience=MEND_PATIENCE, neighbours=neighbours[front_only])
        return out, left

    best, best_left = None, None
    for moves_first, front_only in ((hidden | seam, True), (hidden | seam, False), (hidden, False)):
        out, left = route(moves_first, front_only)
        if best is None or left < best_left:
            best, best_left = out, left
        if not left:
            break
    return best, best_left


def _shares(shapes: Mapping[str, np.ndarray], names: list[str]) -> np.ndarray:
    """(len(names), n) per-vertex shares of a correction among shapes: by how far each moves
    each vertex (equal where none moves it)."""
    mags = np.stack([np.linalg.norm(shapes[n], axis=1) for n in names])
    total = mags.sum(axis=0)
    return np.where(total > 1e-12, mags / np.maximum(total, 1e-12), 1.0 / len(names))


def untangle_rest(model: FaceModel, vertices: np.ndarray, cavity: bool = False,
                  uncrossed: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Where taking the expression off and closing the lips left the face passing through
    itself (lip corners, mostly; nostrils of some drawn faces), it is smoothed apart, or where
    that fails the template's surface is put back there, bent to fit
    (intersections.patch_from_template).  The mouth cavity is always
    solved for, never held; it is searched only with ``cavity`` (once it has been laid out
    afresh by ``rebuild_mouth_bag``: before that its crossings mean nothing).  ``uncrossed``:
    an earlier version of the face known to cross nowhere outside the cavity: only crossings
    that involve what changed since, or the cavity, are searched for at first.  Returns the
    vertices and the number of crossings left among the triangles searched."""
    faces, free = model.faces, None
    if "mouth_bag" in model.parts:
        if not cavity:
            faces = faces[~np.isin(faces, model.parts["mouth_bag"]).any(axis=1)]
        free = np.zeros(len(vertices), bool)
        free[model.parts["mouth_bag"]] = True
    movable = np.ones(len(vertices), bool) if free is None else ~free
    moving = None
    if uncrossed is not None:
        moving = np.any(vertices != uncrossed, axis=1)
        if free is not None:
            moving |= free
    return mend_crossings(vertices, faces, model.vertices, _bilaplacian_cached(model), movable, free, moving)


def mend_crossings(vertices: np.ndarray, faces: np.ndarray, reference: np.ndarray, bilaplacian,
                   movable: np.ndarray, free: np.ndarray | None,
                   moving: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """``vertices`` with its crossings among ``faces`` undone: a few crossings smooth apart
    with small changes (intersections.untangle, ``movable`` vertices); a tangle (a drawn grin
    closed) needs the ``reference`` surface, which also takes the face's own shape there
    (intersections.patch_from_template), so only where smoothing fails; what that leaves is
    smoothed once more.  ``moving``: as untangle_start's (only crossings that involve them can
    exist).  Returns the vertices and the number of crossings left."""

    start = untangle_start(vertices, faces, movable, moving)
    out, rows = untangle_rows(vertices, faces, movable, start=start)
    left = len(rows)
    if left:
        # where untangle searched every one of ``faces`` (those near the movable vertices), what
        # it leaves is every crossing among them: the patch's first search
        every = len(start[0]) == len(faces)
        out, left = patch_from_template(out, faces, reference, bilaplacian, free=free, crossings=rows if every else None)
    if left:
        out, left = untangle(out, faces, movable)
    return out, left


def rebuild_mouth_bag(model: FaceModel, vertices: np.ndarray) -> np.ndarray:
    """The mouth cavity laid out afresh behind the rest face's lips (template_builtin's
    ``mouth_bag_rings``).  Closing the lips and untangling them drag the cavity's rings along
    until they fold; the cavity is hidden geometry whose only job is to be a clean pocket behind
    the lips (and to hold the tongue), so it is rebuilt from the lips rather than repaired."""

    if "mouth_bag" not in model.parts or "mouth_opening" not in model.parts:
        return vertices
    loop = model.parts["mouth_opening"]
    upper = model.vertices[loop, 1] > model.vertices[loop, 1].mean()
    bag = model.parts["mouth_bag"]
    out = vertices.copy()
    out[bag] = mouth_bag_rings(vertices[loop], upper)
    # a lip corner reaching far back can fold the deep rings over the tip, and the first ring
    # can start out through a lip at a corner: smooth the cavity (only) apart there
    movable = np.zeros(len(out), bool)
    movable[bag] = True
    return untangle(out, model.faces, movable)[0]


LIP_GAP_TO_CLOSE = 0.06   # of the mouth width: a rest mouth open wider than this is closed


LIP_CROSSING_TO_FIX = 0.0005  # metres: lips crossed by more than this are brought together


def close_open_mouth(model: FaceModel, vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Close lips that are still apart after the expression is removed (a photo showing teeth),
    or that crossed (an over-removed open mouth): the inner lip contours meet half way, the
    mouth region follows (biharmonic fill).  Returns the vertices and the largest lip gap or
    crossing fixed, in millimetres (0 when nothing was done)."""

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

"""The rig stage for the ICT-FaceKit template (paper Sec. 3.3 on a full head).

ICT ships 53 sculpted shapes (``model.ict_expressions``; ``model.expressions`` holds them under
ARKit's names, with ``browInnerUp`` and ``cheekPuff`` merged from their halves).  They are moved
onto the user's head as follows, always on the *welded* topology (``weld[faces]``, so a UV seam
can never open; every seam copy takes its representative's displacement, ``D[weld]``):
* **skin** (face, head and neck, eye and mouth sockets: the connected surface the fine stage
  deforms, :func:`toonface.fit.fine_head.head_system`): deformation transfer (paper Eq. 14-16,
  :mod:`toonface.geom.deformation_transfer`; one factorisation, all shapes solved together).  The
  transfer is restricted to the part of the skin any ICT shape moves (more than
  ``SUPPORT_M``) grown by ``MARGIN_RINGS`` vertex rings; the back of the head and the lower neck
  keep zero displacement.  Each transferred shape is then faded to zero outside its own support
  grown by :data:`toonface.templates.builtin.rig.LOCAL_RINGS` rings, as the built-in rig does (the least-squares
  solve spreads sub-millimetre drift otherwise).
* **blinks with lid contact** (``lid_contact=True``, the MakeHuman template, whose hm08 lids have
  margin rims, :func:`lid_margins`): each eyeBlink is transferred again on its own support with
  the lids' closure as equality rows of the solve (:func:`blink_with_contact`: the upper margin
  strip comes down over the lower one, in front of it and overlapping it in height, the lower
  rim held where the plain transfer puts it and the support's outer ring still), instead of
  :func:`close_lids` after the transfer.
* **lips held in contact** (``lip_pairs``, the MakeHuman template, whose hm08 lips touch at
  rest): rows on the transfer's own factorisation keep every shape but jawOpen and mouthClose
  from squeezing a facing inner lip pair through contact (:func:`keep_lips_apart`).
* **parts lying on the skin** (lashes, lacrimal fluid, eye blend and occlusion meshes): the
  displacement of their nearest skin vertices (the same inverse-distance mix of 4 the fine stage
  carries them with), so they follow the user's lids.
* **rigid inner parts** (teeth, gums and tongue): ICT's own displacement of those vertices,
  carried through the similarity that maps ICT's neutral part onto the user's (the fine stage
  placed it by one).  For a rigid motion of ICT's part this is exactly that motion conjugated
  into the user's frame, so the lower teeth and tongue turn with ``jawOpen`` rigidly and the
  upper teeth stay; the gums keep ICT's non-rigid split (upper still, lower with the jaw).
* **eyeballs**: no facial shape moves them (nor does any of ICT's); ``eyeLook*`` turn them
  about their centre (least-squares sphere through the sclera) as the built-in rig does
  (:data:`toonface.templates.builtin.rig.GAZE_DEG`), while the transferred ICT shape moves the lids with the gaze.
* **tongueOut**: ICT has no tongue shape, so a procedural one: the tongue (the gums-and-tongue
  vertices ICT's ``jawOpen`` moves, minus the lower gums' outer rim region that stays attached
  to the teeth) slides forward ``TONGUE_OUT_M`` out of the mouth, fading to zero at its root,
  plus ``0.25 * jawOpen`` so the mouth opens for it.

Neutralisation (``keep_expression=False``): the morphable coarse fit already explains the
detected expression with ICT's own shapes, ``coarse = S0 + A_id alpha + A_exp beta``.  The rest
head is the fitted head minus ``A_exp beta`` for the shapes :data:`toonface.templates.builtin.rig.NEUTRALISED`
names (not gaze, squint, wide or cheek squint: see there), which removes exactly what the coarse
stage added, and keeps the fine stage's per-vertex detail.  (:func:`toonface.templates.builtin.rig.estimate_expression`
compares landmarks with the template's *mean* face, which for a morphable template also holds the
identity difference, so it is not used here.)  The shapes are then transferred once, onto that
rest head.
"""
from __future__ import annotations

from types import SimpleNamespace
from typing import Mapping

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from toonface.fit.fine_head import head_system
from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.deformation_transfer import EqualityRows, transfer, transfer_system, transfer_with_handles
from toonface.geom.laplacian import adjacency, ring_weights, uniform_laplacian
from toonface.landmarks import topology as mpt
from toonface.templates.builtin.rig import LOCAL_RINGS, NEUTRALISED, RigResult, gaze_shapes
from toonface.types import FaceModel

NOISE_M = 1e-6           # ICT displacements below a micrometre are treated as none
SUPPORT_M = 1e-4          # a vertex an ICT shape moves by more than 0.1 mm is in its support
DROP_M = 5e-5            # transferred displacements under 0.05 mm are set to zero
MARGIN_RINGS = 4          # rings of skin around the union of the supports that are transferred too
NEUTRALISE_MIN = 0.02     # coarse expression weights below this are left in the face
TONGUE_OUT_M = 0.025      # how far the procedural tongueOut pushes the tongue tip forward
TONGUE_OUT_JAW = 0.25     # jawOpen mixed into tongueOut
INNER_GROUPS = (("teeth_upper",), ("teeth_lower",), ("gums_tongue",))
EYEBALLS = (("left", "eyeball_left", "sclera_left"), ("right", "eyeball_right", "sclera_right"))


class _IctRigSystem:
    """Per-model precomputation (topology only): the transferred skin region, its faces,
    adjacency, the parts' vertex sets."""

    def __init__(self, model: FaceModel):
        n = len(model.vertices)
        weld = model.weld if model.weld is not None else np.arange(n)
        self.weld = weld
        head = head_system(model)
        self.head = head
        skin = head.skin                                   # welded ids
        in_skin = np.zeros(n, bool)
        in_skin[skin] = True
        wf = weld[model.faces]
        ok = (wf[:, 0] != wf[:, 1]) & (wf[:, 1] != wf[:, 2]) & (wf[:, 0] != wf[:, 2])
        wf = wf[ok]
        skin_faces = wf[np.all(in_skin[wf], axis=1)]
        adj = adjacency(n, skin_faces)
        self.adj = adj
        self.skin_faces = skin_faces
        # the union of what ICT's shapes move, grown by a margin
        moved = np.zeros(n, bool)
        for d in model.expressions.values():
            moved |= np.einsum("ij,ij->i", d, d) > SUPPORT_M ** 2
        region = moved & in_skin
        for _ in range(MARGIN_RINGS):
            region |= (adj @ region.astype(np.float64) > 0) & in_skin
        tri = skin_faces[np.all(region[skin_faces], axis=1)]
        used = np.unique(tri)
        self.region = used                                 # welded ids transferred
        local = np.full(n, -1, np.int64)
        local[used] = np.arange(len(used))
        self.region_faces = local[tri]
        src = model.vertices[used]
        # drop triangles with (numerically) no area: their frames are singular
        e1 = src[self.region_faces[:, 1]] - src[self.region_faces[:, 0]]
        e2 = src[self.region_faces[:, 2]] - src[self.region_faces[:, 0]]
        area = np.linalg.norm(np.cross(e1, e2), axis=1)
        self.region_faces = self.region_faces[area > 1e-14]
        self.inner = []
        for names in INNER_GROUPS:
            names = [p for p in names if p in model.parts]
            if names:
                self.inner.append(np.unique(weld[np.concatenate([model.parts[p] for p in names])]))
        self.eyes = []
        for side, ball, sclera in EYEBALLS:
            if ball in model.parts:
                members = np.unique(weld[model.parts[ball]])
                sc = np.unique(weld[model.parts.get(sclera, model.parts[ball])])
                self.eyes.append((side, members, sc))
        self.tongue = _tongue_vertices(model, weld)
        self.lids: dict = {}    # side -> _LidSystem or None, built on first use (lid_system)


_SYSTEMS: dict[int, tuple[FaceModel, _IctRigSystem]] = {}


def rig_system(model: FaceModel) -> _IctRigSystem:
    hit = _SYSTEMS.get(id(model))
    if hit is None or hit[0] is not model:
        _SYSTEMS.clear()
        hit = (model, _IctRigSystem(model))
        _SYSTEMS[id(model)] = hit
    return hit[1]


def _tongue_vertices(model: FaceModel, weld: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ids, weights): the tongue's welded vertices and a weight rising from 0 at its root to 1
    at its tip.  The tongue is the part of ``gums_tongue`` that jawOpen moves and that lies
    inside the lower dental arch (further from the teeth than the gums are)."""
    if "gums_tongue" not in model.parts or "jawOpen" not in model.expressions:
        return np.zeros(0, np.int64), np.zeros(0)
    from scipy.spatial import cKDTree

    gt = np.unique(weld[model.parts["gums_tongue"]])
    v = model.vertices
    moved = np.linalg.norm(model.expressions["jawOpen"][gt], axis=1) > 1e-3
    cand = gt[moved]
    if "teeth_lower" in model.parts and len(cand):
        teeth = v[np.unique(weld[model.parts["teeth_lower"]])]
        dist, _ = cKDTree(teeth).query(v[cand])
        cand = cand[dist > 0.004]   # the lower gums hug the teeth; the tongue sits inside the arch
    if not len(cand):
        return cand, np.zeros(0)
    z = v[cand, 2]
    lo, hi = np.percentile(z, 5), z.max()
    w = np.clip((z - lo) / max(hi - lo, 1e-9), 0.0, 1.0) ** 1.5
    return cand, w


def sphere_centre(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere: centre (3,) and radius."""
    a = np.column_stack([2 * points, np.ones(len(points))])
    b = np.einsum("ij,ij->i", points, points)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def neutralise(model: FaceModel, fitted: np.ndarray, coefficients: Mapping[str, float] | None
               ) -> tuple[np.ndarray, dict[str, float]]:
    """The fitted head minus ICT's shapes times the coarse fit's weights (those in NEUTRALISED)."""
    rest = np.array(fitted, dtype=np.float64, copy=True)
    removed: dict[str, float] = {}
    for name, w in (coefficients or {}).items():
        if name in NEUTRALISED and name in model.expressions and w >= NEUTRALISE_MIN:
            rest -= float(w) * model.expressions[name]
            removed[name] = float(w)
    return rest, removed


LID_REGION_M = 0.02       # the blink correction is spread over skin within this of the lid line


def lid_pairs(model: FaceModel, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Welded (upper, lower) lid-margin vertex pairs of one eye (MediaPipe's 7 inner contour
    pairs through the dense correspondence: upper ``k`` faces lower ``8 - k``) and its 2 corners."""
    upper_ids = mpt.LEFT_EYE_UPPER if side == "Left" else mpt.RIGHT_EYE_UPPER
    lower_ids = mpt.LEFT_EYE_LOWER if side == "Left" else mpt.RIGHT_EYE_LOWER
    lv = model.landmark_vertices
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    upper = weld[lv[upper_ids[1:-1]]]
    lower = weld[lv[lower_ids[7:0:-1]]]
    corners = weld[lv[[lower_ids[0], lower_ids[-1]]]]
    return upper, lower, corners


def close_lids(model: FaceModel, sysm: "_IctRigSystem", rest: np.ndarray, shape: np.ndarray,
               side: str) -> np.ndarray:
    """Transferred gradients close a lid only as far as ICT's lid travels; on a taller eye a gap
    stays.  Move the upper lid margin to where ICT's closed lid sits relative to the lower lid
    (ICT's closed-state offset added to the user's blinked lower lid), the lower lid and the
    corners fixed, the correction spread biharmonically over the skin near the lid."""
    import scipy.sparse.linalg as spla

    upper, lower, corners = lid_pairs(model, side)
    if np.any(upper < 0) or np.any(lower < 0):
        return shape
    ict = model.vertices + model.expressions[f"eyeBlink{side}"]
    target = rest[lower] + shape[lower] + (ict[upper] - ict[lower])
    corr = target - (rest[upper] + shape[upper])
    handles = np.concatenate([upper, lower, corners])
    values = np.vstack([corr, np.zeros((len(lower) + len(corners), 3))])
    # region: skin within LID_REGION_M of the lid line (on the rest head)
    skin = sysm.head.skin
    line = rest[np.concatenate([upper, lower])]
    d = np.min(np.linalg.norm(rest[skin][:, None] - line[None], axis=2), axis=1)
    region = skin[d < LID_REGION_M]
    n = len(rest)
    local = np.full(n, -1, np.int64)
    local[region] = np.arange(len(region))
    tri = sysm.skin_faces[np.all(local[sysm.skin_faces] >= 0, axis=1)]
    lap = uniform_laplacian(len(region), local[tri])
    q = (lap.T @ lap).tocsr()
    # the region's rim stays put as well
    inside = np.zeros(n, bool)
    inside[region] = True
    rim = region[np.asarray(sysm.adj[region] @ (~inside).astype(float)).ravel() > 0]
    fixed_ids = np.concatenate([handles, rim[~np.isin(rim, handles)]])
    fixed_vals = np.vstack([values, np.zeros((len(fixed_ids) - len(handles), 3))])
    fl = local[fixed_ids]
    keep = fl >= 0
    fl, fixed_vals = fl[keep], fixed_vals[keep]
    free = np.setdiff1d(np.arange(len(region)), fl)
    x = np.zeros((len(region), 3))
    x[fl] = fixed_vals
    rhs = -(q[free][:, fl] @ fixed_vals)
    x[free] = spla.spsolve(q[free][:, free].tocsc(), rhs).reshape(len(free), 3)
    out = shape.copy()
    out[region] += x
    return out


LID_STRIP_RINGS = 3       # hm08's lid margin is a flat strip three vertex rows deep (rim + 2 rings)
# shut, the upper rim ends LID_FRONT_M in front of the lower strip's front edge: room for what
# eyeSquint, cheekSquint and eyeLookDown add to a shut blink (the lower lid rises 2-3 mm and comes
# 1 mm forward, its front skin bulging below the rim).  3 mm rather than 1.5: surface crossings
# over the sample, the mean bust and four fitted faces, blink + eyeSquint 637 -> 372, +
# eyeLookDown 341 -> 189, + cheekSquint 201 -> 84, and from the front the squint's lower lid no
# longer shows through the shut upper one; eyeball pixels seen between the shut lids from the
# front the same, from 30 degrees below more (4 avatars, 512 px frames: 60 -> 140).  4.5 mm
# crossed less still but drew a dark line under the lid; a deeper overlap (2 mm) crossed more
LID_FRONT_M = 3e-3
LID_OVERLAP_M = 1e-3      # ... and this far below the lower rim: the upper lid closes over the lower one
LID_GAP_M = 3e-4          # within LID_CORNER_M's core of a corner it rests this far above the lower rim
LID_CORNER_M = (0.002, 0.005)   # stacked within 2 mm of an eye corner, overlapping beyond 5 mm (as
                                # makehuman.contacts.SHAPE_CORNER, the blinks' corner balls)


def split_loop(model: FaceModel, part: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Welded ``(upper, lower, corners)`` vertex ids of a loop part (``model.parts[part]``,
    ordered round an opening: an eye's rim, the lips' contact ring) split at its extreme
    vertices in x into the upper and the lower arc, each without the corners; None where the
    model has no such loop or an arc is empty."""
    loop = model.parts.get(part)
    if loop is None or len(loop) < 6:
        return None
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    loop = weld[np.asarray(loop)]
    x = model.vertices[loop, 0]
    i, j = sorted((int(np.argmin(x)), int(np.argmax(x))))
    arc_a, arc_b = loop[i + 1:j], np.concatenate([loop[j + 1:], loop[:i]])
    if len(arc_a) == 0 or len(arc_b) == 0:
        return None
    y = model.vertices[:, 1]
    upper, lower = (arc_a, arc_b) if y[arc_a].mean() > y[arc_b].mean() else (arc_b, arc_a)
    return upper, lower, loop[[i, j]]


def lid_margins(model: FaceModel, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Welded ``(upper, lower, corners)`` vertex ids of one eye's lid margins (``side`` "Left" or
    "Right"): the rim loop ``parts["left_eye_opening"]`` split at its inner and outer corner
    (:func:`split_loop`); None where the model has no such rim (ICT)."""
    return split_loop(model, f"{side.lower()}_eye_opening")


def _ring_distance(adj, seed: np.ndarray, allowed: np.ndarray, depth: int) -> np.ndarray:
    """(n,) edge-ring distance from ``seed`` through ``allowed`` vertices (depth + 1 past ``depth``)."""
    dist = np.full(adj.shape[0], depth + 1)
    reached = np.zeros(adj.shape[0], bool)
    reached[seed] = True
    dist[seed] = 0
    for ring in range(1, depth + 1):
        grown = (reached | (adj @ reached.astype(float) > 0)) & allowed
        dist[grown & ~reached] = ring
        reached |= grown
    return dist


class _LidSystem:
    """One eye's blink solve, topology only: the welded skin the template's blink moves
    (its locality support, :func:`_locality`), with the ring outside it (held still), its
    triangles, and the lid margin strips (local ids): ``strips[r]`` = (upper, lower) skin
    vertices ``r`` rings from the upper / lower margin arc and further from the other arc;
    ``corners``: the eye's two corner vertices (local ids)."""

    def __init__(self, model: FaceModel, sysm: _IctRigSystem, side: str, margins):
        n = len(model.vertices)
        weight = _locality(sysm, [model.expressions[f"eyeBlink{side}"]])[0]
        in_skin = np.zeros(n, bool)
        in_skin[sysm.head.skin] = True
        region = (weight > 0) & in_skin
        ring = (sysm.adj @ region.astype(float) > 0) & in_skin & ~region
        used = region | ring
        tri = sysm.skin_faces[np.all(used[sysm.skin_faces], axis=1) & region[sysm.skin_faces].any(axis=1)]
        v = model.vertices
        area = np.linalg.norm(np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]), axis=1)
        tri = tri[area > 1e-14]
        self.ids = np.unique(tri)
        local = np.full(n, -1, np.int64)
        local[self.ids] = np.arange(len(self.ids))
        self.faces = local[tri]
        self.still = local[self.ids[ring[self.ids]]]
        weld = model.weld if model.weld is not None else np.arange(n)
        outer = in_skin.copy()     # the lid's outer skin: not the eye socket behind the margin
        outer[weld[np.asarray(model.parts.get(f"eye_cavity_{side.lower()}", []), np.int64)]] = False
        upper, lower, corners = margins
        outer[corners] = False
        du = _ring_distance(sysm.adj, upper, outer & region, LID_STRIP_RINGS)
        dl = _ring_distance(sysm.adj, lower, outer & region, LID_STRIP_RINGS)
        self.strips = []
        for r in range(LID_STRIP_RINGS):
            up = np.flatnonzero((du == r) & (dl > r))
            lo = np.flatnonzero((dl == r) & (du > r))
            self.strips.append((local[up], local[lo]))
        self.corners = local[corners]
        self.ok = all(np.all(u >= 0) and np.all(lo >= 0) and len(u) and len(lo) >= 2 for u, lo in self.strips)


def lid_system(model: FaceModel, side: str) -> _LidSystem | None:
    """The cached :class:`_LidSystem` of ``side``'s eye (None without lid margins)."""
    sysm = rig_system(model)
    if side not in sysm.lids:
        margins = lid_margins(model, side)
        lids = _LidSystem(model, sysm, side, margins) if margins is not None else None
        sysm.lids[side] = lids if lids is not None and lids.ok else None
    return sysm.lids[side]


def contact_rows(upper: np.ndarray, lower: np.ndarray, x_upper: np.ndarray, x_lower: np.ndarray,
                 n: int) -> sp.csr_matrix:
    """(len(upper), n) rows ``X[u] - ((1 - t) X[a] + t X[b])``: each upper vertex minus the point
    at its own x on the lower polyline (its vertices ``lower`` ordered by ``x_lower``; an x past
    the polyline's ends takes its end vertex)."""
    order = np.argsort(x_lower)
    lo, xl = lower[order], x_lower[order]
    k = np.clip(np.searchsorted(xl, x_upper) - 1, 0, len(xl) - 2)
    t = np.clip((x_upper - xl[k]) / np.maximum(xl[k + 1] - xl[k], 1e-12), 0.0, 1.0)
    m = len(upper)
    rows = np.repeat(np.arange(m), 3)
    cols = np.column_stack([upper, lo[k], lo[k + 1]]).ravel()
    vals = np.column_stack([np.ones(m), t - 1.0, -t]).ravel()
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, n))


def blink_with_contact(model: FaceModel, lids: _LidSystem, rest: np.ndarray, source: np.ndarray,
                       align, plain: np.ndarray) -> np.ndarray:
    """The blink transferred with the lids' closure as equality rows of the solve (Eq. 16 with
    constraints, :func:`toonface.geom.deformation_transfer.transfer_with_handles`).

    Shut, the upper lid closes *over* the lower one, as real lids do: row ``r`` of the upper
    margin strip comes down in front of row ``r`` of the lower one (each pair at the upper
    vertex's rest x), the upper rim ending :data:`LID_FRONT_M` in front of the lower strip's
    front edge (its last row) and :data:`LID_OVERLAP_M` below the lower rim.  Each strip keeps
    its rest shape: in depth, the upper row keeps what it stood in front of the upper rim and
    the lower row what it stood behind the lower strip's front edge; in height, the upper row
    keeps what it stood above the upper rim less what the lower row stands above the lower rim
    (where positive), so a strip the fit turned upright stays upright.  Towards the eye's
    corners, where the two lids join, the pairs go over to the stacked closure (each pair's rest
    depth apart, the upper rim :data:`LID_GAP_M` above the lower): stacked within the core of
    :data:`LID_CORNER_M`, overlapping beyond its rim, linearly in the distance from the nearer
    corner between (overlapped up to the corners, the outer corners of fitted faces folded: the
    sample's toon avatar 6 crossings in the blink alone, 2 stacked).

    Why: linear blend shapes add other shapes' lid motion to the shut blink.  With the lids
    stacked margin on margin everywhere (the rows' earlier form) eyeSquint's rising lower lid
    and eyeLookDown's falling upper lid went straight through the other lid (mean head: blink +
    eyeSquint 124 surface crossings, + eyeLookDown 121, + cheekSquint 78, + browDown 48);
    overlapping, the lower lid rises behind the upper one and the upper slides down in front of
    the lower (101, 56, 22, 8).  The overlap in height is what hides the eyeball: with the upper
    lid only moved forward (2.5 mm, stacked 0.3 mm above) a view from 30 degrees below looked
    between the margins onto the eyeball (2.3-5.9 times the eyeball pixels of the stacked lids;
    overlapping, 0.78-0.85 times; from the front the stacked lids showed it through slits on the
    sample photo, 615 pixels, now 2).

    The lower rim keeps ``plain``'s displacement (the plain transfer of the blink, (n, 3)), so
    the upper lid makes the room: left free, the solve split the depth between the lids and
    pushed the lower one back into the eyeball (0.9 mm on the sample photo).  The ring round the
    blink's support is still; everything else is the least-squares fit to the template blink's
    gradients (``source``: the template's blinked positions, (n, 3)); ``align``: the transfer's
    similarity.  Returns (n, 3)."""
    ids = lids.ids
    r = rest[ids]
    x = r[:, 0]
    m = len(ids)
    upper0, lower0 = lids.strips[0]
    edge = lids.strips[-1][1]

    def at(up, arc):
        """Rows: each of ``up`` minus the point of polyline ``arc`` at its x."""
        return contact_rows(up, arc, x[up], x[arc], m)

    rows, shape = [], []
    for up, lo in lids.strips:
        pair = at(up, lo)
        rows.append(pair)
        # at rest: the upper row less the upper rim, plus the lower strip's front edge less the
        # lower row (both at the upper vertex's x); in height, the lower rim instead of the edge
        depth = (at(up, upper0) + pair - at(up, edge)) @ r[:, 2]
        rise = (at(up, upper0) + pair - at(up, lower0)) @ r[:, 1]
        shape.append(np.column_stack([np.maximum(rise, 0.0), depth]))
    rows = sp.vstack(rows).tocsr()
    shape = np.concatenate(shape)
    offsets = np.zeros((1, rows.shape[0], 3))
    # 0 stacked (within the core of LID_CORNER_M of a corner) .. 1 overlapping (beyond its rim)
    core, rim = LID_CORNER_M
    ups = np.concatenate([up for up, _ in lids.strips])
    near = np.linalg.norm(r[ups][:, None] - r[lids.corners][None], axis=2).min(axis=1)
    over = np.clip((near - core) / (rim - core), 0.0, 1.0)
    offsets[..., 1] = shape[:, 0] + over * -LID_OVERLAP_M + (1.0 - over) * LID_GAP_M
    offsets[..., 2] = over * (shape[:, 1] + LID_FRONT_M) + (1.0 - over) * (rows @ r[:, 2])
    fixed = np.concatenate([lids.still, lower0])
    fixed_disp = np.vstack([np.zeros((len(lids.still), 3)), plain[ids[lower0]]])
    out = np.zeros_like(rest)
    out[ids] = transfer_with_handles(model.vertices[ids], source[ids][None], r, lids.faces, fixed,
                                     fixed_disp[None], rows, offsets, align=align)[0]
    return out


LIP_SQUEEZE_M = 1e-4      # a lip pair a shape brings closer in height than this is held apart
LIP_MIN_GAP_M = 1e-3      # ... when that leaves them nearer than this (lips apart by more cannot cross)
LIP_HOLD_M = 0.03         # the lips' correction at full weight within this of the inner lip contours,
LIP_FADE_M = 0.05         # fading to none at this distance
LIP_SQUEEZE_EXEMPT = ("mouthClose", "jawOpen")   # mouthClose closes the lips jawOpen parts (by design)


def lip_gap_shares(names: list[str]) -> np.ndarray:
    """(k,) each shape's share of the lips' gap: 1 alone, 1/2 for each of a ``...Left`` /
    ``...Right`` pair, which an app drives together (a smile is mouthSmileLeft + Right: each
    kept the pair at contact alone, yet the two at weight 1 crossed at the mouth's middle, 10
    crossings on the mean head)."""
    have = set(names)
    twin = {"Left": "Right", "Right": "Left"}
    out = np.ones(len(names))
    for i, nm in enumerate(names):
        for side, other in twin.items():
            if nm.endswith(side) and nm[: -len(side)] + other in have:
                out[i] = 0.5
    return out


def keep_lips_apart(system, rest: np.ndarray, disp: np.ndarray, upper: np.ndarray, lower: np.ndarray,
                    shares: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The lips' contact as equality rows on the transfer's own factorisation: hm08's lips touch at
    rest, so a shape that brings a facing pair of inner lip vertices (``upper[k]``, ``lower[k]``,
    ids of the transferred region) closer in height pushes one lip's roll through the other.
    For each such pair of each shape (k, n, 3) ``disp`` gets the row "this pair's height apart is
    as at rest" (the active set of the inequality); the correction is the least-squares
    (Eq. 16) one, by the capacitance matrix ``C S^-1 C^T`` on ``system.lu`` (difference rows
    ignore the solve's free translation; the system is the same for every coordinate and turns
    with the similarity, so the rows act on the heights directly).  ``shares`` (k,): each
    shape's share of the gap it may close (:func:`lip_gap_shares`; all 1 when None), so shapes
    driven together close it at most all together.  Returns the shapes and the number of rows
    used."""
    m, n = len(upper), disp.shape[1]
    c = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)], np.r_[upper, lower])),
                      shape=(m, n))
    rows = EqualityRows(system.lu, c)
    used = 0
    gap = c @ rest[:, 1]
    # the least-squares correction spreads far (the upper face up, the lower down); it is faded
    # out between LIP_HOLD_M and LIP_FADE_M from the lips (weight 1 on the lips: the rows hold)
    dist = cKDTree(rest[np.r_[upper, lower]]).query(rest)[0]
    fade = np.clip((LIP_FADE_M - dist) / (LIP_FADE_M - LIP_HOLD_M), 0.0, 1.0)
    shares = np.ones(len(disp)) if shares is None else np.asarray(shares, np.float64)
    for k in range(len(disp)):
        squeeze = c @ disp[k][:, 1]
        act = (squeeze < -LIP_SQUEEZE_M) & (gap + squeeze / shares[k] < LIP_MIN_GAP_M)
        if act.any():
            want = shares[k] * np.minimum(0.0, LIP_MIN_GAP_M - gap[act])
            disp[k][:, 1] -= fade * rows.correction(squeeze[act] - want, act)
            used += int(act.sum())
    return disp, used


def _locality(sysm: _IctRigSystem, template_shapes: list[np.ndarray]) -> np.ndarray:
    """(k, n): rig.locality_masks on the welded skin, with a magnitude threshold for the support."""
    support = np.stack([np.einsum("ij,ij->i", d, d) > (0.1 * SUPPORT_M) ** 2 for d in template_shapes], axis=1)
    return ring_weights(sysm.adj, support, *LOCAL_RINGS).T


def rig_ict(model: FaceModel, fitted_vertices: np.ndarray, scores: Mapping[str, float],
            keep_expression: bool = False,
            expression_coefficients: Mapping[str, float] | None = None,
            lid_contact: bool = False, lip_pairs: tuple[np.ndarray, np.ndarray] | None = None) -> RigResult:
    """ICT's shapes on the user's head: the 52 ARKit shapes (ARKit order) and the rest head.

    model : the ICT FaceModel; fitted_vertices (n, 3): the fine stage's head (model frame).
    scores : MediaPipe's blendshape scores (used only where ``expression_coefficients`` is None,
        as the weights to remove).
    keep_expression : keep the photographed expression in the rest head.
    expression_coefficients : the morphable coarse fit's ``beta`` (ARKit name -> weight).
    lid_contact : transfer the blinks with the lids' contact as constraints
        (:func:`blink_with_contact`, for a model with lid margins, :func:`lid_margins`) instead
        of closing them after the transfer (:func:`close_lids`).
    lip_pairs : welded (upper, lower) inner lip vertices facing each other, for a model whose lips
        touch at rest: no shape may squeeze them together (:func:`keep_lips_apart`).
    """
    sysm = rig_system(model)
    weld = sysm.weld
    fitted = np.asarray(fitted_vertices, dtype=np.float64)
    removed: dict[str, float] = {}
    if keep_expression:
        rest = fitted.copy()
    else:
        coeffs = expression_coefficients if expression_coefficients is not None else scores
        rest, removed = neutralise(model, fitted, coeffs)
    rest = rest[weld]
    names = [n for n in mpt.ARKIT_NAMES if n in model.expressions]
    n = len(rest)
    out = {name: np.zeros((n, 3)) for name in mpt.ARKIT_NAMES}

    # -- skin: deformation transfer on the region --------------------------------------
    reg, faces = sysm.region, sysm.region_faces
    src0 = model.vertices[reg]
    # displacements under a micrometre are ICT's export noise: zero them, so the transfer's
    # translation anchor (the vertices a shape leaves still) is well defined
    shapes = np.stack([model.expressions[nm][reg] for nm in names])
    shapes[np.einsum("kij,kij->ki", shapes, shapes) < NOISE_M ** 2] = 0.0
    source = src0[None] + shapes
    system = transfer_system(rest[reg], faces, src0)
    disp = transfer(src0, source, rest[reg], faces, system)
    for nm, d, weight in zip(names, disp, _locality(sysm, [model.expressions[nm] for nm in names])):
        full = np.zeros((n, 3))
        full[reg] = d
        out[nm] = full * weight[:, None]

    # -- lips: no shape squeezes them through each other (rows on the same factorisation) -----
    if lip_pairs is not None:
        local = np.full(n, -1, np.int64)
        local[reg] = np.arange(len(reg))
        up, lo = local[lip_pairs[0]], local[lip_pairs[1]]
        keep = (up >= 0) & (lo >= 0)
        held = [nm for nm in names if nm not in LIP_SQUEEZE_EXEMPT]
        fixed, _ = keep_lips_apart(system, rest[reg], np.stack([out[nm][reg] for nm in held]), up[keep], lo[keep],
                                   lip_gap_shares(held))
        for nm, d in zip(held, fixed):
            out[nm][reg] = d

    # -- blinks: the lids meet on this face ------------------------------------------------
    for side in ("Left", "Right"):
        name = f"eyeBlink{side}"
        if name not in names:
            continue
        lids = lid_system(model, side) if lid_contact else None
        if lids is not None:
            source = model.vertices.copy()
            source[reg] = source[reg] + shapes[names.index(name)]
            out[name] = blink_with_contact(model, lids, rest, source, system.align, out[name])
        else:
            out[name] = close_lids(model, sysm, rest, out[name], side)

    # -- parts on the skin: nearest skin vertices ----------------------------------------
    head = sysm.head
    for nm in names:
        d = out[nm]
        d[head.attached] = np.einsum("kj,kjd->kd", head.att_w, d[head.skin][head.att_nn])

    # -- rigid inner parts: ICT's own motion conjugated by the part's similarity ---------
    for members in sysm.inner:
        sim = estimate_similarity_weighted(model.vertices[members], rest[members])
        a = sim.scale * sim.rotation
        for nm in names:
            out[nm][members] = model.expressions[nm][members] @ a.T

    # -- eyeballs: gaze only ---------------------------------------------------------------
    for side, members, sclera in sysm.eyes:
        for nm in names:
            out[nm][members] = 0.0
        centre, radius = sphere_centre(rest[sclera])
        eye = SimpleNamespace(side=side, vertices=rest[members], center=centre)
        for nm, d in gaze_shapes(eye).items():
            out[nm][members] = d

    # -- tongueOut (procedural; ICT has none) ---------------------------------------------
    if "tongueOut" not in model.expressions:
        ids, w = sysm.tongue
        tongue = TONGUE_OUT_JAW * out["jawOpen"].copy()
        if len(ids):
            sim = estimate_similarity_weighted(model.vertices[ids], rest[ids]) if len(ids) >= 4 else None
            scale = sim.scale if sim is not None else 1.0
            forward = np.array([0.0, -0.15, 1.0])
            forward /= np.linalg.norm(forward)
            tongue[ids] += (scale * TONGUE_OUT_M) * w[:, None] * forward
        out["tongueOut"] = tongue

    for nm in mpt.ARKIT_NAMES:   # sub-DROP_M residue is invisible; dropping it keeps the glb's sparse targets small
        d = out[nm]
        d[np.einsum("ij,ij->i", d, d) < DROP_M ** 2] = 0.0
    expressions = {nm: out[nm][weld] for nm in mpt.ARKIT_NAMES}
    return RigResult(rest[weld], expressions, removed)

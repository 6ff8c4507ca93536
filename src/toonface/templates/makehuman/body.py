"""The avatar's mesh cut from MakeHuman's hm08 base mesh: a head, a bust or the full body, with
teeth, tongue and eyelashes from base.obj's helpers and two eyeball spheres of our own.

Frame and units: glTF's model frame (metres, +y up, the body looks along +z, the subject's left
is +x), feet on y = 0: hm08 is in decimetres and centred, so ``metres = 0.1 * (hm08 - ground)``
where ``ground`` is the mean of base.obj's ``joint-ground`` group (:func:`hm08_to_metres`).

Vertices are split where MakeHuman's UV layout has seams (one output vertex per (hm08 vertex,
uv) pair): ``BodyMesh.source`` says which hm08 vertex each came from, so per-hm08 arrays (face
units, weights, a fitted shape) index by it.  Vertices made here (eyeballs, the caps that close
a cut, the floor marker) have ``source == -1``; :meth:`BodyMesh.place` and
:meth:`BodyMesh.offsets` map any hm08 shape or displacement onto every vertex, these included,
through one sparse affine map (``placement @ hm08 + constant``).

Kinds:

- ``full``: the whole body (no tights, skirt, hair or genital helpers).
- ``bust``: head, neck and shoulders, cut by the plane ``y = BUST_CUT_Y`` (hm08 decimetres,
  below the armpits: the trunk and both upper arms leave three cut loops) and each loop closed
  with a flat cap (the cut polygon triangulated by ear clipping, normals pointing out of the body).
- ``head``: cut by ``y = HEAD_CUT_Y`` (the lower neck, above the shoulders), closed the same way.

Head and bust carry a 1 mm triangle under the hips (part ``floor``, skinned to Hips), at
``HIPS_POSE_HEIGHT_M`` below them: TalkingHead's poses put the hips 1 m up and every frame it also
lowers them by half the bounding box's minimum y, so a bust settles where its lowest point is at
y = 0.  With the marker 1 m under the hips the two agree and the hips stay at 1 m, as a Ready
Player Me avatar's do, and the head stays centred in TalkingHead's head view (with the marker at
the rest floor, 0.91 m under the hips, they settled 4.6 cm low).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Mapping

import mapbox_earcut as earcut
import numpy as np
import scipy.sparse as sp

from toonface.fit.eyes import uv_sphere
from toonface.geom.mesh import boundary_loops
from toonface.templates.makehuman.data import DECIMETRES_TO_METRES, base_mesh

KINDS = ("head", "bust", "full")
# cut planes in hm08 decimetres (chosen on the mean body; the topology they give is fixed, so a
# fitted body keeps the same vertices): the bust below the armpits, the head on the lower neck
BUST_CUT_Y = 4.55
HEAD_CUT_Y = 6.0
# helper parts taken from base.obj (part name -> obj groups)
HELPER_GROUPS: Mapping[str, tuple[str, ...]] = {
    "tongue": ("helper-tongue",),
    "lower_teeth": ("helper-lower-teeth",),
    "upper_teeth": ("helper-upper-teeth",),
    "eyelashes": ("helper-l-eyelashes-1", "helper-l-eyelashes-2", "helper-r-eyelashes-1", "helper-r-eyelashes-2"),
}
EYE_JOINT_GROUPS = {"left": "joint-l-eye", "right": "joint-r-eye"}
EYE_LID_GAP_M = 0.0002      # the eyeball's radius stops this far inside the nearest lid vertex
EYE_RINGS, EYE_SEGMENTS = 16, 24
FLOOR_TRIANGLE_M = 0.001    # edge of the floor marker triangle
HIPS_POSE_HEIGHT_M = 1.0    # the hips' height in TalkingHead's standing poses (Hips.position y)


def group_vertex_ids(name: str) -> np.ndarray:
    """Sorted hm08 vertex ids of every face in base.obj group ``name`` (base.obj repeats some
    group names, the eyelash helpers for instance: all of them are gathered)."""
    mesh = base_mesh()
    ids = [i for i, g in enumerate(mesh.groups) if g == name]
    if not ids:
        raise KeyError(f"base.obj has no group {name!r}")
    return np.unique(mesh.quads[np.isin(mesh.face_group, ids)])


def group_face_ids(names: tuple[str, ...]) -> np.ndarray:
    """Indices into ``base_mesh().quads`` of the faces in any of the groups ``names``."""
    mesh = base_mesh()
    ids = [i for i, g in enumerate(mesh.groups) if g in names]
    return np.flatnonzero(np.isin(mesh.face_group, ids))


@lru_cache(maxsize=1)
def ground_dm() -> np.ndarray:
    """(3,) the hm08 point under the feet (mean of ``joint-ground``), decimetres."""
    return base_mesh().vertices[group_vertex_ids("joint-ground")].mean(axis=0)


def hm08_to_metres(vertices_dm: np.ndarray) -> np.ndarray:
    """(..., 3) hm08 decimetres -> model frame metres, feet at y = 0 (only y is shifted: hm08
    is centred in x and z)."""
    out = np.asarray(vertices_dm, np.float64) * DECIMETRES_TO_METRES
    return out - np.array([0.0, ground_dm()[1] * DECIMETRES_TO_METRES, 0.0])


@dataclass(frozen=True)
class BodyMesh:
    """One avatar mesh made from hm08 (model frame, metres, feet at y = 0).

    kind : "head", "bust" or "full".
    vertices : (n, 3) float, the mean MakeHuman body.
    faces : (f, 3) int, counter-clockwise seen from outside, every part together.
    uv : (n, 2) float, glTF convention (origin top-left): MakeHuman's UV layout for the skin,
        helpers and caps; the eyeballs' own lat-long layout (iris at v = 0, the front pole) for
        ``eye_left`` / ``eye_right``.
    source : (n,) int, the hm08 vertex each vertex came from, -1 for vertices made here.
    parts : name -> sorted vertex ids: ``skin`` (body surface and caps), ``cap``, ``eye_left``,
        ``eye_right``, ``eyes``, ``lower_teeth``, ``upper_teeth``, ``tongue``, ``eyelashes``,
        ``floor`` (head and bust only).
    face_parts : name -> indices into ``faces`` of each part (same names).
    placement : (n, 19158) sparse float, with ``constant`` (n, 3) float: the vertices of this
        mesh for any hm08 shape ``h`` in metres are ``placement @ h + constant``.
    cap_loops : for each cut loop, the hm08 vertex ids around it (the bone above each cut is
        found from their weights).
    eye_centres : side -> (3,) float eyeball centre (metres, mean of the eye joint group).
    eye_radius : side -> eyeball radius (metres).
    """

    kind: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    source: np.ndarray
    parts: Mapping[str, np.ndarray]
    face_parts: Mapping[str, np.ndarray]
    placement: sp.csr_matrix
    constant: np.ndarray
    cap_loops: tuple[np.ndarray, ...] = ()
    eye_centres: Mapping[str, np.ndarray] = field(default_factory=dict)
    eye_radius: Mapping[str, float] = field(default_factory=dict)

    def place(self, hm08_vertices_m: np.ndarray) -> np.ndarray:
        """(n, 3) this mesh's vertices for a (19158, 3) hm08 shape in metres (feet at 0), the
        eyeballs, caps and floor marker following it."""
        return np.asarray(self.placement @ np.asarray(hm08_vertices_m, np.float64)) + self.constant

    def offsets(self, hm08_offsets_m: np.ndarray) -> np.ndarray:
        """(n, 3) displacement of this mesh's vertices for a (19158, 3) hm08 displacement in
        metres (a face unit, say): caps move with their loop, eyeballs with their joint group."""
        return np.asarray(self.placement @ np.asarray(hm08_offsets_m, np.float64))


def _snap_to_plane(loops: list[np.ndarray], cut_y: float) -> sp.csr_matrix:
    """(19158, 19158) sparse map that moves each cut-loop vertex onto the plane ``y = cut_y``
    along one of its body edges that crosses the plane (the crossing point is a fixed mix of the
    edge's two ends, so the map stays linear in the hm08 shape); every other vertex maps to
    itself.  Makes the cut a clean line instead of the quads' saw-tooth."""
    mesh = base_mesh()
    nh = len(mesh.vertices)
    y = mesh.vertices[:, 1]
    tri, _ = mesh.triangles(group_face_ids(("body",)))
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    rows, cols, vals = [np.arange(nh)], [np.arange(nh)], [np.ones(nh)]
    moved = np.concatenate(loops) if loops else np.zeros(0, np.int64)
    keep_diag = np.ones(nh)
    for v in moved:
        nbr = e[e[:, 0] == v, 1]
        crossing = nbr[(y[nbr] - cut_y) * (y[v] - cut_y) < 0]
        if not len(crossing):
            continue
        u = crossing[np.argmax(np.abs(y[crossing] - y[v]))]  # the steepest crossing edge
        t = (y[v] - cut_y) / (y[v] - y[u])
        keep_diag[v] = 1.0 - t
        rows.append(np.array([v]))
        cols.append(np.array([u]))
        vals.append(np.array([t]))
    vals[0] = keep_diag
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nh, nh))


def _keep_faces(kind: str) -> np.ndarray:
    """Indices into base_mesh().quads of the body surface faces kept for ``kind``."""
    mesh = base_mesh()
    body = group_face_ids(("body",))
    if kind == "full":
        return body
    cut = BUST_CUT_Y if kind == "bust" else HEAD_CUT_Y
    centroid_y = mesh.vertices[mesh.quads[body], 1].mean(axis=1)
    return body[centroid_y >= cut]


class _Builder:
    """Accumulates vertices (hm08 source, uv, placement rows) and faces by part."""

    def __init__(self) -> None:
        self.src: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.rows: list[sp.csr_matrix] = []
        self.const: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.vparts: dict[str, list[np.ndarray]] = {}
        self.fparts: dict[str, list[np.ndarray]] = {}
        self.n = 0
        self.nf = 0

    def add(self, part: str, source: np.ndarray, uv: np.ndarray, placement: sp.csr_matrix,
            constant: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Append vertices (faces index them locally); returns their global ids."""
        ids = np.arange(self.n, self.n + len(source))
        self.src.append(np.asarray(source, np.int64))
        self.uv.append(np.asarray(uv, np.float64))
        self.rows.append(sp.csr_matrix(placement))
        self.const.append(np.asarray(constant, np.float64))
        self.faces.append(np.asarray(faces, np.int64) + self.n)
        self.vparts.setdefault(part, []).append(ids)
        self.fparts.setdefault(part, []).append(np.arange(self.nf, self.nf + len(faces)))
        self.n += len(source)
        self.nf += len(faces)
        return ids


def _split_by_uv(tri: np.ndarray, tuv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique hm08 ids (m,), uv ids (m,), local faces (t, 3)) for triangles with vertex and uv ids."""
    pairs = np.stack([tri.ravel(), tuv.ravel()], axis=1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return unique[:, 0], unique[:, 1], inverse.reshape(-1, 3)


def _selector(source: np.ndarray, n_hm08: int) -> sp.csr_matrix:
    """(m, n_hm08) rows picking ``source``."""
    m = len(source)
    return sp.csr_matrix((np.ones(m), (np.arange(m), source)), shape=(m, n_hm08))


def _mean_rows(groups: list[np.ndarray], n_hm08: int) -> sp.csr_matrix:
    """(len(groups), n_hm08) rows averaging each group of hm08 ids."""
    r = np.concatenate([np.full(len(g), i) for i, g in enumerate(groups)])
    c = np.concatenate(groups)
    w = np.concatenate([np.full(len(g), 1.0 / len(g)) for g in groups])
    return sp.csr_matrix((w, (r, c)), shape=(len(groups), n_hm08))


def cap_triangles(ring_xz: np.ndarray) -> np.ndarray:
    """(k - 2, 3) triangles closing a planar cut: the loop (its (k, 2) x/z positions, in the
    order the body's faces run along it) triangulated by ear clipping (mapbox_earcut), so a
    cut that is not convex (the bust's, under the arms) is covered once, with no triangle
    overlapping another or reaching outside it as a fan about the centroid did.  Each triangle
    is turned to face out of the body: against the loop's direction (the body's faces run
    a -> b along it, the cap b -> a)."""
    ring = np.asarray(ring_xz, dtype=np.float64)
    tris = earcut.triangulate_float64(ring, np.array([len(ring)], dtype=np.uint32)).reshape(-1, 3).astype(np.int64)
    x, z = ring[:, 0], ring[:, 1]
    loop_area = 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))
    a, b2, c = ring[tris[:, 0]], ring[tris[:, 1]], ring[tris[:, 2]]
    area = (b2[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b2[:, 1] - a[:, 1])
    wrong = np.sign(area) == np.sign(loop_area)
    tris[wrong] = tris[wrong][:, [0, 2, 1]]
    return tris


@lru_cache(maxsize=None)
def build_body(kind: str = "bust") -> BodyMesh:
    """The avatar mesh of ``kind`` ("head", "bust" or "full") on MakeHuman's mean body (see the
    module docstring).  Cached: the arrays are shared, do not write to them."""
    if kind not in KINDS:
        raise ValueError(f"unknown body kind {kind!r} (known: {', '.join(KINDS)})")
    mesh = base_mesh()
    nh = len(mesh.vertices)
    hm08_m = hm08_to_metres(mesh.vertices)
    uv_gl = np.column_stack([mesh.uv[:, 0], 1.0 - mesh.uv[:, 1]])
    b = _Builder()

    # body surface, split at uv seams
    keep = _keep_faces(kind)
    tri, tuv = mesh.triangles(keep)
    src, uvi, local = _split_by_uv(tri, tuv)
    loops = boundary_loops(tri) if kind != "full" else []
    snap = _snap_to_plane(loops, BUST_CUT_Y if kind == "bust" else HEAD_CUT_Y) if loops else sp.identity(nh, format="csr")
    b.add("skin", src, uv_gl[uvi], _selector(src, nh) @ snap, np.zeros((len(src), 3)), local)

    # caps over the cut loops: own vertices (one flat-shaded lid), uv at one skin texel
    cap_loops = []
    for loop in loops:
        k = len(loop)
        front = loop[np.argmax(hm08_m[loop, 2])]
        texel = uv_gl[uvi[np.flatnonzero(src == front)[0]]]
        b.add("cap", loop, np.tile(texel, (k, 1)), (_selector(loop, nh) @ snap).tocsr(), np.zeros((k, 3)),
              cap_triangles(hm08_m[loop][:, [0, 2]]))
        cap_loops.append(loop)

    # helpers from base.obj in their own uv regions
    for part, groups in HELPER_GROUPS.items():
        tri_h, tuv_h = mesh.triangles(group_face_ids(groups))
        hsrc, huvi, hlocal = _split_by_uv(tri_h, tuv_h)
        b.add(part, hsrc, uv_gl[huvi], _selector(hsrc, nh), np.zeros((len(hsrc), 3)), hlocal)

    # eyeballs: spheres at the eye joints, radius just inside the nearest lid vertex
    unit, efaces, euv, _ = uv_sphere(EYE_RINGS, EYE_SEGMENTS)
    skin_m = hm08_m[: group_vertex_ids("body").max() + 1]
    centres, radii = {}, {}
    for side, group in EYE_JOINT_GROUPS.items():
        joint = group_vertex_ids(group)
        centre = hm08_m[joint].mean(axis=0)
        radius = float(np.linalg.norm(skin_m - centre, axis=1).min() - EYE_LID_GAP_M)
        centres[side], radii[side] = centre, radius
        m = len(unit)
        b.add(f"eye_{side}", np.full(m, -1), euv, _mean_rows([joint] * m, nh), radius * unit, efaces)

    # floor marker under the hips (keeps TalkingHead's bounding box down to the posed floor)
    if kind != "full":
        hips = hm08_m[group_vertex_ids("joint-pelvis")].mean(axis=0)
        s, y = FLOOR_TRIANGLE_M, hips[1] - HIPS_POSE_HEIGHT_M
        corners = np.array([[hips[0], y, hips[2]], [hips[0] + s, y, hips[2]], [hips[0], y, hips[2] + s]])
        b.add("floor", np.full(3, -1), np.tile(b.uv[0][0], (3, 1)), sp.csr_matrix((3, nh)), corners,
              np.array([[0, 2, 1]]))

    placement = sp.vstack(b.rows).tocsr()
    constant = np.concatenate(b.const)
    vertices = np.asarray(placement @ hm08_m) + constant
    parts = {k: np.sort(np.concatenate(v)) for k, v in b.vparts.items()}
    face_parts = {k: np.concatenate(v) for k, v in b.fparts.items()}
    parts["skin"] = np.sort(np.concatenate([parts["skin"], parts.get("cap", np.zeros(0, np.int64))]))
    face_parts["skin"] = np.sort(np.concatenate([face_parts["skin"], face_parts.get("cap", np.zeros(0, np.int64))]))
    parts["eyes"] = np.concatenate([parts["eye_left"], parts["eye_right"]])
    face_parts["eyes"] = np.concatenate([face_parts["eye_left"], face_parts["eye_right"]])
    return BodyMesh(kind=kind, vertices=vertices, faces=np.concatenate(b.faces), uv=np.concatenate(b.uv),
                    source=np.concatenate(b.src), parts=parts, face_parts=face_parts, placement=placement,
                    constant=constant, cap_loops=tuple(cap_loops), eye_centres=centres, eye_radius=radii)


def submesh(body: BodyMesh, drop: tuple[str, ...]) -> tuple[BodyMesh, np.ndarray]:
    """``body`` without the parts named in ``drop`` (the eyeballs, when they become separate
    meshes).  Returns the smaller mesh and (m,) the ids of its vertices in ``body``."""
    gone = np.zeros(len(body.vertices), bool)
    face_gone = np.zeros(len(body.faces), bool)
    for name in drop:
        gone[body.parts[name]] = True
        face_gone[body.face_parts[name]] = True
    kept = np.flatnonzero(~gone)
    new_id = np.full(len(body.vertices), -1)
    new_id[kept] = np.arange(len(kept))
    face_kept = np.flatnonzero(~face_gone)
    face_new = np.full(len(body.faces), -1)
    face_new[face_kept] = np.arange(len(face_kept))
    parts = {k: new_id[v][new_id[v] >= 0] for k, v in body.parts.items() if k not in drop}
    face_parts = {k: face_new[v][face_new[v] >= 0] for k, v in body.face_parts.items() if k not in drop}
    parts = {k: v for k, v in parts.items() if len(v)}
    return replace(body, vertices=body.vertices[kept], faces=new_id[body.faces[face_kept]], uv=body.uv[kept],
                   source=body.source[kept], parts=parts, face_parts=face_parts,
                   placement=body.placement[kept], constant=body.constant[kept]), kept

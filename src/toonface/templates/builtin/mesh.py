"""The built-in template: MediaPipe's canonical face mesh, subdivided for smooth rendering.

The mesh is read at first use from the installed ``face_landmarker.task`` (its
``geometry_pipeline_metadata_landmarks.binarypb``: field 1 = canonical_mesh, whose field 3 holds
5 floats per vertex x, y, z, u, v and field 4 the triangle indices) and cached in the user's
cache directory.  Nothing derived from it is committed.

The eye and mouth fill triangles are removed (the rig needs the openings).
Subdivision keeps every original vertex (MediaPipe landmark ``i`` stays vertex ``i``), so the
landmark correspondence is exact; new vertices are placed by an interpolating edge rule with the
originals fixed (Loop's edge mask), which gives a smooth surface through them.
"""
from __future__ import annotations

import hashlib
import json
import os
from importlib import resources

import numpy as np
import trimesh

from toonface.errors import TemplateError
from toonface.geom.mesh import boundary_loops
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.io.files import cache_dir, load_npz_cache, save_npz_cache
from toonface.landmarks import topology as mpt
from toonface.landmarks.canonical_mesh import read_canonical_mesh, read_procrustes_landmarks
from toonface.types import FaceModel, SurfacePoints

BUILDER_VERSION = 13
CENTIMETRES_TO_METRES = 0.01


def subdivide_interpolating(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, smooth: bool = True):
    """One level of 1-to-4 subdivision that keeps the old vertices where they are.

    Each edge gets a new vertex by Loop's edge mask, ``3/8 (a + b) + 1/8 (c + d)`` with ``c, d``
    the opposite corners (the plain midpoint on boundary edges, and everywhere when ``smooth``
    is False), so the surface bulges smoothly
    between the landmarks instead of staying faceted.  UVs use midpoints.  Old vertex ``i`` stays
    vertex ``i``; new vertices follow in the order of the unique edges.
    """
    f = np.asarray(faces, dtype=np.int64)
    n = len(vertices)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])       # (3f, 2) directed edges
    opposite = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    key = np.sort(half, axis=1)
    edges, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    count = np.bincount(inverse, minlength=len(edges))
    opp_sum = np.zeros((len(edges), 3))
    np.add.at(opp_sum, inverse, vertices[opposite])
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    interior = ((count == 2) & smooth)[:, None]
    new_v = np.where(interior, 0.375 * (a + b) + 0.125 * opp_sum, 0.5 * (a + b))
    new_uv = 0.5 * (uv[edges[:, 0]] + uv[edges[:, 1]])
    mid = (inverse + n).reshape(3, -1).T                                       # (f, 3): edges 01, 12, 20
    m01, m12, m20 = mid[:, 0], mid[:, 1], mid[:, 2]
    new_f = np.concatenate([
        np.stack([f[:, 0], m01, m20], 1), np.stack([m01, f[:, 1], m12], 1),
        np.stack([m20, m12, f[:, 2]], 1), np.stack([m01, m12, m20], 1)])
    return np.vstack([vertices, new_v]), new_f, np.vstack([uv, new_uv])


def subdivide_keep_vertices(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, levels: int,
                            smooth: bool = True):
    """``levels`` rounds of :func:`subdivide_interpolating`; original vertices keep their indices."""
    v, f, t = vertices, faces, uv
    for _ in range(levels):
        v, f, t = subdivide_interpolating(v, f, t, smooth)
    return v, f, t


def _surface_points(mixes: list, base_vertices: np.ndarray, mesh: trimesh.Trimesh) -> SurfacePoints:
    """Project weighted mixes of base vertices onto the mesh: face index + barycentric weights."""
    pts = np.array([sum(w * base_vertices[i] for i, w in mix) / sum(w for _, w in mix) for mix in mixes])
    tri, closest = closest_points_on_mesh(mesh.vertices, mesh.faces, pts)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    return SurfacePoints(np.asarray(tri, dtype=np.int64), bary)


def closest_points_on_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, candidates: int = 24):
    """Closest surface point for each of (k, 3) points: (k,) triangle index and (k, 3) position.

    Searches the triangles around the ``candidates`` nearest vertices of each point (exact for
    points near the surface, which is the only use here)."""
    d = np.linalg.norm(vertices[None, :, :] - points[:, None, :], axis=2)
    near = np.argsort(d, axis=1)[:, :candidates]
    vert_faces = trimesh.Trimesh(vertices, faces, process=False).vertex_faces
    tri_out = np.zeros(len(points), dtype=np.int64)
    pos_out = np.zeros((len(points), 3))
    for k, p in enumerate(points):
        cand = np.unique(vert_faces[near[k]])
        cand = cand[cand >= 0]
        cp = trimesh.triangles.closest_point(vertices[faces[cand]], np.repeat(p[None], len(cand), 0))
        best = np.argmin(np.linalg.norm(cp - p, axis=1))
        tri_out[k], pos_out[k] = cand[best], cp[best]
    return tri_out, pos_out


def _named_loops(faces: np.ndarray) -> dict[str, np.ndarray]:
    """Name the boundary loops by which landmark group they contain."""
    groups = {"face_oval": mpt.FACE_OVAL, "right_eye_opening": mpt.RIGHT_EYE,
              "left_eye_opening": mpt.LEFT_EYE, "mouth_opening": mpt.INNER_LIPS}
    named = {}
    for loop in boundary_loops(faces):
        for name, ids in groups.items():
            if np.isin(ids, loop).all():
                named[name] = loop
    missing = set(groups) - set(named)
    if missing:
        raise TemplateError(f"built-in template: boundary loops not found for {sorted(missing)}")
    return named


def open_eyes_and_mouth(faces: np.ndarray) -> np.ndarray:
    """Drop the triangles that fill the eye openings and the mouth slit.

    The canonical mesh in the .task is a closed disk: each eye's 16 contour vertices are
    spanned by 14 triangles and the 20 inner-lip vertices by 18.  The rig needs them open."""
    fill = np.zeros(len(faces), dtype=bool)
    for loop in (mpt.RIGHT_EYE, mpt.LEFT_EYE, mpt.INNER_LIPS):
        fill |= np.isin(faces, loop).all(axis=1)
    return faces[~fill]


# (depth behind the lips, shrink towards the centre, half-height of the pocket) of each cavity
# ring, in mouth widths: the rings open from the lip slit into an oval pocket that holds the
# tongue however closed the lips are
MOUTH_BAG_RINGS = ((0.2, 0.9, 0.08), (0.45, 0.8, 0.17), (0.7, 0.62, 0.2))
MOUTH_BAG_TIP_BEHIND = 0.15


def mouth_bag_rings(rim: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Positions of the cavity behind a mouth-opening loop ``rim`` (k, 3): the rings in order,
    then the tip, (len(MOUTH_BAG_RINGS) * k + 1, 3).  ``upper`` (k,) bool marks the rim's upper
    lip.  Each ring is an ellipse around the lips' centre, ``shrink`` of their half-width wide
    and ``half-height`` high; the model frame's -z is "behind"."""
    centre = rim.mean(axis=0)
    width = float(np.ptp(rim[:, 0]))
    cos = np.clip((rim[:, 0] - centre[0]) / (0.5 * width), -1, 1)
    sin = np.sqrt(1 - cos ** 2) * np.where(upper, 1.0, -1.0)
    rings = []
    for depth, shrink, half_height in MOUTH_BAG_RINGS:
        pts = np.empty_like(rim)
        pts[:, 0] = centre[0] + shrink * 0.5 * width * cos
        # blend from the lip slit (near the lips) to the oval pocket (deeper)
        slit = centre[1] + (rim[:, 1] - centre[1]) * shrink
        pts[:, 1] = np.where(np.abs(half_height * width * sin) > np.abs(slit - centre[1]),
                             centre[1] + half_height * width * sin, slit)
        pts[:, 2] = rim[:, 2] - depth * width
        rings.append(pts)
    # the tip lies behind the whole last ring (whose ends, at the lip corners, reach deepest)
    tip = centre - np.array([0, 0.1 * width, 0])
    tip[2] = rings[-1][:, 2].min() - MOUTH_BAG_TIP_BEHIND * width
    rings.append(tip[None])
    return np.vstack(rings)


def add_mouth_bag(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, loop: np.ndarray):
    """Close the mouth opening with a cavity behind it (the mouth interior that jawOpen reveals).

    Rings of the opening loop are pushed back and shrunk towards its centre, then capped.  The
    new triangles continue the face's winding, so their front side faces into the mouth.
    Returns the new vertices, faces, uv and the (m,) ids of the cavity vertices.
    """
    upper = vertices[loop, 1] > vertices[loop, 1].mean()
    positions = mouth_bag_rings(vertices[loop], upper)
    rings, ids, next_id = [loop], [], len(vertices)
    for _ in MOUTH_BAG_RINGS:  # noqa: B007 (one id range per ring)
        r = np.arange(next_id, next_id + len(loop))
        rings.append(r)
        ids.append(r)
        next_id += len(loop)
    tip = next_id
    new_v = [positions]
    ids.append(np.array([tip]))
    k = len(loop)
    new_f = []
    for a, b in zip(rings[:-1], rings[1:]):
        for j in range(k):
            j1 = (j + 1) % k
            new_f.append((a[j1], a[j], b[j]))
            new_f.append((a[j1], b[j], b[j1]))
    last = rings[-1]
    for j in range(k):
        new_f.append((last[(j + 1) % k], last[j], tip))
    v = np.vstack([vertices] + new_v)
    f = np.vstack([faces, np.array(new_f, dtype=np.int64)])
    t = np.vstack([uv, np.tile(uv[loop].mean(axis=0), (v.shape[0] - len(vertices), 1))])
    return v, f, t, np.concatenate(ids)


def _build(task_bytes: bytes, levels: int) -> dict[str, np.ndarray]:
    v0, uv0, f0 = read_canonical_mesh(task_bytes)
    f0 = open_eyes_and_mouth(f0)
    v, f, uv = subdivide_keep_vertices(v0, f0, uv0, levels)
    v = v * CENTIMETRES_TO_METRES
    loops = _named_loops(f)
    v, f, uv, bag = add_mouth_bag(v, f, uv, loops["mouth_opening"])
    mesh = trimesh.Trimesh(v, f, process=False)
    table = json.loads(resources.files("toonface").joinpath("data/ibug68_mediapipe.json").read_text())
    lm68 = _surface_points(table["points"], v, mesh)
    pose_ids, pose_w = read_procrustes_landmarks(task_bytes)
    arrays = {"vertices": v, "faces": f, "uv": uv, "lm68_faces": lm68.faces, "lm68_bary": lm68.bary,
              "pose_ids": pose_ids, "pose_weights": pose_w}
    for name, loop in loops.items():
        arrays[f"part_{name}"] = loop
    arrays["part_mouth_bag"] = bag
    return arrays


def builtin_template(levels: int = 2, *, use_cache: bool = True) -> FaceModel:
    """The default FaceModel (about 7,000 vertices at ``levels=2``), cached on disk after the
    first build and kept in memory (the same object each call, so the factorisations cached
    per template are reused)."""
    key = (levels, use_cache, os.environ.get("TOONFACE_CACHE_DIR"), os.environ.get(FACE_LANDMARKER.env_var))
    if key not in _MEMO:
        _MEMO[key] = _builtin_template(levels, use_cache)
    return _MEMO[key]


_MEMO: dict = {}


def _builtin_template(levels: int, use_cache: bool) -> FaceModel:
    model = load_model(FACE_LANDMARKER)
    key = hashlib.sha256(f"{model.sha256}:{levels}:{BUILDER_VERSION}".encode()).hexdigest()[:16]
    path = cache_dir() / f"builtin-{key}.npz"
    arrays = load_npz_cache(path) if use_cache else None
    if arrays is None:
        arrays = _build(model.data, levels)
        if use_cache:
            save_npz_cache(path, arrays)
    lmv = np.full(478, -1, dtype=np.int64)
    lmv[:468] = np.arange(468)
    parts = {k[5:]: arrays[k] for k in arrays if k.startswith("part_")}
    for name in ("RIGHT_EYE", "LEFT_EYE", "INNER_LIPS", "OUTER_LIPS", "RIGHT_BROW", "LEFT_BROW", "FACE_OVAL"):
        parts[f"lm_{name.lower()}"] = getattr(mpt, name)
    return FaceModel(
        name="builtin",
        vertices=arrays["vertices"],
        faces=arrays["faces"].astype(np.int64),
        uv=arrays["uv"],
        landmark_vertices=lmv,
        landmarks68=SurfacePoints(arrays["lm68_faces"].astype(np.int64), arrays["lm68_bary"]),
        parts=parts,
        pose_landmarks=arrays["pose_ids"].astype(np.int64),
        pose_weights=arrays["pose_weights"],
        version=f"mediapipe-canonical-mesh sha256:{model.sha256[:12]} subdiv:{levels} build:{BUILDER_VERSION}",
    )

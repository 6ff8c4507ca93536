"""The built-in template: MediaPipe's canonical face mesh, subdivided for smooth rendering.

The mesh is read at first use from the installed ``face_landmarker.task`` (its
``geometry_pipeline_metadata_landmarks.binarypb``: field 1 = canonical_mesh, whose field 3 holds
5 floats per vertex x, y, z, u, v and field 4 the triangle indices) and cached in the user's
cache directory.  Nothing derived from it is committed.

The eye and mouth fill triangles are removed (the rig needs the openings).
Subdivision keeps every original vertex (MediaPipe landmark ``i`` stays vertex ``i``), so the
landmark correspondence is exact; new vertices are placed by a biharmonic fill with the
originals fixed, which gives a smooth surface through them.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np
import trimesh

from . import mediapipe_topology as mpt
from .assets import FACE_LANDMARKER, load_model
from .errors import TemplateError
from .laplacian import solve_with_fixed, uniform_laplacian
from .protobuf_lite import parse_message, repeated_float32, repeated_varint
from .types import FaceModel, SurfacePoints

BUILDER_VERSION = 4
CENTIMETRES_TO_METRES = 0.01
GEOMETRY_ENTRY = "geometry_pipeline_metadata_landmarks.binarypb"


def cache_dir() -> Path:
    """``$TOONFACE_CACHE_DIR``, else ``$XDG_CACHE_HOME/toonface``, else ``~/.cache/toonface``."""
    if os.environ.get("TOONFACE_CACHE_DIR"):
        return Path(os.environ["TOONFACE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "toonface"


def _geometry_metadata(task_bytes: bytes) -> dict:
    try:
        with zipfile.ZipFile(io.BytesIO(task_bytes)) as z:
            return parse_message(z.read(GEOMETRY_ENTRY))
    except (zipfile.BadZipFile, KeyError) as exc:
        raise TemplateError(f"face_landmarker.task: no {GEOMETRY_ENTRY} inside ({exc})") from exc


def read_procrustes_landmarks(task_bytes: bytes) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's rigid-pose landmarks (field 2 of the metadata): (33,) ids and (33,) weights."""
    entries = [parse_message(e) for e in _geometry_metadata(task_bytes).get(2, [])]
    ids = np.array([e[1][0] for e in entries], dtype=np.int64)
    weights = np.array([repeated_float32(e[2])[0] for e in entries], dtype=np.float64)
    return ids, weights


def read_canonical_mesh(task_bytes: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Canonical mesh from a face_landmarker.task: vertices (468, 3) cm, uv (468, 2), faces (898, 3)."""
    mesh = parse_message(_geometry_metadata(task_bytes)[1][0])
    buf = np.asarray(repeated_float32(mesh[3]), dtype=np.float64).reshape(-1, 5)
    faces = np.asarray(repeated_varint(mesh[4]), dtype=np.int64).reshape(-1, 3)
    return buf[:, :3], buf[:, 3:], faces


def subdivide_keep_vertices(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, levels: int):
    """Midpoint-subdivide ``levels`` times, then place the new vertices by a biharmonic fill
    (uniform bi-Laplacian energy, originals fixed).  Original vertices keep their indices."""
    n0 = len(vertices)
    v, f, t = vertices, faces, uv
    for _ in range(levels):
        vt = np.hstack([v, t])
        vt, f = trimesh.remesh.subdivide(vt, f)
        v, t = vt[:, :3], vt[:, 3:]
    lap = uniform_laplacian(len(v), f)
    bilap = (lap.T @ lap).tocsr()
    v = solve_with_fixed(bilap, np.arange(n0), vertices)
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


def _boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Ordered boundary loops of a triangle mesh (each a vertex index array)."""
    edges = np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    directed = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    boundary = {tuple(e) for e in uniq[counts == 1]}
    nxt = {int(a): int(b) for a, b in directed if (min(a, b), max(a, b)) in boundary}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop))
    return loops


def _named_loops(faces: np.ndarray) -> dict[str, np.ndarray]:
    """Name the boundary loops by which landmark group they contain."""
    groups = {"face_oval": mpt.FACE_OVAL, "right_eye_opening": mpt.RIGHT_EYE,
              "left_eye_opening": mpt.LEFT_EYE, "mouth_opening": mpt.INNER_LIPS}
    named = {}
    for loop in _boundary_loops(faces):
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


def _build(task_bytes: bytes, levels: int) -> dict[str, np.ndarray]:
    v0, uv0, f0 = read_canonical_mesh(task_bytes)
    f0 = open_eyes_and_mouth(f0)
    v, f, uv = subdivide_keep_vertices(v0, f0, uv0, levels)
    v = v * CENTIMETRES_TO_METRES
    mesh = trimesh.Trimesh(v, f, process=False)
    table = json.loads(resources.files("toonface").joinpath("data/ibug68_mediapipe.json").read_text())
    lm68 = _surface_points(table["points"], v, mesh)
    pose_ids, pose_w = read_procrustes_landmarks(task_bytes)
    arrays = {"vertices": v, "faces": f, "uv": uv, "lm68_faces": lm68.faces, "lm68_bary": lm68.bary,
              "pose_ids": pose_ids, "pose_weights": pose_w}
    for name, loop in _named_loops(f).items():
        arrays[f"part_{name}"] = loop
    return arrays


def builtin_template(levels: int = 2, *, use_cache: bool = True) -> FaceModel:
    """The default FaceModel (about 7,000 vertices at ``levels=2``), cached after the first build."""
    model = load_model(FACE_LANDMARKER)
    key = hashlib.sha256(f"{model.sha256}:{levels}:{BUILDER_VERSION}".encode()).hexdigest()[:16]
    path = cache_dir() / f"builtin-{key}.npz"
    arrays = None
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError):
            arrays = None
    if arrays is None:
        arrays = _build(model.data, levels)
        if use_cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
                np.savez(tmp, **arrays)
                os.replace(tmp, path)
            except OSError:
                pass  # a read-only cache only costs a rebuild next time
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
        version=f"mediapipe-canonical-mesh sha256:{model.sha256[:12]} subdiv:{levels}",
    )

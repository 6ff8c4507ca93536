"""The ICT-FaceKit template: a full head (face, head and neck, eye and mouth sockets, gums and
tongue, teeth, eyeballs, lashes) with identity PCA modes and 53 sculpted ARKit-style shapes.

ICT-FaceKit (USC ICT Vision and Graphics Lab, MIT licence) is read from a checkout the user
downloads (``toonface make IMAGE --template ict:PATH``); nothing of it is committed here.  The
files are parsed once and a compact form is cached in :func:`~toonface.io.files.cache_dir`,
keyed by each file's name, size and modification time (plus this builder's version and the
built-in template the MediaPipe correspondence was registered from).

Conventions of the resulting :class:`~toonface.types.FaceModel`
---------------------------------------------------------------
* Model frame: ICT's own axes (``+y`` up, looking ``+z``, subject's left ``+x``), centimetres
  converted to metres.
* UV seams are split: a vertex of ICT that carries several UVs becomes several model vertices.
  Model vertex ``i`` *is* ICT vertex ``i`` for ``i < 26719`` (its first UV); the extra copies
  are appended after them.  ``model.weld[i]`` is the ICT vertex (= model vertex) a copy
  belongs to, so ``vertices[weld] == vertices`` always holds and ``weld[faces]`` is the seamless
  topology to build Laplacians on.  The ICT vertex ranges of the README (face ``[0:9408]``...)
  therefore stay valid as model vertex ids; ``parts`` lists every copy.
* ``uv`` is in the glTF convention (origin top-left): ``(u, 1 - v)`` of the OBJ's ``vt``, with
  ICT's UDIM tiles packed into one 4 x 2 atlas (:func:`atlas_uv`, ``ATLAS_CELLS``).
* Quads are split along their 0-2 diagonal: ``(a, b, c, d) -> (a, b, c), (a, c, d)``.
* ``identity_basis`` (k, n, 3): ``identityNNN.obj - neutral`` for however many modes are
  present (ICT ships 100; each is one standard deviation, so coefficients are ~N(0, 1)).
* ``expressions``: ARKit's names (``eyeBlink_L`` -> ``eyeBlinkLeft``; ``browInnerUp`` and
  ``cheekPuff`` are the sums of ICT's halves), displacements from the neutral.  ICT's own 53
  split shapes are in ``ict_expressions``.  ``tongueOut`` has no ICT shape.
* ``landmarks68``: ICT's Multi-PIE 68 vertex indices (README) for points 17-67; the jaw
  (0-16) as the built-in template defines it, carried over (see :func:`_landmarks68`).  ``landmark_vertices`` /
  ``landmarks478``: MediaPipe's 468 mesh points registered onto ICT's face (see
  :func:`register_mediapipe`); the 10 iris points are -1 (they sit on the eyeballs, which
  the fit does not anchor).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from toonface.errors import TemplateError
from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.laplacian import uniform_laplacian
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.io.files import cache_dir, save_npz_cache
from toonface.landmarks import topology as mpt
from toonface.landmarks.canonical_mesh import read_procrustes_landmarks
from toonface.landmarks.ibug68 import ibug68_mixing_matrix
from toonface.templates.builtin.mesh import (
    BUILDER_VERSION as BUILTIN_VERSION,
    builtin_template,
    closest_points_on_mesh,
)
from toonface.types import FaceModel, SurfacePoints

BUILDER_VERSION = 3
CENTIMETRES_TO_METRES = 0.01
ICT_VERTEX_COUNT = 26719
NEUTRAL_FILE = "generic_neutral_mesh.obj"
INDEX_FILE = "vertex_indices.json"

# Vertex ranges of ICT's README, inclusive ends given as exclusive stops.
ICT_PARTS = {
    "face": (0, 9409),
    "narrow_face": (0, 6706),
    "head_neck": (9409, 11248),
    "mouth_socket": (11248, 13294),
    "eye_socket_left": (13294, 13678),
    "eye_socket_right": (13678, 14062),
    "gums_tongue": (14062, 17039),
    "teeth": (17039, 21451),
    "teeth_upper": (17039, 19247),
    "teeth_lower": (19247, 21451),
    "eyeball_left": (21451, 23021),
    "sclera_left": (21451, 22221),
    "iris_left": (22221, 23021),
    "eyeball_right": (23021, 24591),
    "sclera_right": (23021, 23791),
    "iris_right": (23791, 24591),
    "lacrimal_left": (24591, 24795),
    "lacrimal_right": (24795, 24999),
    "eye_blend_left": (24999, 25023),
    "eye_blend_right": (25023, 25047),
    "eye_occlusion_left": (25047, 25199),
    "eye_occlusion_right": (25199, 25351),
    "eyelashes_left": (25351, 26035),
    "eyelashes_right": (26035, 26719),
}

# ICT README, 0-indexed.
ICT_LANDMARKS68 = np.array([
    1225, 1888, 1052, 367, 1719, 1722, 2199, 1447, 966, 3661, 4390, 3927, 3924, 2608, 3272, 4088, 3443,
    268, 493, 1914, 2044, 1401, 3615, 4240, 4114, 2734, 2509, 978, 4527, 4942, 4857, 1140, 2075, 1147,
    4269, 3360, 1507, 1542, 1537, 1528, 1518, 1511, 3742, 3751, 3756, 3721, 3725, 3732, 5708, 5695,
    2081, 0, 4275, 6200, 6213, 6346, 6461, 5518, 5957, 5841, 5702, 5711, 5533, 6216, 6207, 6470, 5517,
    5966])
# Substitutes for Multi-PIE 0-7 (subject's right) and 9-16 (subject's left), and the extended sets.
ICT_JAW_RIGHT = np.array([1278, 1272, 12, 1834, 243, 781, 2199, 1447])
ICT_JAW_LEFT = np.array([3661, 4390, 3022, 2484, 4036, 2253, 3490, 3496])
ICT_JAW_RIGHT_EXTENDED = np.array([1280, 1278, 1275, 1272, 1248, 12, 820, 1834, 1902, 243, 844, 781, 1673,
                                   2199, 801, 1447, 800])
ICT_JAW_LEFT_EXTENDED = np.array([3041, 3661, 3042, 4390, 3880, 3022, 3085, 2484, 4102, 4036, 3061, 2253,
                                  3466, 3490, 3493, 3496, 3498])

# The 53 expression shapes ICT fits with (its vertex_indices.json "expressions").
ICT_EXPRESSIONS = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R",
    "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R", "eyeBlink_L", "eyeBlink_R",
    "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R",
    "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L", "eyeSquint_R", "eyeWide_L", "eyeWide_R", "jawForward",
    "jawLeft", "jawOpen", "jawRight", "mouthClose", "mouthDimple_L", "mouthDimple_R", "mouthFrown_L",
    "mouthFrown_R", "mouthFunnel", "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R", "mouthPress_L",
    "mouthPress_R", "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R", "mouthStretch_L", "mouthStretch_R",
    "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L", "noseSneer_R",
)
MERGED_HALVES = ("browInnerUp", "cheekPuff")


def arkit_name(ict_name: str) -> str:
    """ICT's shape name to ARKit's: ``eyeBlink_L`` -> ``eyeBlinkLeft``; merged halves lose the side."""
    base = ict_name[:-2] if ict_name.endswith(("_L", "_R")) else ict_name
    if base in MERGED_HALVES:
        return base
    if ict_name.endswith("_L"):
        return base + "Left"
    if ict_name.endswith("_R"):
        return base + "Right"
    return ict_name


# ---------------------------------------------------------------------------------------------
# OBJ parsing

def _read_obj_vertices(path: Path) -> np.ndarray:
    """(n, 3) float64 ``v`` records of an OBJ (the fast path: one C parse of all numbers)."""
    lines = path.read_bytes().split(b"\n")
    text = b" ".join(line[2:] for line in lines if line.startswith(b"v "))
    v = np.array(text.split(), dtype=np.float64)
    if v.size % 3:
        raise TemplateError(f"{path}: 'v' records with other than 3 coordinates")
    return v.reshape(-1, 3)


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positions, texture coordinates and faces of an OBJ with ``f v/vt ...`` polygons.

    Returns (n, 3) positions, (t, 2) uv (OBJ convention), and (f, 3) position and (f, 3) uv
    indices of the triangles (0-based).  Quads ``a b c d`` become ``a b c`` and ``a c d``;
    larger polygons are fanned the same way.
    """
    lines = path.read_bytes().split(b"\n")
    v = np.array(b" ".join(l[2:] for l in lines if l.startswith(b"v ")).split(), dtype=np.float64)
    vt = np.array(b" ".join(l[3:] for l in lines if l.startswith(b"vt ")).split(), dtype=np.float64)
    polys = [l[2:].split() for l in lines if l.startswith(b"f ")]
    if not polys or v.size == 0:
        raise TemplateError(f"{path}: no vertices or faces")
    tri_v, tri_t = [], []
    by_len: dict[int, list] = {}
    for p in polys:
        by_len.setdefault(len(p), []).append(p)
    for k, group in by_len.items():
        toks = b" ".join(b" ".join(p) for p in group).replace(b"/", b" ").split()
        arr = np.array(toks, dtype=np.int64)
        per = arr.size // (len(group) * k)
        if per < 2:
            raise TemplateError(f"{path}: faces without texture coordinates (need 'f v/vt')")
        arr = arr.reshape(len(group), k, per)
        pv, pt = arr[:, :, 0] - 1, arr[:, :, 1] - 1
        for j in range(1, k - 1):
            tri_v.append(pv[:, [0, j, j + 1]])
            tri_t.append(pt[:, [0, j, j + 1]])
    # keep the file's polygon order: fans of each size were appended group by group
    return v.reshape(-1, 3), vt.reshape(-1, 2)[:, :2], np.vstack(tri_v), np.vstack(tri_t)


def split_uv_seams(n_positions: int, tri_v: np.ndarray, tri_t: np.ndarray, uv: np.ndarray):
    """One model vertex per distinct (position, uv) pair, position ``i``'s first pair keeping id ``i``.

    Returns faces (f, 3) into model vertices, weld (m,) the position of each model vertex, and
    vertex_uv (m, 2)."""
    pairs = np.stack([tri_v.ravel(), tri_t.ravel()], axis=1)
    uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    # the first pair (lowest uv index) of each position keeps the position's id
    first = np.ones(len(uniq), dtype=bool)
    first[1:] = uniq[1:, 0] != uniq[:-1, 0]
    ids = np.empty(len(uniq), dtype=np.int64)
    ids[first] = uniq[first, 0]
    extra = np.flatnonzero(~first)
    ids[extra] = n_positions + np.arange(len(extra))
    weld = np.concatenate([np.arange(n_positions), uniq[extra, 0]])
    vertex_uv = np.zeros((len(weld), 2))
    vertex_uv[ids] = uv[uniq[:, 1]]
    faces = ids[inverse].reshape(-1, 3)
    return faces, weld, vertex_uv


# ---------------------------------------------------------------------------------------------
# checkout validation and cache key

def _model_dir(path: str | os.PathLike) -> Path:
    root = Path(path).expanduser()
    if not root.exists():
        raise TemplateError(f"ict:{path}: no such directory")
    model_dir = root / "FaceXModel" if (root / "FaceXModel").is_dir() else root
    return model_dir


def checkout_files(path: str | os.PathLike) -> tuple[Path, list[Path], dict[str, Path]]:
    """Validate an ICT-FaceKit checkout: (neutral mesh, identity files in order, ICT name -> file).

    ``path`` is the checkout (with ``FaceXModel/``) or the ``FaceXModel`` folder itself.
    Raises TemplateError naming the path and what is missing."""
    model_dir = _model_dir(path)
    neutral = model_dir / NEUTRAL_FILE
    missing = []
    if not neutral.is_file():
        missing.append(f"FaceXModel/{NEUTRAL_FILE}")
    identities = []
    while (model_dir / f"identity{len(identities):03d}.obj").is_file():
        identities.append(model_dir / f"identity{len(identities):03d}.obj")
    if not identities:
        missing.append("FaceXModel/identity000.obj (at least one identity mode)")
    expr = {name: model_dir / f"{name}.obj" for name in ICT_EXPRESSIONS}
    missing += [f"FaceXModel/{p.name}" for p in expr.values() if not p.is_file()]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise TemplateError(f"ict:{path}: not an ICT-FaceKit checkout (missing {shown}); "
                            "download https://github.com/ICT-VGL/ICT-FaceKit and pass its folder")
    return neutral, identities, expr


def files_key(files: list[Path]) -> str:
    """Cache key from each file's name, size and modification time (fast; no full read)."""
    h = hashlib.sha256()
    for p in files:
        st = p.stat()
        h.update(f"{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# MediaPipe -> ICT correspondence

def _knn_faces_closest(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray):
    """Closest surface point on a triangle mesh: (k,) triangle, (k, 3) barycentrics."""
    import trimesh

    tri, closest = closest_points_on_mesh(vertices, faces, points)
    bary = trimesh.triangles.points_to_barycentric(vertices[faces[tri]], closest)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    return tri, bary


def register_mediapipe(ict_vertices: np.ndarray, ict_faces: np.ndarray, face_vertex_mask: np.ndarray,
                       iterations: int = 8) -> dict[str, np.ndarray]:
    """Register the built-in template (MediaPipe's canonical mesh) onto ICT's neutral face.

    1. similarity (Umeyama) taking the built-in's iBUG-68 points 17-67 to ICT's (the jaw points
       are left out: their definitions differ);
    2. non-rigid ICP: ``iterations`` rounds of a uniform-Laplacian deformation of the built-in
       mesh (stiffness decreasing) pulling every vertex to its closest ICT face vertex and the 68
       points to ICT's;
    3. each of MediaPipe's 468 mesh points is projected onto ICT's face triangles.

    ict_vertices (n, 3) metres; ict_faces (f, 3) welded triangles; face_vertex_mask (n,) bool.
    Returns arrays ``lm478_faces`` (478,), ``lm478_bary`` (478, 3), ``lm478_vertex`` (478,) and
    ``lm478_error`` (468,) the registered points' distance to ICT's surface (metres).
    """
    import scipy.sparse.linalg as spla

    bt = builtin_template()
    src = bt.vertices.copy()
    src68 = bt.landmarks68.evaluate(src, bt.faces)
    dst68 = ict_vertices[ICT_LANDMARKS68]
    inner = np.arange(17, 68)
    pose = estimate_similarity_weighted(src68[inner], dst68[inner])
    src = pose.to_camera(src)
    face_ids = np.flatnonzero(face_vertex_mask)
    tree = cKDTree(ict_vertices[face_ids])
    lap = uniform_laplacian(len(src), bt.faces)
    # the 68 points as rows of a sparse interpolation matrix
    rows = np.repeat(np.arange(68), 3)
    cols = bt.faces[bt.landmarks68.faces].ravel()
    b68 = sp.csr_matrix((bt.landmarks68.bary.ravel(), (rows, cols)), shape=(68, len(src)))
    base_delta = lap @ src
    # the built-in's mouth cavity lies behind the lips, where ICT's face has no surface: it takes
    # no closest-point pull (it only follows the lips through the Laplacian)
    data_w = np.ones(len(src))
    if "mouth_bag" in bt.parts:
        data_w[bt.parts["mouth_bag"]] = 0.0
    w_data = sp.diags(data_w)
    for it in range(iterations):
        stiff = 10.0 * (0.5 ** it) + 0.5
        _, nn = tree.query(src)
        target = ict_vertices[face_ids[nn]]
        normal = stiff ** 2 * (lap.T @ lap) + w_data + 4.0 * (b68[inner].T @ b68[inner])
        rhs = stiff ** 2 * (lap.T @ base_delta) + w_data @ target + 4.0 * (b68[inner].T @ dst68[inner])
        solve = spla.factorized(sp.csc_matrix(normal))
        src = np.column_stack([solve(rhs[:, c]) for c in range(3)])
    mp = src[:468]
    sub_faces = ict_faces[np.all(face_vertex_mask[ict_faces], axis=1)]
    tri, bary = _knn_faces_closest(ict_vertices, sub_faces, mp)
    closest = np.einsum("kj,kjd->kd", bary, ict_vertices[sub_faces[tri]])
    # map sub-mesh triangle ids back to ict_faces row ids
    face_rows = np.flatnonzero(np.all(face_vertex_mask[ict_faces], axis=1))
    lm_faces = np.zeros(478, dtype=np.int64)
    lm_bary = np.zeros((478, 3))
    lm_bary[:, 0] = 1.0
    lm_faces[:468] = face_rows[tri]
    lm_bary[:468] = bary
    corners = ict_faces[lm_faces[:468]]
    lm_vertex = np.full(478, -1, dtype=np.int64)
    lm_vertex[:468] = corners[np.arange(468), np.argmax(bary, axis=1)]
    # two MediaPipe points on one vertex would make conflicting anchors: use the nearest vertex
    # of the face region instead for later duplicates
    _, nn = tree.query(closest, k=4)
    used = set()
    for i in range(468):
        if lm_vertex[i] in used:
            for cand in face_ids[nn[i]]:
                if cand not in used:
                    lm_vertex[i] = cand
                    break
        used.add(int(lm_vertex[i]))
    return {"lm478_faces": lm_faces, "lm478_bary": lm_bary, "lm478_vertex": lm_vertex,
            "lm478_error": np.linalg.norm(closest - mp, axis=1)}


# ---------------------------------------------------------------------------------------------
# build and load

def _build(neutral_path: Path, identity_paths: list[Path], expr_paths: dict[str, Path]) -> dict[str, np.ndarray]:
    pos, uv_obj, tri_v, tri_t = read_obj(neutral_path)
    if len(pos) != ICT_VERTEX_COUNT:
        raise TemplateError(f"{neutral_path}: {len(pos)} vertices, expected ICT's {ICT_VERTEX_COUNT}")
    faces, weld, vuv = split_uv_seams(len(pos), tri_v, tri_t, uv_obj)
    vuv = np.column_stack([vuv[:, 0], 1.0 - vuv[:, 1]])

    def shape(path: Path) -> np.ndarray:
        v = _read_obj_vertices(path)
        if v.shape != pos.shape:
            raise TemplateError(f"{path}: {len(v)} vertices, expected {len(pos)} (same topology as the neutral)")
        return ((v - pos) * CENTIMETRES_TO_METRES).astype(np.float32)

    ident = np.stack([shape(p) for p in identity_paths]) if identity_paths else np.zeros((0, len(pos), 3), np.float32)
    ict_expr = np.stack([shape(expr_paths[name]) for name in ICT_EXPRESSIONS])
    verts_m = pos * CENTIMETRES_TO_METRES
    welded_faces = weld[faces]
    mask = np.zeros(len(pos), dtype=bool)
    mask[slice(*ICT_PARTS["face"])] = True
    corr = register_mediapipe(verts_m, welded_faces, mask)
    corr.update(_jaw_points(verts_m, welded_faces, mask, corr))
    return {"positions": verts_m, "faces": faces, "weld": weld, "uv": vuv, "identity": ident,
            "ict_expressions": ict_expr, **corr}


def _jaw_points(vertices: np.ndarray, faces: np.ndarray, face_mask: np.ndarray, corr: dict) -> dict:
    """The iBUG jaw points 0-16 as the built-in template defines them (mixes of MediaPipe's
    face-oval points, data/ibug68_mediapipe.json) carried over by the registration and put on
    ICT's face surface: ``jaw17_faces`` (17,) rows of ``faces``, ``jaw17_bary`` (17, 3)."""

    mp = SurfacePoints(corr["lm478_faces"], corr["lm478_bary"]).evaluate(vertices, faces)
    pts = ibug68_mixing_matrix()[:17] @ mp
    rows = np.flatnonzero(np.all(face_mask[faces], axis=1))
    tri, bary = _knn_faces_closest(vertices, faces[rows], pts)
    return {"jaw17_faces": rows[tri], "jaw17_bary": bary}


def _load_arrays(path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None


# ICT's UVs are UDIM tiles (u's integer part = tile: 0-1 face and head, 2 gums and tongue,
# 3 teeth, 4-5 lacrimal fluid, 6 lashes; eyeballs, eye blend and occlusion reuse tile 0 under
# their own materials).  The model packs them into one atlas of 4 x 2 square cells (an image
# twice as wide as high), cell = column + 4 * row, glTF orientation:
ATLAS_COLUMNS, ATLAS_ROWS = 4, 2
ATLAS_CELLS = {  # part -> cell; parts not named use their UDIM tile
    "gums_tongue": 2, "teeth": 3, "eyeball_left": 4, "eyeball_right": 4,
    "lacrimal_left": 5, "lacrimal_right": 5, "eye_blend_left": 5, "eye_blend_right": 5,
    "eyelashes_left": 6, "eyelashes_right": 6, "eye_occlusion_left": 7, "eye_occlusion_right": 7,
}


def atlas_uv(udim_uv: np.ndarray, weld: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pack ICT's UDIM uv (n, 2) (glTF v orientation) into the [0, 1] atlas; (n, 2) uv and (n,) cell."""
    tile = np.clip(np.floor(udim_uv[:, 0]), 0, ATLAS_COLUMNS * ATLAS_ROWS - 1).astype(np.int64)
    cell = tile.copy()
    for name, c in ATLAS_CELLS.items():
        lo, hi = ICT_PARTS[name]
        cell[(weld >= lo) & (weld < hi)] = c
    local_u = np.clip(udim_uv[:, 0] - tile, 0.0, 1.0)
    local_v = np.clip(udim_uv[:, 1], 0.0, 1.0)
    uv = np.column_stack([(cell % ATLAS_COLUMNS + local_u) / ATLAS_COLUMNS,
                          (cell // ATLAS_COLUMNS + local_v) / ATLAS_ROWS])
    return uv, cell


def _face_of_vertex(faces: np.ndarray, vertex_ids: np.ndarray) -> SurfacePoints:
    """SurfacePoints that sit exactly on the given vertices (a triangle holding each, one-hot weights)."""
    first = np.full(int(faces.max()) + 1, -1, dtype=np.int64)
    flat = faces.ravel()
    order = np.arange(flat.size)[::-1]  # earliest triangle wins
    first[flat[order]] = order // 3
    tri = first[vertex_ids]
    if (tri < 0).any():
        raise TemplateError("ICT template: a landmark vertex is in no triangle")
    bary = (faces[tri] == np.asarray(vertex_ids)[:, None]).astype(np.float64)
    return SurfacePoints(tri, bary)


def _landmarks68(faces: np.ndarray, a: dict[str, np.ndarray]) -> SurfacePoints:
    """ICT's Multi-PIE vertices for points 17-67; for the jaw (0-16) the built-in template's
    definition carried over (see :func:`_jaw_points`): a mesh's jaw points are view dependent,
    and MediaPipe's face oval, which the fine stage pins to the detected silhouette, is what
    the built-in template's jaw follows too.  ICT's own jaw vertices stay in
    ``parts["landmarks68_vertices"]`` for the coarse contour fit."""
    own = _face_of_vertex(faces, ICT_LANDMARKS68)
    tri = own.faces.copy()
    bary = own.bary.copy()
    tri[:17] = a["jaw17_faces"]
    bary[:17] = a["jaw17_bary"]
    return SurfacePoints(tri.astype(np.int64), bary)


def load_ict_template(path: str | os.PathLike, *, use_cache: bool = True) -> FaceModel:
    """The ICT-FaceKit head as a FaceModel (about 29,000 vertices after UV-seam splitting).

    path : an ICT-FaceKit checkout (containing ``FaceXModel/``) or its ``FaceXModel`` folder.
    use_cache : read/write the parsed form in :func:`cache_dir` (cold parse a few seconds,
        warm load well under a second).
    Raises TemplateError when ``path`` is not such a checkout.
    """

    neutral, identities, expr = checkout_files(path)
    files = [neutral, *identities, *expr.values()]
    landmarker = load_model(FACE_LANDMARKER)
    key = hashlib.sha256(f"{files_key(files)}:{len(identities)}:{BUILDER_VERSION}:"
                         f"{landmarker.sha256}:{BUILTIN_VERSION}".encode()).hexdigest()[:16]
    hit = _LOADED.get(key) if use_cache else None
    if hit is not None:
        return hit
    cache = cache_dir() / f"ict-{key}.npz"
    arrays = _load_arrays(cache) if use_cache and cache.is_file() else None
    if arrays is None:
        arrays = _build(neutral, identities, expr)
        if use_cache:
            save_npz_cache(cache, arrays)
    model = _model_from_arrays(arrays, Path(path), key)
    if use_cache:
        _LOADED.clear()  # one ICT model in memory at a time (about 100 MB of shapes)
        _LOADED[key] = model
    return model


_LOADED: dict[str, FaceModel] = {}


def _model_from_arrays(a: dict[str, np.ndarray], path: Path, key: str) -> FaceModel:
    weld = a["weld"].astype(np.int64)
    faces = a["faces"].astype(np.int64)
    vertices = a["positions"][weld]
    identity = a["identity"][:, weld].astype(np.float64)
    ict_expr = a["ict_expressions"][:, weld].astype(np.float64)
    ict_expressions = {name: ict_expr[i] for i, name in enumerate(ICT_EXPRESSIONS)}
    expressions: dict[str, np.ndarray] = {}
    for name, d in ict_expressions.items():
        arkit = arkit_name(name)
        expressions[arkit] = expressions[arkit] + d if arkit in expressions else d
    parts = {}
    for name, (lo, hi) in ICT_PARTS.items():
        parts[name] = np.flatnonzero((weld >= lo) & (weld < hi))
    parts["jaw_right_extended"] = ICT_JAW_RIGHT_EXTENDED
    parts["jaw_left_extended"] = ICT_JAW_LEFT_EXTENDED
    parts["jaw_right"] = ICT_JAW_RIGHT
    parts["jaw_left"] = ICT_JAW_LEFT
    parts["landmarks68_vertices"] = ICT_LANDMARKS68
    # MediaPipe landmark-id groups (ids into the 478 detections, as in the built-in template)

    for name in ("RIGHT_EYE", "LEFT_EYE", "INNER_LIPS", "OUTER_LIPS", "RIGHT_BROW", "LEFT_BROW", "FACE_OVAL"):
        parts[f"lm_{name.lower()}"] = getattr(mpt, name)
    # MediaPipe's rigid-pose (procrustes) landmarks, as for the built-in template

    pose_ids, pose_w = read_procrustes_landmarks(load_model(FACE_LANDMARKER).data)
    lm_vertex = a["lm478_vertex"].astype(np.int64)
    keep = lm_vertex[pose_ids] >= 0
    return FaceModel(
        name="ict",
        vertices=vertices,
        faces=faces,
        uv=atlas_uv(a["uv"], weld)[0],
        landmark_vertices=lm_vertex,
        landmarks68=_landmarks68(faces, a),
        parts=parts,
        expressions=expressions,
        identity_basis=identity,
        pose_landmarks=pose_ids[keep],
        pose_weights=pose_w[keep],
        version=f"ict-facekit {path} key:{key} identity_modes:{len(identity)}",
        weld=weld,
        landmarks478=SurfacePoints(a["lm478_faces"].astype(np.int64), a["lm478_bary"]),
        ict_expressions=ict_expressions,
    )

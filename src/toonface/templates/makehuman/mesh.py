"""The MakeHuman template's FaceModel: hm08 (CC0, :mod:`toonface.templates.makehuman.data`) in
metres with MediaPipe's landmarks registered onto its face, an identity basis of MakeHuman's
own shape targets and its 52 sculpted ARKit face units.

Conventions
-----------
* Model frame and vertices: :func:`toonface.templates.makehuman.body.build_body` of the body
  kind (head, bust, full: metres, feet at ``y = 0``) without its eyeballs (the fit builds its
  own behind the fitted lids); ``parts["source"]`` is each vertex's hm08 id (-1 for the caps'
  centres and the floor marker), ``parts["body_kept"]`` its id in ``build_body(kind)``.
  ``weld[i]`` is the first vertex with vertex ``i``'s hm08 source (UV-seam copies and the caps'
  rims share one), so ``vertices[weld] == vertices`` and ``weld[faces]`` is the seamless
  topology, as for ICT.
* ``uv``: MakeHuman's own layout (glTF orientation, ``v`` down), one atlas for skin, body,
  teeth and tongue.  ``parts`` from MakeHuman's UV segmentation (anny's
  ``segmentation/body_parts_segmentation.png``): ``head``, ``eye_cavity_left/right``,
  ``mouth_cavity``, ``hand_*``, ``foot_*``; ``face`` = the head skin MediaPipe's canonical mesh
  covers once registered; ``body`` (the skin and caps), ``cap``, ``floor``, ``teeth_upper``,
  ``teeth_lower``, ``teeth``, ``gums_tongue`` (the tongue), ``eyelashes_left/right``;
  ``left/right_eye_opening`` and ``mouth_opening``: the head-skin vertices on the rims of the
  eye and mouth cavities, ordered by angle about their centroid seen from the front (hm08 is
  closed there: it has no boundary loops).
* ``identity_basis`` (k, n, 3): one signed mode per MakeHuman incr/decr target pair
  (:data:`IDENTITY_PAIRS`; left and right targets of a pair of features summed into one
  symmetric mode): ``(incr - decr) / 2``, so coefficient +1 is about the ``incr`` target at
  full weight and -1 the ``decr`` one (MakeHuman's sliders are near-antisymmetric; this makes
  the basis linear, as the fit of Eq. 1-3 needs).  A unit is an extreme slider setting, so the
  fit's prior is scaled for it (:data:`IDENTITY_SD`).
* ``expressions``: the 52 face units under their ARKit names, metres.
* ``landmarks478`` / ``landmark_vertices``: MediaPipe's 468 mesh points from its canonical mesh
  registered onto hm08's face (:func:`register_canonical`); the irises are -1.
  ``landmarks68``: the iBUG-68 points as MediaPipe mixes (data/ibug68_mediapipe.json) of the
  registered points, on the surface.
"""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh
from scipy.spatial import cKDTree

from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.laplacian import uniform_laplacian
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.io.files import cache_dir, load_npz_cache, save_npz_cache
from toonface.landmarks import topology as mpt
from toonface.landmarks.canonical_mesh import read_canonical_mesh, read_procrustes_landmarks
from toonface.landmarks.ibug68 import ibug68_mixing_matrix
from toonface.templates.builtin.mesh import closest_points_on_mesh
from toonface.templates.makehuman import data
from toonface.templates.makehuman.body import BUST_CUT_Y, HEAD_CUT_Y, BodyMesh, build_body, submesh
from toonface.types import FaceModel, SurfacePoints

BUILDER_VERSION = 4
SEGMENTATION = "segmentation/body_parts_segmentation.png"
SEGMENT_COLOURS = {  # body_parts_segmentation.yaml (RGB), our part names
    "head": (90, 86, 255), "hand_right": (255, 29, 35), "hand_left": (7, 255, 0),
    "eye_cavity_right": (253, 249, 16), "eye_cavity_left": (249, 108, 136),
    "mouth_cavity": (112, 172, 255), "foot_left": (254, 251, 251), "foot_right": (255, 0, 245),
    "tongue_uv": (206, 153, 167),
}
# (incr, decr) target pairs relative to mpfb2/targets; "{s}" is summed over l and r
IDENTITY_PAIRS = (
    ("head/head-fat-incr", "head/head-fat-decr"),
    ("head/head-scale-horiz-incr", "head/head-scale-horiz-decr"),
    ("head/head-scale-vert-incr", "head/head-scale-vert-decr"),
    ("head/head-scale-depth-incr", "head/head-scale-depth-decr"),
    ("forehead/forehead-scale-vert-incr", "forehead/forehead-scale-vert-decr"),
    ("forehead/forehead-trans-forward", "forehead/forehead-trans-backward"),
    ("forehead/forehead-temple-incr", "forehead/forehead-temple-decr"),
    ("eyebrows/eyebrows-trans-up", "eyebrows/eyebrows-trans-down"),
    ("eyebrows/eyebrows-angle-up", "eyebrows/eyebrows-angle-down"),
    ("eyes/{s}-eye-scale-incr", "eyes/{s}-eye-scale-decr"),
    ("eyes/{s}-eye-trans-up", "eyes/{s}-eye-trans-down"),
    ("eyes/{s}-eye-trans-out", "eyes/{s}-eye-trans-in"),
    ("eyes/{s}-eye-height2-incr", "eyes/{s}-eye-height2-decr"),
    ("eyes/{s}-eye-corner1-up", "eyes/{s}-eye-corner1-down"),
    ("eyes/{s}-eye-corner2-up", "eyes/{s}-eye-corner2-down"),
    ("nose/nose-scale-horiz-incr", "nose/nose-scale-horiz-decr"),
    ("nose/nose-scale-vert-incr", "nose/nose-scale-vert-decr"),
    ("nose/nose-scale-depth-incr", "nose/nose-scale-depth-decr"),
    ("nose/nose-trans-up", "nose/nose-trans-down"),
    ("nose/nose-flaring-incr", "nose/nose-flaring-decr"),
    ("nose/nose-point-width-incr", "nose/nose-point-width-decr"),
    ("nose/nose-nostrils-width-incr", "nose/nose-nostrils-width-decr"),
    ("mouth/mouth-scale-horiz-incr", "mouth/mouth-scale-horiz-decr"),
    ("mouth/mouth-scale-vert-incr", "mouth/mouth-scale-vert-decr"),
    ("mouth/mouth-trans-up", "mouth/mouth-trans-down"),
    ("mouth/mouth-lowerlip-height-incr", "mouth/mouth-lowerlip-height-decr"),
    ("mouth/mouth-upperlip-height-incr", "mouth/mouth-upperlip-height-decr"),
    ("mouth/mouth-trans-forward", "mouth/mouth-trans-backward"),
    ("ears/{s}-ear-scale-incr", "ears/{s}-ear-scale-decr"),
    ("ears/{s}-ear-wing-incr", "ears/{s}-ear-wing-decr"),
    ("chin/chin-width-incr", "chin/chin-width-decr"),
    ("chin/chin-height-incr", "chin/chin-height-decr"),
    ("chin/chin-prominent-incr", "chin/chin-prominent-decr"),
    ("chin/chin-jaw-drop-incr", "chin/chin-jaw-drop-decr"),
    ("cheek/{s}-cheek-bones-incr", "cheek/{s}-cheek-bones-decr"),
    ("cheek/{s}-cheek-volume-incr", "cheek/{s}-cheek-volume-decr"),
    ("cheek/{s}-cheek-inner-incr", "cheek/{s}-cheek-inner-decr"),
    ("neck/neck-scale-horiz-incr", "neck/neck-scale-horiz-decr"),
    ("neck/neck-scale-depth-incr", "neck/neck-scale-depth-decr"),
)
IDENTITY_SD = 0.5          # a MakeHuman slider at full weight taken as 2 standard deviations
JAW_CANDIDATE_M = 0.012    # skin within this of the jaw contour may carry the silhouette point
FACE_COVER_M = 0.004       # head skin within this of the registered canonical mesh is "face"


# ---------------------------------------------------------------------------------------------
# mesh


def _segment_labels(uv: np.ndarray) -> dict[str, np.ndarray]:
    """Each vertex's part from the segmentation image sampled at its uv (glTF orientation)."""
    raw = np.frombuffer(data.checked_bytes(SEGMENTATION), np.uint8)
    img = cv2.cvtColor(cv2.imdecode(raw, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(np.int32)
    h, w = img.shape[:2]
    x = np.clip((uv[:, 0] * w).astype(np.int64), 0, w - 1)
    y = np.clip((uv[:, 1] * h).astype(np.int64), 0, h - 1)
    rgb = img[y, x]
    return {name: np.flatnonzero(np.abs(rgb - np.asarray(c)).sum(axis=1) < 24)
            for name, c in SEGMENT_COLOURS.items()}


def rim_loop(vertices: np.ndarray, faces: np.ndarray, inside: np.ndarray, outside: np.ndarray) -> np.ndarray:
    """Vertex ids of ``outside`` (bool (n,)) that share a triangle with an ``inside`` vertex: a
    cavity's rim, ordered by angle about its centroid in the x-y plane (the loop as seen from
    the front)."""
    touch = np.any(inside[faces], axis=1)
    cand = np.unique(faces[touch])
    rim = cand[outside[cand]]
    c = vertices[rim].mean(axis=0)
    ang = np.arctan2(vertices[rim, 1] - c[1], vertices[rim, 0] - c[0])
    return rim[np.argsort(ang)]


def _mesh_arrays(kind: str) -> dict[str, np.ndarray]:
    """The body mesh of ``kind`` (body.py) without its eyeballs (the fit makes its own behind
    the fitted lids), welded by hm08 source, with parts from the UV segmentation."""
    full = build_body(kind)
    body, kept = submesh(full, ("eye_left", "eye_right", "eyes"))
    n = len(body.vertices)
    src = body.source
    weld = np.arange(n)
    has = src >= 0
    first = np.full(int(src.max()) + 1, -1, np.int64)
    ids = np.flatnonzero(has)
    first[src[ids[::-1]]] = ids[::-1]                    # the lowest vertex id of each source
    weld[has] = first[src[has]]
    out = {"vertices": body.vertices, "faces": body.faces, "uv": body.uv, "weld": weld, "source": src,
           "kept": kept}
    rename = {"skin": "body", "upper_teeth": "teeth_upper", "lower_teeth": "teeth_lower", "tongue": "gums_tongue"}
    for name, ids in body.parts.items():
        out[f"part_{rename.get(name, name)}"] = ids
    lashes = body.parts.get("eyelashes", np.zeros(0, np.int64))
    out["part_eyelashes_left"] = lashes[body.vertices[lashes, 0] > 0]
    out["part_eyelashes_right"] = lashes[body.vertices[lashes, 0] <= 0]
    out["part_teeth"] = np.union1d(out["part_teeth_upper"], out["part_teeth_lower"])
    labels = _segment_labels(body.uv)
    skin = np.zeros(n, bool)
    skin[out["part_body"]] = True
    skin[body.parts.get("cap", [])] = False
    for name, ids in labels.items():
        out[f"part_{name}"] = ids[skin[ids]]
    # a seam copy takes its representative's labels too (weld groups share one position)
    for key in [k for k in out if k.startswith("part_")]:
        mark = np.zeros(n, bool)
        mark[out[key]] = True
        rep = np.zeros(n, bool)
        rep[weld[out[key]]] = True
        out[key] = np.flatnonzero(mark | rep[weld])
    return out, body


def _cavity_rims(v: np.ndarray, wf: np.ndarray, arrays: dict, weld: np.ndarray) -> dict[str, np.ndarray]:
    n = len(v)
    head = np.zeros(n, bool)
    head[weld[arrays["part_head"]]] = True
    rims = {}
    for cav, name in (("eye_cavity_left", "left_eye_opening"), ("eye_cavity_right", "right_eye_opening"),
                      ("mouth_cavity", "mouth_opening")):
        inside = np.zeros(n, bool)
        inside[weld[arrays[f"part_{cav}"]]] = True
        rims[name] = rim_loop(v, wf, inside, head & ~inside)
    return rims


# ---------------------------------------------------------------------------------------------
# MediaPipe -> hm08


def _closest_on(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray):
    tri, closest = closest_points_on_mesh(vertices, faces, points)
    bary = trimesh.triangles.points_to_barycentric(vertices[faces[tri]], closest)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    return tri, bary, np.einsum("kj,kjd->kd", bary, vertices[faces[tri]])


def _nose_tip(v: np.ndarray, head: np.ndarray, eyes_y: float, mouth_y: float) -> np.ndarray:
    ids = head[(np.abs(v[head, 0]) < 0.01) & (v[head, 1] < eyes_y) & (v[head, 1] > mouth_y)]
    return v[ids[np.argmax(v[ids, 2])]]


def register_canonical(v: np.ndarray, wf: np.ndarray, skin_ids: np.ndarray, rims: dict[str, np.ndarray],
                       iterations: int = 8) -> np.ndarray:
    """MediaPipe's canonical mesh (468 points) registered onto hm08's face, (468, 3) metres.

    1. similarity (Umeyama) taking the canonical eye-contour and inner-lip centroids and nose tip
       to hm08's eye and mouth cavity rims' centroids and its nose tip;
    2. non-rigid ICP: ``iterations`` rounds of a uniform-Laplacian deformation of the canonical
       mesh (stiffness halving) pulling every vertex to its closest hm08 skin vertex and the eye
       contours and inner lips to the nearest points of the matching cavity rims (weight 4).
    """
    cv, _, cf = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    src = cv[:468] * 0.01
    cf = cf[np.all(cf < 468, axis=1)]
    contours = {"left_eye_opening": mpt.LEFT_EYE, "right_eye_opening": mpt.RIGHT_EYE, "mouth_opening": mpt.INNER_LIPS}
    s_pts = [src[ids].mean(axis=0) for ids in contours.values()]
    d_pts = [v[rims[name]].mean(axis=0) for name in contours]
    s_pts.append(src[mpt.NOSE_TIP])
    eyes_y = 0.5 * (d_pts[0][1] + d_pts[1][1])
    d_pts.append(_nose_tip(v, skin_ids, eyes_y, d_pts[2][1]))
    pose = estimate_similarity_weighted(np.array(s_pts), np.array(d_pts))
    src = pose.to_camera(src)
    tree = cKDTree(v[skin_ids])
    lap = uniform_laplacian(len(src), cf)
    base_delta = lap @ src
    c_ids = np.concatenate(list(contours.values()))
    rim_pts = {name: v[rims[name]] for name in contours}
    sel = sp.csr_matrix((np.ones(len(c_ids)), (np.arange(len(c_ids)), c_ids)), shape=(len(c_ids), len(src)))
    for it in range(iterations):
        stiff = 10.0 * (0.5 ** it) + 0.5
        _, nn = tree.query(src)
        target = v[skin_ids[nn]]
        c_target = np.vstack([rim_pts[name][cKDTree(rim_pts[name]).query(src[ids])[1]]
                              for name, ids in contours.items()])
        normal = stiff ** 2 * (lap.T @ lap) + sp.eye(len(src)) + 4.0 * (sel.T @ sel)
        rhs = stiff ** 2 * (lap.T @ base_delta) + target + 4.0 * (sel.T @ c_target)
        solve = spla.factorized(sp.csc_matrix(normal))
        src = np.column_stack([solve(rhs[:, c]) for c in range(3)])
    return src


def _correspondence(v: np.ndarray, faces: np.ndarray, weld: np.ndarray, arrays: dict,
                    rims: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = len(v)
    wf = weld[faces]
    head = np.zeros(n, bool)
    head[weld[arrays["part_head"]]] = True
    for cav in ("eye_cavity_left", "eye_cavity_right", "mouth_cavity"):
        head[weld[arrays[f"part_{cav}"]]] = False
    head_ids = np.flatnonzero(head & (np.bincount(wf.ravel(), minlength=n) > 0))
    mp = register_canonical(v, wf, head_ids, rims)
    sub = np.flatnonzero(np.all(head[wf], axis=1))
    tri, bary, closest = _closest_on(v, wf[sub], mp)
    lm_faces = np.zeros(478, np.int64)
    lm_bary = np.tile([1.0, 0.0, 0.0], (478, 1))
    lm_faces[:468] = sub[tri]
    lm_bary[:468] = bary
    corners = wf[lm_faces[:468]]
    lm_vertex = np.full(478, -1, np.int64)
    lm_vertex[:468] = corners[np.arange(468), np.argmax(bary, axis=1)]
    # two MediaPipe points on one vertex would make conflicting anchors: later ones take the
    # nearest free head vertex
    tree = cKDTree(v[head_ids])
    _, nn = tree.query(closest, k=6)
    used: set[int] = set()
    for i in range(468):
        if int(lm_vertex[i]) in used:
            lm_vertex[i] = next((int(c) for c in head_ids[nn[i]] if int(c) not in used), lm_vertex[i])
        used.add(int(lm_vertex[i]))
    # iBUG-68: MediaPipe's mixes of the registered points, put on the surface
    mix = ibug68_mixing_matrix()
    pts68 = mix @ np.vstack([closest, np.zeros((10, 3))])
    t68, b68, on68 = _closest_on(v, wf[sub], pts68)
    t68 = sub[t68]
    # a point that is one MediaPipe point (the lips, eye corners...) sits on that point's vertex:
    # projected onto the surface, an inner-lip point over a parted mouth landed on the other lip
    single = np.flatnonzero(mix.max(axis=1) > 0.99)
    vid = lm_vertex[np.argmax(mix[single], axis=1)]
    holder = _triangle_of(wf, vid)
    t68[single] = holder
    b68[single] = (wf[holder] == vid[:, None]).astype(np.float64)
    on68[single] = v[vid]
    # the face: head skin the registered canonical mesh covers
    d, _ = cKDTree(mp).query(v[head_ids])
    _, on_cm = closest_points_on_mesh(mp, _canonical_faces(), v[head_ids])
    dist = np.linalg.norm(on_cm - v[head_ids], axis=1)
    face = head_ids[(dist < FACE_COVER_M) & (d < 0.02)]
    face = np.union1d(face, lm_vertex[:468])
    lm68v = cKDTree(v).query(on68)[1]
    jaw = on68[:17]
    seg_d = _polyline_distance(v[head_ids], jaw)
    below_eyes = v[head_ids, 1] < v[lm_vertex[[33, 263]], 1].mean()
    cand = head_ids[(seg_d < JAW_CANDIDATE_M) & below_eyes]
    return {"lm478_faces": lm_faces, "lm478_bary": lm_bary, "lm478_vertex": lm_vertex,
            "lm68_faces": t68, "lm68_bary": b68, "lm68_vertex": lm68v,
            "jaw_right": cand[v[cand, 0] < -0.005], "jaw_left": cand[v[cand, 0] > 0.005],
            "face": face, "registered": mp}


def _triangle_of(faces: np.ndarray, vertex_ids: np.ndarray) -> np.ndarray:
    """(k,) a triangle row holding each vertex (the first in ``faces``)."""
    first = np.full(int(faces.max()) + 1, -1, np.int64)
    order = np.arange(faces.size)[::-1]
    first[faces.ravel()[order]] = order // 3
    return first[vertex_ids]


def _canonical_faces() -> np.ndarray:
    _, _, cf = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    return cf[np.all(cf < 468, axis=1)]


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(m,) distance of each point to the polyline through ``line`` (k, 3)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("mkd,kd->mk", points[:, None] - a[None], ab) / np.einsum("kd,kd->k", ab, ab), 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - proj, axis=2).min(axis=1)


# ---------------------------------------------------------------------------------------------
# shapes


def _target(rel: str) -> np.ndarray:
    """(19158, 3) metres: one MakeHuman target."""
    return data.read_target(f"mpfb2/targets/{rel}.target.gz") * data.DECIMETRES_TO_METRES


def identity_modes(body: BodyMesh) -> np.ndarray:
    """(k, n, 3) metres on ``body``, one signed mode per :data:`IDENTITY_PAIRS` entry (see the
    module docstring)."""
    modes = []
    for incr, decr in IDENTITY_PAIRS:
        sides = ("l", "r") if "{s}" in incr else ("",)
        m = sum(0.5 * (_target(incr.format(s=s)) - _target(decr.format(s=s))) for s in sides)
        modes.append(body.offsets(m * IDENTITY_SD))
    return np.stack(modes).astype(np.float32)


def face_units(body: BodyMesh) -> np.ndarray:
    """(52, n, 3) metres on ``body``: the sculpted face units in ARKit order."""
    return np.stack([body.offsets(data.face_unit(n) * data.DECIMETRES_TO_METRES)
                     for n in mpt.ARKIT_NAMES]).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# build and load


def _build(kind: str) -> dict[str, np.ndarray]:
    arrays, body = _mesh_arrays(kind)
    v, faces, weld = arrays["vertices"], arrays["faces"], arrays["weld"]
    rims = _cavity_rims(v, weld[faces], arrays, weld)
    arrays.update({f"part_{k}": r for k, r in rims.items()})
    arrays.update(_correspondence(v, faces, weld, arrays, rims))
    arrays["identity"] = identity_modes(body)
    arrays["expressions"] = face_units(body)
    return arrays


def cache_key(kind: str) -> str:
    landmarker = load_model(FACE_LANDMARKER)
    digest = hashlib.sha256(data.checked_bytes("mpfb2/3dobjs/base.obj")).hexdigest()[:12]
    return hashlib.sha256(f"{data.ANNY_VERSION}:{digest}:{BUILDER_VERSION}:{landmarker.sha256}:"
                          f"{IDENTITY_PAIRS}:{IDENTITY_SD}:{kind}:{BUST_CUT_Y}:{HEAD_CUT_Y}".encode()).hexdigest()[:16]


_LOADED: dict[str, FaceModel] = {}


def makehuman_template(kind: str = "bust", use_cache: bool = True) -> FaceModel:
    """The MakeHuman FaceModel of body ``kind`` (head, bust, full; built once, cached in
    :func:`cache_dir`; the same object per process)."""
    key = cache_key(kind)
    if use_cache and key in _LOADED:
        return _LOADED[key]
    path = cache_dir() / f"makehuman-{kind}-{key}.npz"
    arrays = load_npz_cache(path) if use_cache else None
    if arrays is None:
        arrays = _build(kind)
        if use_cache:
            save_npz_cache(path, arrays)
    model = _model_from_arrays(arrays, key, kind)
    if use_cache:
        _LOADED[key] = model
    return model


def _model_from_arrays(a: dict[str, np.ndarray], key: str, kind: str) -> FaceModel:
    weld = a["weld"].astype(np.int64)
    faces = a["faces"].astype(np.int64)
    parts = {k[5:]: a[k].astype(np.int64) for k in a if k.startswith("part_")}
    parts["face"] = np.flatnonzero(np.isin(weld, a["face"]))
    parts["source"] = a["source"].astype(np.int64)     # hm08 id per vertex (-1: made by body.py)
    parts["body_kept"] = a["kept"].astype(np.int64)    # each vertex's id in build_body(kind)
    parts["landmarks68_vertices"] = a["lm68_vertex"].astype(np.int64)
    parts["jaw_right_extended"] = a["jaw_right"].astype(np.int64)
    parts["jaw_left_extended"] = a["jaw_left"].astype(np.int64)
    for name in ("RIGHT_EYE", "LEFT_EYE", "INNER_LIPS", "OUTER_LIPS", "RIGHT_BROW", "LEFT_BROW", "FACE_OVAL"):
        parts[f"lm_{name.lower()}"] = getattr(mpt, name)
    pose_ids, pose_w = read_procrustes_landmarks(load_model(FACE_LANDMARKER).data)
    lm_vertex = a["lm478_vertex"].astype(np.int64)
    keep = lm_vertex[pose_ids] >= 0
    expr = a["expressions"].astype(np.float64)
    return FaceModel(
        name="makehuman",
        vertices=a["vertices"].astype(np.float64),
        faces=faces,
        uv=a["uv"].astype(np.float64),
        landmark_vertices=lm_vertex,
        landmarks68=SurfacePoints(a["lm68_faces"].astype(np.int64), a["lm68_bary"]),
        parts=parts,
        expressions={n: expr[i] for i, n in enumerate(mpt.ARKIT_NAMES)},
        identity_basis=a["identity"].astype(np.float64),
        pose_landmarks=pose_ids[keep],
        pose_weights=pose_w[keep],
        version=f"makehuman hm08 (anny {data.ANNY_VERSION}) {kind} key:{key} identity_modes:{len(a['identity'])}",
        weld=weld,
        landmarks478=SurfacePoints(a["lm478_faces"].astype(np.int64), a["lm478_bary"]),
    )

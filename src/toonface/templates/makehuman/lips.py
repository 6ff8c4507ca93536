"""The MakeHuman rig's ``close_lips`` and ``untangle_mouth`` steps.  ``close_lips``: lips still apart once the photographed expression is
removed (a portrait showing its teeth) are brought together on the rest head, as the built-in
rig's :func:`toonface.templates.builtin.rig.close_open_mouth` does for the face-only template.

The inner lip contours are the vertices of MediaPipe's 18 inner-lip landmarks (INNER_LIPS in
landmarks/topology.py, through ``landmark_vertices``; the fine stage pinned them to the photo's
inner lips), upper ``k`` facing lower ``k``, and the two corners.  (hm08's
``parts["mouth_opening"]`` is not used: hm08 is closed at the mouth, so that rim is the lips'
contact ring and mixes upper and lower lip vertices.)  Each facing pair apart by more than
:data:`CLEARANCE_M` meets half way in height and depth, :data:`CLEARANCE_M` apart; the corners
stay.  The rest of the skin within :data:`REGION_M` of the mouth (lips, chin, cheeks, the mouth
cavity behind the lips) follows by a biharmonic fill (``L^T L x = 0`` on the welded skin with
the contours and the region's rim as handles), so the lips' inner rolls fold back in.  Teeth,
gums and tongue are rigid parts and stay where the fit put them.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla

from toonface.geom.intersections import self_intersections, untangle
from toonface.geom.laplacian import adjacency, uniform_laplacian
from toonface.landmarks import topology as mpt
from toonface.templates.builtin.rig import LIP_GAP_TO_CLOSE
from toonface.types import FaceModel

CLEARANCE_M = 5e-4      # the closed contours stay this far apart (no z-fighting, no crossing)
REGION_M = 0.035        # skin within this of the mouth centre follows the lips
MOVED_M = 1e-4          # a vertex moved by more than 0.1 mm counts as moved in the report


UPPER = mpt.INNER_LIPS[19:10:-1]   # 191 80 81 82 13 312 311 310 415: right corner to left
LOWER = mpt.INNER_LIPS[1:10]       # 95 88 178 87 14 317 402 318 324: the same, facing them
CORNERS = mpt.INNER_LIPS[[0, 10]]  # 78, 308


def lip_arcs(model: FaceModel) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Welded ``(upper, lower, corners)`` vertex ids of the inner lip contours through the
    MediaPipe correspondence (``landmark_vertices``): ``upper[k]`` faces ``lower[k]``; None
    where the model lacks one of them."""
    lv = model.landmark_vertices
    ids = lv[np.concatenate([UPPER, LOWER, CORNERS])]
    if np.any(ids < 0):
        return None
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    ids = weld[ids]
    return ids[:9], ids[9:18], ids[18:]


def lip_gap(vertices: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """The vertical opening (metres, + apart, - crossed) between each facing pair."""
    return vertices[upper, 1] - vertices[lower, 1]


def mouth_width(vertices: np.ndarray, corners: np.ndarray) -> float:
    return float(np.linalg.norm(vertices[corners[0]] - vertices[corners[1]]))


def meeting_moves(vertices: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(9, 3) moves of the upper and the lower contour: each pair apart by more than
    CLEARANCE_M meets half way (height and depth), CLEARANCE_M apart vertically."""
    up, lo = vertices[upper], vertices[lower]
    open_ = (up[:, 1] - lo[:, 1]) > CLEARANCE_M
    mid = 0.5 * (up + lo)
    mu, ml = np.zeros_like(up), np.zeros_like(lo)
    mu[open_, 1] = (mid[:, 1] + 0.5 * CLEARANCE_M - up[:, 1])[open_]
    ml[open_, 1] = (mid[:, 1] - 0.5 * CLEARANCE_M - lo[:, 1])[open_]
    mu[open_, 2] = (mid[:, 2] - up[:, 2])[open_]
    ml[open_, 2] = (mid[:, 2] - lo[:, 2])[open_]
    return mu, ml


def close_lips(model: FaceModel, vertices: np.ndarray, skin: np.ndarray,
               skin_faces: np.ndarray) -> tuple[np.ndarray, dict | None]:
    """``vertices`` (n, 3, welded: every seam copy equals its representative) with the lips
    closed, and the correction record for the rig's report (None when the mouth is already
    closed: widest gap at most ``LIP_GAP_TO_CLOSE`` of the mouth width).  ``skin`` / ``skin_faces``:
    the welded skin vertex ids and triangles the fill runs on."""
    arcs = lip_arcs(model)
    if arcs is None:
        return vertices, None
    upper, lower, corners = arcs
    width = mouth_width(vertices, corners)
    widest = float(lip_gap(vertices, upper, lower).max())
    if widest <= LIP_GAP_TO_CLOSE * width:
        return vertices, None
    handles = np.concatenate([upper, lower, corners])
    values = np.vstack([*meeting_moves(vertices, upper, lower), np.zeros((2, 3))])
    centre = vertices[handles].mean(axis=0)
    region = skin[np.linalg.norm(vertices[skin] - centre, axis=1) < REGION_M]
    region = np.union1d(region, handles)
    n = len(vertices)
    local = np.full(n, -1, np.int64)
    local[region] = np.arange(len(region))
    tri = skin_faces[np.all(local[skin_faces] >= 0, axis=1)]
    inside = np.zeros(n, bool)
    inside[region] = True
    adj = adjacency(n, skin_faces)
    rim = region[np.asarray(adj[region] @ (~inside).astype(float)).ravel() > 0]
    rim = rim[~np.isin(rim, handles)]
    fixed = local[np.concatenate([handles, rim])]
    fixed_values = np.vstack([values, np.zeros((len(rim), 3))])
    lap = uniform_laplacian(len(region), local[tri])
    q = (lap.T @ lap).tocsr()
    free = np.setdiff1d(np.arange(len(region)), fixed)
    x = np.zeros((len(region), 3))
    x[fixed] = fixed_values
    if len(free):
        rhs = -(q[free][:, fixed] @ fixed_values)
        solve = spla.factorized(q[free][:, free].tocsc())
        x[free] = np.column_stack([solve(rhs[:, c]) for c in range(3)])
    out = np.array(vertices, dtype=np.float64, copy=True)
    out[region] += x
    moved = np.linalg.norm(x, axis=1)
    record = {"step": "close_lips", "vertices_moved": int(np.count_nonzero(moved > MOVED_M)),
              "max_move_mm": round(float(moved.max()) * 1000, 2),
              "gap_mm": round(widest * 1000, 2),
              "gap_after_mm": round(float(lip_gap(out, upper, lower).max()) * 1000, 2)}
    return out, record


# the parts behind the lips and lids, left out of the mouth's untangling (teeth, gums and tongue
# are rigid; the cavities are hidden; the lashes are rooted inside the lids by design)
INTERIOR_PARTS = ("mouth_cavity", "eye_cavity_left", "eye_cavity_right", "gums_tongue", "teeth", "eyelashes")
UNTANGLE_REGION_M = 0.04   # skin within this of the mouth centre may move to undo crossings


def visible_faces(model: FaceModel) -> np.ndarray:
    """The model's triangles (welded vertex ids) of the outer surface: every part but
    :data:`INTERIOR_PARTS`."""
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    hidden = np.concatenate([np.asarray(model.parts[p]) for p in INTERIOR_PARTS if p in model.parts])
    faces = model.faces[~np.isin(model.faces, hidden).any(axis=1)]
    return weld[faces]


def untangle_mouth(model: FaceModel, vertices: np.ndarray) -> tuple[np.ndarray, dict | None]:
    """The rig's ``untangle_mouth`` step: ``vertices`` (welded) with the lips' crossings undone.

    Fitting the lips to a photo's open or smiling mouth, taking the expression off and closing
    the lips fold hm08's inner lip rolls through each other (the sample: 188 crossings after
    ``close_lips``).  The outer-surface vertices within :data:`UNTANGLE_REGION_M` of the mouth
    that take part in a crossing are smoothed towards their neighbours, round after round,
    until none is left or no round helps (:func:`toonface.geom.intersections.untangle`).
    Returns the vertices and the correction record (crossings before and after, vertices
    moved, the largest move), or None when nothing crossed."""
    arcs = lip_arcs(model)
    if arcs is None:
        return vertices, None
    upper, lower, corners = arcs
    faces = visible_faces(model)
    centre = vertices[np.concatenate([upper, lower, corners])].mean(axis=0)
    movable = np.zeros(len(vertices), bool)
    movable[np.unique(faces)] = True
    movable &= np.linalg.norm(vertices - centre, axis=1) < UNTANGLE_REGION_M
    near = faces[movable[faces].any(axis=1)]
    before = len(self_intersections(vertices, near))
    if before == 0:
        return vertices, None
    out, _ = untangle(vertices, faces, movable)
    after = len(self_intersections(out, near))
    moved = np.linalg.norm(out - vertices, axis=1)
    return out, {"step": "untangle_mouth", "crossings_before": before, "crossings_after": after,
                 "vertices_moved": int((moved > MOVED_M).sum()), "max_move_mm": round(float(moved.max()) * 1e3, 2)}

"""The MakeHuman rig's ``close_lips`` step: lips still apart once the photographed expression is
removed (a portrait showing its teeth) are brought together on the rest head, as the built-in
rig's :func:`toonface.templates.builtin.rig.close_open_mouth` does for the face-only template.

The inner lip contour is hm08's mouth opening (``parts["mouth_opening"]``, an ordered loop of
38 vertices), split into its upper and lower arcs at the two mouth corners, which are found
through the MediaPipe correspondence (``landmark_vertices`` of landmarks 78 and 308; the upper
arc is the one holding landmark 13).  Each arc vertex moves half way towards the other arc at
the same x (its height and depth there, linearly interpolated), so the contours meet
:data:`CLEARANCE_M` apart; the corners stay.  The rest of the skin within :data:`REGION_M` of
the mouth (lips, chin, cheeks, the mouth cavity behind the lips) follows by a biharmonic fill
(``L^T L x = 0`` on the welded skin with the arcs and the region's rim as handles).  Teeth,
gums and tongue are rigid parts and stay where the fit put them.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla

from toonface.geom.laplacian import adjacency, uniform_laplacian
from toonface.templates.builtin.rig import LIP_GAP_TO_CLOSE
from toonface.types import FaceModel

CLEARANCE_M = 5e-4      # the closed contours stay this far apart (no z-fighting, no crossing)
REGION_M = 0.035        # skin within this of the mouth centre follows the lips
MOVED_M = 1e-4          # a vertex moved by more than 0.1 mm counts as moved in the report


def lip_arcs(model: FaceModel) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Welded ``(upper, lower, corners)`` vertex ids of the inner lip contour, or None where the
    model has no ordered mouth loop holding both corners."""
    if "mouth_opening" not in model.parts:
        return None
    weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
    loop = weld[np.asarray(model.parts["mouth_opening"])]
    lv = model.landmark_vertices
    right, left, top = (int(weld[lv[i]]) if lv[i] >= 0 else -1 for i in (78, 308, 13))
    where = {int(v): k for k, v in enumerate(loop)}
    if right not in where or left not in where:
        return None
    a, b = sorted((where[right], where[left]))
    arc1, arc2 = loop[a + 1:b], np.concatenate([loop[b + 1:], loop[:a]])
    if len(arc1) == 0 or len(arc2) == 0:
        return None
    upper_first = top in set(arc1.tolist()) if top >= 0 else (
        model.vertices[arc1, 1].mean() > model.vertices[arc2, 1].mean())
    upper, lower = (arc1, arc2) if upper_first else (arc2, arc1)
    return upper, lower, np.array([right, left])


def lip_gap(vertices: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """The vertical opening (metres, + apart, - crossed) at each upper arc vertex: its height
    less the lower arc's at the same x."""
    lx = vertices[lower, 0]
    order = np.argsort(lx)
    return vertices[upper, 1] - np.interp(vertices[upper, 0], lx[order], vertices[lower, 1][order])


def mouth_width(vertices: np.ndarray, corners: np.ndarray) -> float:
    return float(np.linalg.norm(vertices[corners[0]] - vertices[corners[1]]))


def _towards(vertices: np.ndarray, ids: np.ndarray, other: np.ndarray, side: float) -> np.ndarray:
    """(len(ids), 3) moves: half way to the other arc's (y, z) at each vertex's x, stopping
    CLEARANCE_M / 2 short on ``side`` (+1 above, -1 below); only where the arcs are apart by
    more than the clearance."""
    ox = vertices[other, 0]
    order = np.argsort(ox)
    x = vertices[ids, 0]
    oy = np.interp(x, ox[order], vertices[other, 1][order])
    oz = np.interp(x, ox[order], vertices[other, 2][order])
    y, z = vertices[ids, 1], vertices[ids, 2]
    gap = side * (y - oy)
    move = np.zeros((len(ids), 3))
    open_ = gap > CLEARANCE_M
    mid_y = 0.5 * (y + oy) + side * 0.5 * CLEARANCE_M
    move[open_, 1] = (mid_y - y)[open_]
    move[open_, 2] = (0.5 * (oz - z))[open_]
    return move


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
    values = np.vstack([_towards(vertices, upper, lower, +1.0), _towards(vertices, lower, upper, -1.0),
                        np.zeros((2, 3))])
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

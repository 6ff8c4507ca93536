"""The MakeHuman rig's lip contours and its ``untangle_mouth`` step (a kept expression's fitted
mouth, whose inner lip rolls the fit may fold through each other).

The inner lip contours are the vertices of MediaPipe's 18 inner-lip landmarks (INNER_LIPS in
landmarks/topology.py, through ``landmark_vertices``; the fine stage pinned them to the photo's
inner lips), upper ``k`` facing lower ``k``, and the two corners.  (hm08's
``parts["mouth_opening"]`` is not used: hm08 is closed at the mouth, so that rim is the lips'
contact ring and mixes upper and lower lip vertices.)  With the expression removed, the lips are
closed by contacts.py's ``settle_contacts`` step instead, before anything crosses.
"""
from __future__ import annotations

import numpy as np

from toonface.geom.intersections import self_intersections, untangle
from toonface.landmarks import topology as mpt
from toonface.templates.ict.rig import split_loop
from toonface.types import FaceModel

MOVED_M = 1e-4          # a vertex moved by more than 0.1 mm counts as moved in the reports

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


def ring_pairs(model: FaceModel) -> tuple[np.ndarray, np.ndarray] | None:
    """Welded ``(upper, lower)`` facing vertex pairs along hm08's lip contact ring
    (``parts["mouth_opening"]``, ordered round the mouth): the ring split at its extreme
    vertices in x into the upper and the lower arc, each upper vertex paired with the lower one
    nearest it in x.  Denser than :func:`lip_arcs`' nine landmark pairs (a rolled lip passed
    through its partner between them); None where the model has no such ring."""
    arcs = split_loop(model, "mouth_opening")
    if arcs is None:
        return None
    upper, lower, _ = arcs
    nearest = np.abs(model.vertices[upper, 0][:, None] - model.vertices[lower, 0][None]).argmin(axis=1)
    pairs = np.unique(np.column_stack([upper, lower[nearest]]), axis=0)   # one row per pair
    return pairs[:, 0], pairs[:, 1]


def lip_gap(vertices: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """The vertical opening (metres, + apart, - crossed) between each facing pair."""
    return vertices[upper, 1] - vertices[lower, 1]


def mouth_width(vertices: np.ndarray, corners: np.ndarray) -> float:
    return float(np.linalg.norm(vertices[corners[0]] - vertices[corners[1]]))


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

    Fitting the lips to a photo's open or smiling mouth can fold hm08's inner lip rolls through
    each other; with the expression kept (``--keep-expression``) the fitted mouth stays, so its
    crossings are undone here.  The outer-surface vertices within :data:`UNTANGLE_REGION_M` of the mouth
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

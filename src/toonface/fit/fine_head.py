"""Fine reconstruction for a full-head template (ICT-FaceKit): paper Sec. 3.2, Eq. 9-11, on the
skin, with the inner parts carried along.

* The *skin* is the connected surface holding the face (ICT: face, head and neck, and the eye and
  mouth sockets, which share their rims with the face).  It is deformed as in
  :mod:`toonface.fit.fine` (uniform Laplacian, ``L = I - D^-1 A`` with +1 diagonal, on the welded
  topology ``weld[faces]`` so UV seams cannot open) with the landmark vertices pulled to the
  lifted 2D targets (Eq. 11), plus a weak pull of the non-face skin (head, neck, sockets) to its
  coarse position, so the displacement dies out smoothly instead of extrapolating over the head:

      min ||L (X' - X)||^2 + w^2 sum_a ||x'_a - c_a||^2 + eps^2 sum_{h in head} ||x'_h - x_h||^2

* A body template's cut cap (``parts["cap"]``, MakeHuman's bust and head) is held at its coarse
  place exactly (Dirichlet vertices), so the flat cap stays flat.
* Parts lying on the skin (lacrimal fluid, eye blend and occlusion meshes, eyelashes) take the
  displacement of their nearest skin vertices (inverse-distance mix of 4).
* Rigid parts (eyeballs; teeth, gums and tongue) move by the similarity that best maps their
  holder (the skin within ``HOLDER_RADIUS`` of them: eyelids and socket; lips and mouth socket)
  from its coarse to its fine position.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from toonface.fit.coarse import project_orthographic
from toonface.fit.fine import FINE_ANCHOR_WEIGHT, lift_targets
from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.laplacian import adjacency, uniform_laplacian
from toonface.geom.sparse_solve import factor_spd, solve_columns
from toonface.types import CoarseFit, FaceModel, FineFit

HEAD_WEIGHT = 0.05
HOLDER_RADIUS = 0.006  # metres
ATTACHED_PARTS = ("lacrimal_left", "lacrimal_right", "eye_blend_left", "eye_blend_right",
                  "eye_occlusion_left", "eye_occlusion_right", "eyelashes_left", "eyelashes_right")
RIGID_GROUPS = {"eye_left": ("eyeball_left",), "eye_right": ("eyeball_right",),
                "mouth": ("teeth", "gums_tongue")}


class _HeadSystem:
    """Per-model precomputation: welded skin, its factored normal matrix, attachments."""

    def __init__(self, model: FaceModel, weight: float):
        n = len(model.vertices)
        weld = model.weld if model.weld is not None else np.arange(n)
        self.weld = weld
        wf = weld[model.faces]
        face = np.unique(weld[model.parts["face"]])
        # the skin: every welded vertex connected to the face
        ncomp, label = connected_components(adjacency(n, wf), directed=False)
        skin_labels = np.unique(label[face])
        in_skin = np.isin(label, skin_labels) & (np.bincount(wf.ravel(), minlength=n) > 0)
        in_skin[face] = True
        self.skin = np.flatnonzero(in_skin)
        local = np.full(n, -1, dtype=np.int64)
        local[self.skin] = np.arange(len(self.skin))
        tri = wf[np.all(in_skin[wf], axis=1)]
        lap = uniform_laplacian(len(self.skin), local[tri])
        ids = np.flatnonzero(model.landmark_vertices >= 0)
        self.landmark_ids = ids
        self.anchors = local[weld[model.landmark_vertices[ids]]]
        if (self.anchors < 0).any():
            raise ValueError("a landmark vertex is not on the skin")
        referenced = np.bincount(wf.ravel(), minlength=n) > 0
        head = np.ones(len(self.skin), dtype=bool)
        head[local[face[referenced[face]]]] = False  # unreferenced vertices keep the weak pull
        diag = np.zeros(len(self.skin))
        diag[head] = HEAD_WEIGHT ** 2
        np.add.at(diag, self.anchors, weight ** 2)
        self.weight = weight
        self.head_w = np.where(head, HEAD_WEIGHT ** 2, 0.0)
        self.lap = lap
        normal = sp.csr_matrix(lap.T @ lap + sp.diags(diag))
        # a body template's cut cap keeps its coarse place exactly (Dirichlet): the cap is a flat
        # ear-clipped polygon, and the weak pull let its rim drift by hundredths of a millimetre
        # out of the plane, which flipped its slivers through each other
        held = np.zeros(len(self.skin), bool)
        cap = local[weld[np.asarray(model.parts.get("cap", []), np.int64)]]
        held[cap[cap >= 0]] = True
        held[self.anchors] = False
        self.held = np.flatnonzero(held)
        self.free = np.flatnonzero(~held)
        self.coupling = normal[self.free][:, self.held]
        self.factor = factor_spd(normal[self.free][:, self.free])
        # attached parts: nearest skin vertices
        reps = np.unique(weld)
        skin_tree = cKDTree(model.vertices[self.skin])
        att = np.unique(weld[np.concatenate([model.parts[p] for p in ATTACHED_PARTS if p in model.parts])])
        self.attached = att
        d, nn = skin_tree.query(model.vertices[att], k=4)
        w = 1.0 / np.maximum(d, 1e-5)
        self.att_nn, self.att_w = nn, w / w.sum(axis=1, keepdims=True)
        self.rigid = []
        for parts in RIGID_GROUPS.values():
            parts = [p for p in parts if p in model.parts]
            if not parts:
                continue
            members = np.unique(weld[np.concatenate([model.parts[p] for p in parts])])
            dist, _ = cKDTree(model.vertices[members]).query(model.vertices[self.skin])
            holder = np.flatnonzero(dist < HOLDER_RADIUS)
            if len(holder) >= 4:
                self.rigid.append((members, holder))
        self.reps = reps


_SYSTEMS: dict[tuple[int, float], tuple[FaceModel, _HeadSystem]] = {}


def head_system(model: FaceModel, weight: float = FINE_ANCHOR_WEIGHT) -> _HeadSystem:
    """The cached precomputation for a model (by object identity) and anchor weight."""
    key = (id(model), float(weight))
    hit = _SYSTEMS.get(key)
    if hit is None or hit[0] is not model:
        if len(_SYSTEMS) > 4:
            _SYSTEMS.clear()
        hit = (model, _HeadSystem(model, weight))
        _SYSTEMS[key] = hit
    return hit[1]


def fit_fine_head(model: FaceModel, coarse: CoarseFit, targets2d: np.ndarray,
                  eye_snapped: np.ndarray | None = None, weight: float = FINE_ANCHOR_WEIGHT) -> FineFit:
    """Deform the coarse head so landmark vertex ``i`` projects onto ``targets2d[i]`` (478, 2) px,
    carrying the attached and rigid inner parts (see the module docstring).  Vertices in the
    model frame; every UV-seam copy equals its representative (``vertices[weld]``)."""
    sysm = head_system(model, weight)
    cam = coarse.pose.to_camera(coarse.vertices)
    out = cam.copy()
    skin_cam = cam[sysm.skin]
    targets = lift_targets(targets2d[sysm.landmark_ids], skin_cam[sysm.anchors])
    rhs = sysm.lap.T @ (sysm.lap @ skin_cam) + sysm.head_w[:, None] * skin_cam
    np.add.at(rhs, sysm.anchors, sysm.weight ** 2 * targets)
    new_skin = skin_cam.copy()                   # the held vertices (a cut cap) stay
    rhs = rhs[sysm.free] - sysm.coupling @ skin_cam[sysm.held]
    new_skin[sysm.free] = solve_columns(sysm.factor, rhs)
    out[sysm.skin] = new_skin
    disp = new_skin - skin_cam
    out[sysm.attached] = cam[sysm.attached] + np.einsum("kj,kjd->kd", sysm.att_w, disp[sysm.att_nn])
    for members, holder in sysm.rigid:
        sim = estimate_similarity_weighted(skin_cam[holder], new_skin[holder])
        out[members] = sim.to_camera(cam[members])
    out = out[sysm.weld]
    vertices = coarse.pose.to_model(out)
    anchors_full = model.landmark_vertices[sysm.landmark_ids]
    proj = project_orthographic(coarse.pose, vertices[anchors_full])
    residual = float(np.sqrt(np.mean(np.sum((proj - targets2d[sysm.landmark_ids]) ** 2, axis=1))))
    snapped = np.zeros(0, dtype=np.int64) if eye_snapped is None else np.asarray(eye_snapped)
    return FineFit(vertices, np.asarray(targets2d, dtype=np.float64), snapped, residual)

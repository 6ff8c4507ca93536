"""Fine reconstruction (paper Sec. 3.2): Laplacian deformation that makes the landmark vertices
land exactly on the (eye-refined) 2D landmarks.

Paper Eq. 9 defines the uniform Laplacian coordinates (see laplacian.py), Eq. 10 the energy
``||L V' - L V||^2 + w^2 sum_a ||v'_a - c_a||^2``, and Eq. 11 lifts each 2D landmark to 3D with
the depth of its vertex in the coarse result.  The deformation runs in the camera frame, where
the 2D targets live, and the result is mapped back to the model frame.
"""
from __future__ import annotations

import numpy as np

from toonface.fit.coarse import image_to_camera, project_orthographic, shape_system
from toonface.types import CoarseFit, FaceModel, FineFit

FINE_ANCHOR_WEIGHT = 10.0


def lift_targets(targets2d: np.ndarray, coarse_camera: np.ndarray) -> np.ndarray:
    """Paper Eq. 11: a 3D target per anchor from its 2D landmark (image px) and the coarse
    vertex depth (camera frame).  (k, 2), (k, 3) -> (k, 3) camera frame."""
    cam = image_to_camera(np.column_stack([targets2d, np.zeros(len(targets2d))]))
    cam[:, 2] = coarse_camera[:, 2]
    return cam


def fit_fine(model: FaceModel, coarse: CoarseFit, targets2d: np.ndarray,
             eye_snapped: np.ndarray | None = None, weight: float = FINE_ANCHOR_WEIGHT) -> FineFit:
    """Deform the coarse mesh so landmark vertex ``i`` projects onto ``targets2d[i]`` (478, 2).

    Uses the template's factored system (anchors = landmark vertices); the camera-frame
    coarse vertices give the Laplacian coordinates, so the result keeps the coarse detail.
    """
    ids = np.flatnonzero(model.landmark_vertices >= 0)
    anchors = model.landmark_vertices[ids]
    coarse_cam = coarse.pose.to_camera(coarse.vertices)
    targets = lift_targets(targets2d[ids], coarse_cam[anchors])
    system = shape_system(model, weight)
    # the system's anchor order is landmark order, as in coarse.shape_system
    fine_cam = system.solve(system.laplacian @ coarse_cam, targets)
    vertices = coarse.pose.to_model(fine_cam)
    proj = project_orthographic(coarse.pose, vertices[anchors])
    residual = float(np.sqrt(np.mean(np.sum((proj - targets2d[ids]) ** 2, axis=1))))
    snapped = np.zeros(0, dtype=np.int64) if eye_snapped is None else np.asarray(eye_snapped)
    return FineFit(vertices, np.asarray(targets2d, dtype=np.float64), snapped, residual)

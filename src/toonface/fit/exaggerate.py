"""Cartoon proportions in 3D: ``--exaggerate`` acting on the coarse shape, not only on the image.

The toon style's warp (stylize/styles.py) already enlarges the eyes, shrinks the nose and lifts
the chin in the image, and so in the landmarks every fit follows.  This step, between the coarse
and the fine fit, does to the 3D shape what a 2D warp cannot:

1. **Deviations from the template's mean amplified**: a morphable template's identity
   coefficients are scaled by ``1 + DEVIATION_GAIN * amount`` (the shape moves by the same
   factor along its identity modes; the expression is untouched).  The built-in template has no
   identity basis: there the depth (model z) of its deviation from the template is amplified
   alike (the x-y part carries the expression and is where the fine fit pins the landmarks).
2. **Larger eyes**: the region round each eye (MediaPipe's eye contour vertices, within
   ``EYE_REACH`` eye widths of their centre, fading smoothly) scaled about the eye's centre by
   up to ``1 + EYE_GAIN * amount``, in depth too, so lids and socket grow with the opening.
3. **A rounder head**: in the face plane (model x-y) about the face oval's centre, each
   direction's radius is moved towards the oval's mean radius by ``ROUND_GAIN * amount`` of the
   way (the oval's radius read at that angle, interpolated between its landmarks), fully inside
   the oval and fading to nothing at ``ROUND_REACH`` oval radii (the neck and body stay).

The mouth is left as fitted (the three steps' displacement fades in between ``MOUTH_KEEP``
mouth widths from its centre): the rig's lip steps (closing, ordering, untangling) are tuned
on the fitted lips, and the amplified depth there made mouthFunnel bring the sample's lips
0.6 mm closer than at rest.

The fine fit then deforms this shape onto the (warped) landmarks as before, so the result
still lands on the cartoon image's landmarks; what survives it is the depth, the skull and
everything between the landmarks.  ``amount`` is the ``--exaggerate`` value, 0..1; 0 changes
nothing.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.types import CoarseFit, FaceModel

DEVIATION_GAIN = 0.6   # identity deviation x (1 + gain * amount)
EYE_GAIN = 0.25        # eye region scale at its centre, 1 + gain * amount
EYE_REACH = 1.3        # eye widths from the eye centre where the scaling has faded out
ROUND_GAIN = 0.35      # of the way from each direction's radius to the mean
ROUND_REACH = 1.6      # oval radii where the rounding has faded out
MOUTH_KEEP = (0.7, 1.3)  # mouth widths from its centre: the shape kept as fitted inside, changed fully outside


def _landmark_points(model: FaceModel, vertices: np.ndarray, ids: np.ndarray) -> np.ndarray:
    lv = model.landmark_vertices[ids]
    return vertices[lv[lv >= 0]]


def _fade(t: np.ndarray) -> np.ndarray:
    """1 at t <= 0, 0 at t >= 1, smooth (C1) in between."""
    return 1.0 - smoothstep(t)


def amplify_deviation(model: FaceModel, coarse: CoarseFit, amount: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Step 1: the vertices and identity coefficients with the deviation amplified."""
    g = DEVIATION_GAIN * amount
    v = np.array(coarse.vertices, dtype=np.float64, copy=True)
    coeffs = coarse.identity_coefficients
    if model.identity_basis is not None and coeffs is not None and len(coeffs):
        k = min(len(coeffs), len(model.identity_basis))
        v += g * np.tensordot(np.asarray(coeffs[:k], np.float64), model.identity_basis[:k], axes=1)
        return v, np.asarray(coeffs, np.float64) * (1.0 + g)
    v[:, 2] += g * (v[:, 2] - model.vertices[:, 2])
    return v, coeffs


def enlarge_eyes(model: FaceModel, vertices: np.ndarray, amount: float) -> np.ndarray:
    """Step 2: each eye's region scaled about its contour's centre (module docstring)."""
    v = np.array(vertices, dtype=np.float64, copy=True)
    for contour in (mpt.RIGHT_EYE, mpt.LEFT_EYE):
        pts = _landmark_points(model, vertices, contour)
        if len(pts) < 8:
            continue
        c = pts.mean(axis=0)
        width = float(np.ptp(pts[:, 0]))
        if width <= 0:
            continue
        d = np.linalg.norm(vertices - c, axis=1) / (EYE_REACH * width)
        s = EYE_GAIN * amount * _fade(d)
        v += s[:, None] * (vertices - c)
    return v


def round_head(model: FaceModel, vertices: np.ndarray, amount: float) -> np.ndarray:
    """Step 3: the face-plane profile pulled towards a circle about the oval's centre."""
    oval = _landmark_points(model, vertices, mpt.FACE_OVAL)
    if len(oval) < 8:
        return np.array(vertices, dtype=np.float64, copy=True)
    c = oval[:, :2].mean(axis=0)
    rel = oval[:, :2] - c
    ang, rad = np.arctan2(rel[:, 1], rel[:, 0]), np.linalg.norm(rel, axis=1)
    order = np.argsort(ang)
    ang, rad = ang[order], rad[order]
    mean = float(rad.mean())
    v = np.array(vertices, dtype=np.float64, copy=True)
    p = v[:, :2] - c
    a = np.arctan2(p[:, 1], p[:, 0])
    r_oval = np.interp(a, ang, rad, period=2 * np.pi)
    factor = 1.0 + ROUND_GAIN * amount * (mean / r_oval - 1.0)
    r = np.linalg.norm(p, axis=1) / np.maximum(r_oval, 1e-12)
    w = _fade((r - 1.0) / (ROUND_REACH - 1.0))
    v[:, :2] = c + p * (1.0 + w * (factor - 1.0))[:, None]
    return v


def exaggerate_coarse(model: FaceModel, coarse: CoarseFit, amount: float) -> tuple[CoarseFit, dict | None]:
    """The coarse fit with cartoon proportions (module docstring) and what changed, for the
    report (``{"step": "exaggerate_shape", "amount", "max_move_mm", "mean_move_mm"}``), or the
    fit unchanged and None when ``amount`` is 0."""
    amount = float(amount)
    if amount <= 0:
        return coarse, None
    v, coeffs = amplify_deviation(model, coarse, amount)
    v = enlarge_eyes(model, v, amount)
    v = round_head(model, v, amount)
    lips = _landmark_points(model, coarse.vertices, mpt.INNER_LIPS)
    if len(lips) >= 4:
        width = max(float(np.ptp(lips[:, 0])), 1e-9)
        d = np.linalg.norm(coarse.vertices - lips.mean(axis=0), axis=1) / width
        keep = _fade((d - MOUTH_KEEP[0]) / (MOUTH_KEEP[1] - MOUTH_KEEP[0]))
        v = v + keep[:, None] * (coarse.vertices - v)
    move = np.linalg.norm(v - coarse.vertices, axis=1) * 1e3
    report = {"step": "exaggerate_shape", "amount": round(amount, 3), "max_move_mm": round(float(move.max()), 2),
              "mean_move_mm": round(float(move.mean()), 2)}
    return replace(coarse, vertices=v, identity_coefficients=coeffs), report

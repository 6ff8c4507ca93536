"""Eyes: eye-contour landmark refinement (paper Sec. 3.2.1) and eyeballs (Sec. 4.3).

No registry package ships face-parsing weights, so each eye is segmented inside the region its
landmarks predict with colour cues: a skin colour model is taken from the cheek just below the
eye, and pixels far from it in CIELAB (sclera, iris, lash line) form the eye.  Each contour
landmark is then snapped to the nearest point of the segmented boundary, within a bounded
distance, when the segmentation is plausible.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from toonface.fit.coarse import project_orthographic
from toonface.landmarks import topology as mpt
from toonface.types import Eyeball, FaceModel, FaceObservation, Pose

MAX_SNAP_FRACTION = 0.12     # of the eye width
AREA_RATIO_RANGE = (0.6, 1.8)  # segmented area / landmark polygon area accepted
EYEBALL_DEPTH = 0.6          # centre behind the opening, in eye widths
EYEBALL_GAP = 0.03           # sphere surface behind the nearest lid vertex, in eye widths
EYEBALL_MAX_RADIUS = 0.5     # in eye widths (a real eyeball: about 0.4)
EYEBALL_MAX_TILT_DEG = 15.0  # the eyeball's axis within this of the face's forward direction


@dataclass(frozen=True)
class EyeSegmentation:
    """One eye's segmentation in image pixels: mask (h, w) bool of the crop, its origin (x0, y0)."""

    mask: np.ndarray
    origin: tuple[int, int]
    accepted: bool
    reason: str


def segment_eye(image: np.ndarray, contour: np.ndarray) -> EyeSegmentation:
    """Segment one eye near its (16, 2) landmark contour by distance from the cheek's colour."""
    width = float(np.linalg.norm(contour[0] - contour[8]))
    height = float(np.ptp(contour[:, 1]))
    pad = 0.6 * width
    h, w = image.shape[:2]
    x0, y0 = int(max(0, contour[:, 0].min() - pad)), int(max(0, contour[:, 1].min() - pad))
    x1, y1 = int(min(w, contour[:, 0].max() + pad)), int(min(h, contour[:, 1].max() + pad + height * 2))
    crop = image[y0:y1, x0:x1]
    if width < 6 or crop.size == 0:
        return EyeSegmentation(np.zeros((1, 1), bool), (x0, y0), False, "eye too small to segment")
    lab = cv2.cvtColor(crop, cv2.COLOR_RGB2LAB).astype(np.float32)
    local = contour - np.array([x0, y0])
    poly = np.zeros(crop.shape[:2], np.uint8)
    cv2.fillPoly(poly, [np.round(local).astype(np.int32)], 1)
    cheek = np.zeros_like(poly)
    cv2.fillPoly(cheek, [np.round(local + np.array([0, max(height, 0.2 * width) * 1.6])).astype(np.int32)], 1)
    cheek &= ~ndimage.binary_dilation(poly.astype(bool), iterations=max(1, int(0.05 * width))).astype(np.uint8)
    if cheek.sum() < 10:
        return EyeSegmentation(poly.astype(bool), (x0, y0), False, "no cheek pixels for a skin model")
    skin = lab[cheek.astype(bool)]
    med = np.median(skin, axis=0)
    spread = np.median(np.abs(skin - med), axis=0) + np.array([4.0, 2.0, 2.0])
    dist = np.sqrt((((lab - med) / spread) ** 2).sum(axis=2))
    near = ndimage.binary_dilation(poly.astype(bool), iterations=max(1, int(0.15 * width)))
    vals = dist[near]
    thr, _ = cv2.threshold(np.clip(vals * 16, 0, 255).astype(np.uint8).reshape(-1, 1), 0, 255,
                           cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    mask = (dist * 16 > thr) & near
    mask = ndimage.binary_closing(mask, iterations=2)
    mask = ndimage.binary_fill_holes(mask)
    labels, n = ndimage.label(mask)
    if n == 0:
        return EyeSegmentation(mask, (x0, y0), False, "nothing segmented")
    overlap = ndimage.sum(poly, labels, index=np.arange(1, n + 1))
    mask = labels == (1 + int(np.argmax(overlap)))
    ratio = mask.sum() / max(poly.sum(), 1)
    ok = AREA_RATIO_RANGE[0] <= ratio <= AREA_RATIO_RANGE[1]
    return EyeSegmentation(mask, (x0, y0), bool(ok), f"area ratio {ratio:.2f}")


def snap_to_boundary(points: np.ndarray, seg: EyeSegmentation, max_move: float) -> tuple[np.ndarray, np.ndarray]:
    """Move each (k, 2) point to the nearest boundary pixel of the mask when that is within
    ``max_move`` px.  Returns the new points and a (k,) bool of which moved."""
    contours, _ = cv2.findContours(seg.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return points.copy(), np.zeros(len(points), bool)
    boundary = np.vstack([c.reshape(-1, 2) for c in contours]).astype(np.float64) + np.array(seg.origin)
    d = np.linalg.norm(points[:, None, :] - boundary[None, :, :], axis=2)
    nearest = d.argmin(axis=1)
    dmin = d[np.arange(len(points)), nearest]
    moved = dmin <= max_move
    out = points.copy()
    out[moved] = boundary[nearest[moved]]
    return out, moved


def refine_eye_landmarks(image: np.ndarray, landmarks2d: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Paper 3.2.1: snap both eyes' contour landmarks to the segmented eye boundary.

    landmarks2d : (478, 2) px.  Returns new (478, 2), the ids that moved, and notes."""
    out = landmarks2d.copy()
    moved_ids, notes = [], []
    for name, ids in (("right", mpt.RIGHT_EYE), ("left", mpt.LEFT_EYE)):
        contour = landmarks2d[ids]
        seg = segment_eye(image, contour)
        if not seg.accepted:
            notes.append(f"{name} eye refinement skipped: {seg.reason}")
            continue
        width = float(np.linalg.norm(contour[0] - contour[8]))
        new, moved = snap_to_boundary(contour, seg, MAX_SNAP_FRACTION * width)
        out[ids] = new
        moved_ids.extend(ids[moved].tolist())
    return out, np.array(moved_ids, dtype=np.int64), notes


# -- eyeballs ----------------------------------------------------------------------------

def uv_sphere(rings: int = 24, segments: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit sphere with its pole on +z: positions (m, 3), faces (g, 3), uv (m, 2), and the polar
    angle theta (m,) of each vertex (0 at the front pole)."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    uv = np.stack([ph / (2 * np.pi), th / np.pi], axis=-1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return pos, faces, uv, th.ravel()


def _eye_frame(opening: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and outward (+z facing) unit normal of an eye opening loop (k, 3, in loop
    order).  The normal is the loop's vector area (half the sum of p_i x p_i+1), not a plane
    fit: a drawn slit of an eye, far wider than tall and curving back at its corners, has its
    least-spread direction along y, and a plane fit would put the eyeball above the eye."""
    c = opening.mean(axis=0)
    p = opening - c
    area = 0.5 * np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    if np.linalg.norm(area) < 1e-12:
        return c, np.array([0.0, 0.0, 1.0])
    n = area / np.linalg.norm(area)
    return c, (n if n[2] >= 0 else -n)


def fit_eyeball_sphere(opening: np.ndarray, eye_width: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Sphere behind an eye opening: centre ``EYEBALL_DEPTH`` eye widths behind the opening's
    centroid, radius so that every lid vertex stays ``EYEBALL_GAP`` eye widths in front of it.
    Returns centre (3,), radius, and the outward axis (3,)."""
    c, n = _eye_frame(opening)
    tilt = np.degrees(np.arccos(np.clip(n[2], -1, 1)))
    if tilt > EYEBALL_MAX_TILT_DEG:       # towards +z: an eye faces forward, give or take
        side = n - np.array([0, 0, n[2]])
        side /= max(np.linalg.norm(side), 1e-12)
        a = np.radians(EYEBALL_MAX_TILT_DEG)
        n = np.cos(a) * np.array([0.0, 0.0, 1.0]) + np.sin(a) * side
    centre = c - n * EYEBALL_DEPTH * eye_width
    radius = float(np.linalg.norm(opening - centre, axis=1).min() - EYEBALL_GAP * eye_width)
    if radius > EYEBALL_MAX_RADIUS * eye_width:
        # a slit of an eye leaves room for a ball far larger than a head holds (it would come
        # through the brow): a smaller one, brought forward until it is as near the lids
        radius = EYEBALL_MAX_RADIUS * eye_width
        lo, hi = 0.0, EYEBALL_DEPTH * eye_width
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(opening - (c - n * mid), axis=1).min() - EYEBALL_GAP * eye_width < radius:
                lo = mid
            else:
                hi = mid
        centre = c - n * hi
    return centre, radius, n


def _inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(..., 2) points -> bool mask of those inside the (k, 2) polygon (rasterised test)."""
    x0, y0 = np.floor(polygon.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(polygon.max(axis=0)).astype(int) + 2
    raster = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(raster, [np.round((polygon - (x0, y0)) * 4).astype(np.int32)], 1, shift=2)
    ix = np.round(points[..., 0] - x0).astype(int)
    iy = np.round(points[..., 1] - y0).astype(int)
    ok = (ix >= 0) & (iy >= 0) & (ix < raster.shape[1]) & (iy < raster.shape[0])
    out = np.zeros(points.shape[:-1], bool)
    out[ok] = raster[iy[ok], ix[ok]].astype(bool)
    return out


def eyeball_texture(image: np.ndarray, sphere_px: np.ndarray, front: np.ndarray, theta: np.ndarray,
                   theta_iris: float, eye_polygon: np.ndarray) -> np.ndarray:
    """Lat-long eyeball texture (h, w, 3) uint8 from the photo.

    sphere_px : (h, w, 2) image position of each texel's point on the sphere (orthographic, the
    fitted pose); front : (h, w) bool, texel faces the camera; theta : (h, w) polar angle from the
    eye's axis.  Texels that project inside the eye opening take the photo's pixels (so the rest
    pose reproduces the photo's eye); the rest of the iris disc (``theta < theta_iris``) takes the
    mean iris colour, and everything else the sclera colour seen in the photo.
    """
    sampled = cv2.remap(image, sphere_px[..., 0].astype(np.float32), sphere_px[..., 1].astype(np.float32),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    visible = front & _inside_polygon(sphere_px, eye_polygon)
    iris_zone = theta < theta_iris
    seen_iris = visible & iris_zone
    mean_iris = sampled[seen_iris].mean(axis=0) if seen_iris.sum() > 4 else np.array([70.0, 50.0, 35.0])
    seen_sclera = visible & ~iris_zone
    sclera = np.array([236.0, 234.0, 228.0])
    if seen_sclera.sum() > 4:
        bright = sampled[seen_sclera]
        bright = bright[bright.sum(axis=1) >= np.percentile(bright.sum(axis=1), 60)]
        sclera = 0.5 * sclera + 0.5 * bright.mean(axis=0)
    tex = np.empty(theta.shape + (3,), np.float32)
    tex[:] = sclera
    tex[iris_zone] = mean_iris
    tex[visible] = sampled[visible]
    return np.clip(tex, 0, 255).astype(np.uint8)


def build_eyeball(side: str, opening: np.ndarray, eye_width: float, pose: Pose, image: np.ndarray,
                  iris_center_px: np.ndarray, iris_ring_px: np.ndarray, eye_polygon_px: np.ndarray) -> Eyeball:
    """One textured eyeball (model frame) behind a fitted eye opening."""
    centre, radius, axis = fit_eyeball_sphere(opening, eye_width)
    ex = np.array([1.0, 0, 0]) - axis * axis[0]
    ex /= np.linalg.norm(ex)
    ey = np.cross(axis, ex)
    unit, faces, uv, _ = uv_sphere()
    frame = np.stack([ex, ey, axis])  # rows: local axes in model coordinates
    verts = centre + radius * unit @ frame
    iris_r_px = float(np.mean(np.linalg.norm(iris_ring_px - iris_center_px, axis=1)))
    theta_iris = float(np.arcsin(np.clip(iris_r_px / (pose.scale * radius), 0.05, 0.95)))
    tw, th_ = 256, 128
    theta = (np.arange(th_) + 0.5) / th_ * np.pi
    phi = (np.arange(tw) + 0.5) / tw * 2 * np.pi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    local = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1)
    points = centre + radius * local.reshape(-1, 3) @ frame
    px = project_orthographic(pose, points).reshape(th_, tw, 2)
    front = ((local.reshape(-1, 3) @ frame) @ pose.rotation.T)[:, 2].reshape(th_, tw) > 0
    tex = eyeball_texture(image, px, front, T, theta_iris, eye_polygon_px)
    return Eyeball(side, centre, radius, verts, faces, uv, tex)


def build_eyeballs(model: FaceModel, vertices: np.ndarray, pose: Pose, image: np.ndarray,
                   obs: FaceObservation, landmarks2d: np.ndarray) -> tuple[Eyeball, Eyeball]:
    """Both eyeballs (right, left) behind the fitted eye openings of ``vertices`` (a template
    with MediaPipe's topology: ``parts`` names the openings), textured from the detected irises;
    ``landmarks2d`` (478, 2) are the fitted mesh's points in the image."""
    eyes = []
    for side, opening, contour, centre, ring in (
        ("right", "right_eye_opening", mpt.RIGHT_EYE, mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS),
        ("left", "left_eye_opening", mpt.LEFT_EYE, mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS),
    ):
        width = float(np.linalg.norm(vertices[contour[0]] - vertices[contour[8]]))
        eyes.append(build_eyeball(side, vertices[model.parts[opening]], width, pose, image,
                                  obs.landmarks[centre, :2], obs.landmarks[ring, :2], landmarks2d[contour]))
    return tuple(eyes)

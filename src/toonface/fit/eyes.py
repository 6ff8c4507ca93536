"""Eyes: eye-contour landmark refinement (paper Sec. 3.2.1) and eyeballs (Sec. 4.3).

No registry package ships face-parsing weights, so each eye is segmented inside the region its
landmarks predict with colour cues: a skin colour model is taken from the cheek just below the
eye, and pixels far from it in CIELAB (sclera, iris, lash line) form the eye.  Each contour
landmark is then snapped to the nearest point of the segmented boundary, within a bounded
distance, when the segmentation is plausible.

The eyeballs' textures are painted (:func:`paint_eye`), never cut from the image: the detected
iris gives its colour (:func:`measure_iris`, lifted to a readable lightness by
:func:`iris_colour`), its size on the ball (:func:`iris_angle_on_ball`) and its centre
(:func:`gaze_on_ball`); sclera, pupil, limbal ring, fibres and catchlight are drawn.  Cut from a
photo, the texture carried the lash line and lid skin, which crossed the white as a dark
stroke when the eye turned.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy import ndimage

from toonface.geom.ramps import smoothstep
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


IRIS_MIN_LIGHTNESS = 32.0     # CIELAB L*: a drawn or stylized iris is often near black
DEFAULT_IRIS_RGB = (92, 64, 44)
SCLERA_RGB = (240, 238, 232)
PUPIL_RGB = (14, 11, 11)
PUPIL_FRACTION = 0.42         # pupil radius / iris radius
LIMBUS_FRACTION = 0.8         # the iris darkens from here (of its radius) to the limbal ring at its rim
LIMBUS_DARKEN = 0.5
CATCHLIGHT = (0.38, 0.38, 0.2)   # (right, up) offset and radius in iris radii; +right = the subject's left
IRIS_ANGLE_RANGE = (0.15, 0.9)   # radians: the iris disc's half-angle on the ball, clipped to this
MAX_GAZE_OFFSET_DEG = 15.0       # the painted iris centre within this of the eyeball's axis
EYE_TEXTURE_SIZE = (512, 256)    # lat-long (w, h)


def iris_colour(rgb) -> np.ndarray:
    """The measured iris colour with its CIELAB lightness raised to at least
    ``IRIS_MIN_LIGHTNESS`` (hue and chroma kept; a grey one takes brown's), so the pupil still
    reads against it."""
    lab = cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, 1, 3) / 255.0, cv2.COLOR_RGB2LAB)
    if lab[0, 0, 0] < IRIS_MIN_LIGHTNESS:
        lab[..., 0] = IRIS_MIN_LIGHTNESS
        chroma = float(np.hypot(lab[0, 0, 1], lab[0, 0, 2]))
        if chroma < 10.0:   # a near-black iris has no hue to keep: the commonest, brown
            brown = cv2.cvtColor(np.asarray(DEFAULT_IRIS_RGB, np.float32).reshape(1, 1, 3) / 255.0,
                                 cv2.COLOR_RGB2LAB)
            lab[..., 1:] = brown[..., 1:]
    return np.clip(cv2.cvtColor(lab, cv2.COLOR_LAB2RGB).reshape(3) * 255.0, 0, 255)


def measure_iris(image: np.ndarray, centre_px: np.ndarray, ring_px: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The detected iris's colour and radius in ``image``: RGB (3,) float, the median of an
    annulus from 0.5 to 0.85 of the radius below the upper lid's usual reach (its top quarter
    left out; inside 0.5 sit the pupil and a drawn catchlight), or None when too few pixels;
    radius in px (the mean distance of MediaPipe's 4 ring points from the centre)."""
    c = np.asarray(centre_px, np.float64)
    r = float(np.mean(np.linalg.norm(np.asarray(ring_px, np.float64) - c, axis=1)))
    h, w = image.shape[:2]
    x0, y0 = (max(0, int(np.floor(v - r - 1))) for v in c)
    x1, y1 = min(w, int(np.ceil(c[0] + r + 1))), min(h, int(np.ceil(c[1] + r + 1)))
    if r < 1.0 or x1 <= x0 or y1 <= y0:
        return None, r
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64) + 0.5
    d = np.hypot(xx - c[0], yy - c[1]) / r
    sel = (d > 0.5) & (d < 0.85) & (yy - c[1] > -0.5 * r)
    if sel.sum() < 6:
        return None, r
    return np.median(image[y0:y1, x0:x1][sel].reshape(-1, 3).astype(np.float64), axis=0), r


def _smoothstep(edge: float, x: np.ndarray, width: float) -> np.ndarray:
    """0 below ``edge - width / 2``, 1 above ``edge + width / 2``, smooth in between."""
    return smoothstep((x - edge) / max(width, 1e-9) + 0.5)


def paint_eye(directions: np.ndarray, iris_rgb, iris_angle: float,
              iris_direction=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Procedural eyeball colours, never sampled from a photo: for each unit ``directions``
    (..., 3) from the ball's centre in the eye's frame (x = the subject's left, y = up, z = the
    eye's axis), a clean sclera, an iris disc of half-angle ``iris_angle`` (radians) about
    ``iris_direction`` in ``iris_rgb`` with radial fibres (a few azimuthal frequencies of fixed
    phase), lighter round the pupil and darkening to a limbal ring at its rim, a dark pupil, and
    one catchlight up and to the subject's left (the same on both eyes, as from one light).
    Returns (..., 3) uint8."""
    d = np.asarray(directions, np.float64)
    a = np.asarray(iris_direction, np.float64)
    a = a / np.linalg.norm(a)
    ex = np.cross([0.0, 1.0, 0.0], a)
    ex = ex / max(np.linalg.norm(ex), 1e-12)
    ey = np.cross(a, ex)
    out = np.empty(d.shape[:-1] + (3,), np.float64)
    out[:] = SCLERA_RGB
    cos_a = d @ a
    near = cos_a > np.cos(min(np.pi, 1.1 * iris_angle))      # only the iris disc and its rim differ
    dn = d[near]
    ang = np.arccos(np.clip(cos_a[near], -1.0, 1.0))
    rho = ang / iris_angle                          # 1 = the iris's rim
    psi = np.arctan2(dn @ ey, dn @ ex)              # azimuth round the iris
    edge = 0.04                                     # soft edges, in iris radii
    iris = np.asarray(iris_rgb, np.float64)
    fibres = (0.10 * np.sin(23 * psi + 0.7) + 0.07 * np.sin(37 * psi + 2.1) + 0.05 * np.sin(61 * psi + 4.0)) \
        * _smoothstep(PUPIL_FRACTION + 0.05, rho, 0.1)
    collarette = 0.18 * (1 - _smoothstep(PUPIL_FRACTION + 0.15, rho, 0.2))
    limbus = LIMBUS_DARKEN * _smoothstep(0.5 * (LIMBUS_FRACTION + 1), rho, 1 - LIMBUS_FRACTION)
    shade = (1.0 + fibres + collarette) * (1.0 - limbus)
    col = np.clip(iris * shade[:, None], 0, 255)
    in_iris = (1 - _smoothstep(1.0, rho, edge))[:, None]
    in_pupil = (1 - _smoothstep(PUPIL_FRACTION, rho, edge))[:, None]
    o = (1 - in_iris) * np.asarray(SCLERA_RGB, np.float64) + in_iris * col
    o = (1 - in_pupil) * o + in_pupil * np.asarray(PUPIL_RGB, np.float64)
    gx, gy, gr = CATCHLIGHT
    g = np.hypot(np.sin(ang) * np.cos(psi) - gx * np.sin(iris_angle),
                 np.sin(ang) * np.sin(psi) - gy * np.sin(iris_angle)) / (gr * np.sin(iris_angle))
    glint = (1 - _smoothstep(1.0, g, 0.3))[:, None]
    o = (1 - glint) * o + glint * np.array([252.0, 252.0, 248.0])
    out[near] = o
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@lru_cache(maxsize=4)
def latlong_directions(size: tuple[int, int] = EYE_TEXTURE_SIZE) -> np.ndarray:
    """(h, w, 3) unit directions of a lat-long texture's texel centres in :func:`uv_sphere`'s
    layout (row = polar angle from the front pole +z, column = azimuth from +x).  Cached:
    read-only."""
    w, h = size
    theta = (np.arange(h) + 0.5) / h * np.pi
    phi = (np.arange(w) + 0.5) / w * 2 * np.pi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    out = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1)
    out.setflags(write=False)
    return out


def iris_angle_on_ball(iris_radius_px: float, pose: Pose, radius: float) -> float:
    """Half-angle (radians) of an iris ``iris_radius_px`` wide in the image on a ball of
    ``radius`` metres seen through ``pose``: arcsin of their ratio, clipped to ``IRIS_ANGLE_RANGE``."""
    s = iris_radius_px / max(pose.scale * radius, 1e-12)
    return float(np.clip(np.arcsin(np.clip(s, 0.0, 1.0)), *IRIS_ANGLE_RANGE))


def gaze_on_ball(centre: np.ndarray, radius: float, frame: np.ndarray, pose: Pose,
                 iris_centre_px: np.ndarray) -> np.ndarray:
    """Unit direction in the eye's frame (rows of ``frame``: its x, y, axis in model
    coordinates) of the ball's front point that projects onto the detected iris centre,
    within ``MAX_GAZE_OFFSET_DEG`` of the axis; the axis when the ray misses the ball."""
    R = np.asarray(pose.rotation, np.float64)
    cam_c = pose.to_camera(np.asarray(centre, np.float64)[None])[0]
    target = np.array([iris_centre_px[0], -iris_centre_px[1]])
    off = (target - cam_c[:2]) / (pose.scale * radius)     # in ball radii, camera x / y
    if np.hypot(*off) >= 1.0:
        return np.array([0.0, 0.0, 1.0])
    local_cam = np.array([off[0], off[1], np.sqrt(1.0 - off @ off)])
    direction = R.T @ local_cam                           # model frame (R orthonormal)
    local = frame @ direction
    lim = np.radians(MAX_GAZE_OFFSET_DEG)
    tilt = np.arccos(np.clip(local[2], -1, 1))
    if tilt > lim:
        side = local[:2] / max(np.linalg.norm(local[:2]), 1e-12)
        local = np.array([np.sin(lim) * side[0], np.sin(lim) * side[1], np.cos(lim)])
    return local / np.linalg.norm(local)


def build_eyeball(side: str, opening: np.ndarray, eye_width: float, pose: Pose, image: np.ndarray,
                  iris_center_px: np.ndarray, iris_ring_px: np.ndarray, eye_polygon_px: np.ndarray) -> Eyeball:
    """One eyeball (model frame) behind a fitted eye opening, its lat-long texture painted
    (:func:`paint_eye`) from the detected iris's colour, size and centre: nothing is cut from
    the image, so no lid or lash shows on the white in any gaze.  ``eye_polygon_px`` is kept
    for the callers' signature (the eye's contour in the image)."""
    centre, radius, axis = fit_eyeball_sphere(opening, eye_width)
    ex = np.array([1.0, 0, 0]) - axis * axis[0]
    ex /= np.linalg.norm(ex)
    ey = np.cross(axis, ex)
    unit, faces, uv, _ = uv_sphere()
    frame = np.stack([ex, ey, axis])  # rows: local axes in model coordinates
    verts = centre + radius * unit @ frame
    rgb, iris_r_px = measure_iris(image, iris_center_px, iris_ring_px)
    colour = iris_colour(DEFAULT_IRIS_RGB if rgb is None else rgb)
    angle = iris_angle_on_ball(iris_r_px, pose, radius)
    gaze = gaze_on_ball(centre, radius, frame, pose, np.asarray(iris_center_px, np.float64))
    tex = paint_eye(latlong_directions(), colour, angle, gaze)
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

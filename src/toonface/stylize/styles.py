"""Stylization: photo -> cartoon image, with the landmarks carried through (paper Sec. 3, stage 0).

The paper turns the photo into a cartoon with a StyleGAN "layer swapping" (Toonify) model.  No
package registry ships such weights and we run on a CPU, so three styles are offered:

``toon`` (default for photos)
    A classical CPU stylizer in two parts.

    1. *Geometric exaggeration*, driven by the detected landmarks: each eye is magnified about its
       centre (contour points move out by ``1 + 0.35 * exaggerate``), the nose shrinks towards
       its centre and the chin and jaw are pulled up and in towards the face centre.  The warp is
       a smooth forward displacement field ``D`` (sums of Gaussian radial fields, attenuated to
       exactly zero on a ring outside the face oval so the background does not move).  The
       landmarks move by ``D`` exactly; the image is resampled with the inverse map, found by a
       fixed-point iteration ``x <- y - D(x)`` on a coarse grid and upsampled.  Detectors lose
       accuracy on cartoons, so the cartoon's landmarks are the warped photo landmarks.
    2. *Cartoon look* (stylize/cartoon.py): semantic regions (skin, hair, clothes and
       background from the person mask, warped with the image, and colour; brows, eyes, lips,
       mouth and teeth from the landmarks), each filled with one clean colour from the photo
       (a robust median) times a soft low-frequency tone (no posterization bands), ink lines on
       the features and where the regions meet (the silhouette), flat irises with a catch light.
       Without landmarks no region can be told: the image is posterized instead (bilateral
       smoothing, a k-means CIELAB palette through an RGB lookup table, difference-of-Gaussian
       outlines).

``onnx:PATH[,size=N|WxH,order=rgb|bgr,range=-1..1|0..1|0..255,layout=nchw|nhwc]``
    A user-supplied image-to-image ONNX model (an AnimeGANv2 or Toonify export, say) run with
    onnxruntime on the CPU.  The image is resized to the model size (default: the model's static
    input size, else 512), converted, run, and the output resized back.  Such models keep the
    geometry, so the landmarks are carried through unchanged.

``none``
    The input already is a cartoon: passthrough.
"""
from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from toonface.errors import ModelFileError, ToonfaceError
from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.landmarks.detect import person_mask as detect_person_mask
from toonface.stylize.cartoon import REGION_NAMES, cartoon

STYLES = ("toon", "none", "onnx:PATH")
EYE_GAIN = 0.35      # eye contour scale is 1 + EYE_GAIN * exaggerate
NOSE_GAIN = 0.22     # nose scale about its centre is about 1 - NOSE_GAIN * exaggerate
CHIN_GAIN = 0.10     # chin moves this fraction of its distance to the face centre, times exaggerate

# MediaPipe ids used by the warp
_NOSE_PTS = np.array([4, 1, 2, 5, 195, 98, 327, 129, 358, 48, 278, 64, 294])
_NOSE_WING = (129, 358)
_NOSE_BRIDGE = 6


# =========================================================================== results and specs


@dataclass(frozen=True)
class StyleResult:
    """What :func:`stylize` returns.

    image : (h, w, 3) uint8 RGB, same size as the input.
    landmarks : (478, 3) float, image frame, the landmarks carried through to ``image`` (warped
        with the image for ``toon``); None when no landmarks were given.
    style : the style that ran (``"toon"``, ``"none"`` or ``"onnx:PATH"``).
    notes : human readable notes (warp skipped, model size used, ...).
    timings : seconds per internal stage (``warp``, ``regions``, ``fill``, ``outline``, ...).
    person_mask : (h, w) float32 the person mask moved with the image (``toon`` with landmarks
        and a mask), else None.
    regions : (h, w) uint8 region labels of ``toon`` (stylize/cartoon.py ``REGION_NAMES``), or None.
    """

    image: np.ndarray
    landmarks: np.ndarray | None
    style: str
    notes: tuple[str, ...] = ()
    timings: dict = field(default_factory=dict, compare=False)
    person_mask: np.ndarray | None = field(default=None, compare=False)
    regions: np.ndarray | None = field(default=None, compare=False)

    @property
    def hair_mask(self) -> np.ndarray | None:
        """(h, w) bool: the hair the cartoon drew (fit/hair.py's region, warped), or None."""
        return None if self.regions is None else self.regions == REGION_NAMES.index("hair")


@dataclass(frozen=True)
class StyleSpec:
    """A parsed ``--style`` value.

    kind : ``"toon"``, ``"none"`` or ``"onnx"``.
    path : the ONNX model file (``onnx`` only).
    size : (w, h) the model input size, or None for "the model's static size, else 512".
    order : ``"rgb"`` or ``"bgr"`` channel order the model expects.
    value_range : ``"-1..1"``, ``"0..1"`` or ``"0..255"``.
    layout : ``"nchw"`` or ``"nhwc"``.
    text : the spec as written.
    """

    kind: str
    path: str | None = None
    size: tuple[int, int] | None = None
    order: str = "rgb"
    value_range: str = "-1..1"
    layout: str = "nchw"
    text: str = ""

    def __str__(self) -> str:
        return self.text or self.kind


_RANGES = {"-1..1": (-1.0, 1.0), "0..1": (0.0, 1.0), "0..255": (0.0, 255.0)}
_ONNX_KEYS = ("size", "order", "range", "layout")


def parse_style(spec: str | StyleSpec) -> StyleSpec:
    """Parse ``'toon'``, ``'none'`` or ``'onnx:PATH[,size=512,order=rgb,range=-1..1,layout=nchw]'``.

    Options follow the path, comma separated; a path may itself contain commas as long as no
    comma is followed by one of the option names.  Raises :class:`ToonfaceError` (also a
    ``ValueError``) naming the spec when it is not understood.
    """
    if isinstance(spec, StyleSpec):
        return spec
    if not isinstance(spec, str):
        raise StyleSpecError(f"style {spec!r}: expected a string such as 'toon', 'none' or 'onnx:model.onnx'")
    text = spec.strip()
    low = text.lower()
    if low in ("toon", "none"):
        return StyleSpec(kind=low, text=low)
    if not low.startswith("onnx:"):
        raise StyleSpecError(f"style {spec!r}: unknown style (choose toon, none or onnx:PATH"
                             "[,size=512,order=rgb|bgr,range=-1..1|0..1|0..255,layout=nchw|nhwc])")
    rest = text[5:]
    parts = rest.split(",")
    opts: dict[str, str] = {}
    while len(parts) > 1 and re.match(r"^\s*(%s)\s*=" % "|".join(_ONNX_KEYS), parts[-1], re.I):
        key, _, value = parts.pop().partition("=")
        key = key.strip().lower()
        if key in opts:
            raise StyleSpecError(f"style {spec!r}: option {key!r} given twice")
        opts[key] = value.strip().lower()
    path = ",".join(parts).strip()
    if not path:
        raise StyleSpecError(f"style {spec!r}: no model path after 'onnx:'")
    size = None
    if "size" in opts:
        m = re.fullmatch(r"(\d+)(?:x(\d+))?", opts["size"])
        if not m:
            raise StyleSpecError(f"style {spec!r}: size must be N or WxH in pixels, got {opts['size']!r}")
        w = int(m.group(1))
        h = int(m.group(2)) if m.group(2) else w
        if not (8 <= w <= 4096 and 8 <= h <= 4096):
            raise StyleSpecError(f"style {spec!r}: size {w}x{h} outside 8..4096")
        size = (w, h)
    order = opts.get("order", "rgb")
    if order not in ("rgb", "bgr"):
        raise StyleSpecError(f"style {spec!r}: order must be rgb or bgr, got {order!r}")
    vrange = opts.get("range", "-1..1")
    if vrange not in _RANGES:
        raise StyleSpecError(f"style {spec!r}: range must be one of {', '.join(_RANGES)}, got {vrange!r}")
    layout = opts.get("layout", "nchw")
    if layout not in ("nchw", "nhwc"):
        raise StyleSpecError(f"style {spec!r}: layout must be nchw or nhwc, got {layout!r}")
    return StyleSpec(kind="onnx", path=path, size=size, order=order, value_range=vrange, layout=layout, text=text)


class StyleSpecError(ToonfaceError, ValueError):
    """A ``--style`` value that cannot be parsed (exit code 2, like other bad command lines)."""

    exit_code = 2


# =========================================================================== entry point


def stylize(pixels, landmarks: np.ndarray | None = None, spec: str | StyleSpec = "toon",
            exaggerate: float = 0.5, person_mask: np.ndarray | None = None) -> StyleResult:
    """Stylize one image.

    Parameters
    ----------
    pixels : (h, w, 3) uint8 RGB (a :class:`~toonface.types.LoadedImage` is accepted too).
    landmarks : (478, 3) float image-frame landmarks of the face (from the photo), or None.
        With ``toon`` they drive the exaggeration warp and are returned warped.
    spec : ``'toon'``, ``'none'``, ``'onnx:PATH[,...]'`` or a :class:`StyleSpec`.
    exaggerate : 0..1, strength of the geometric exaggeration (``toon`` only; 0 = none).
    person_mask : (h, w) float person probability (the selfie segmenter's, as the detector
        gives it); ``toon`` with landmarks runs the segmenter itself when it is None (and treats
        the whole image as the person when the segmenter model is missing).

    Returns
    -------
    StyleResult with the image (same size as the input) and the landmarks that belong to it.
    """
    img = getattr(pixels, "pixels", pixels)
    img = np.asarray(img)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"stylize: expected (h, w, 3) uint8 RGB pixels, got {img.shape} {img.dtype}")
    s = parse_style(spec)
    lms = None if landmarks is None else np.asarray(landmarks, dtype=np.float64)
    if lms is not None and (lms.ndim != 2 or lms.shape[1] not in (2, 3) or lms.shape[0] < 468):
        raise ValueError(f"stylize: landmarks must be (478, 3) (or (468+, 2|3)), got {lms.shape}")
    if not (0.0 <= float(exaggerate) <= 1.0):
        raise ValueError(f"stylize: exaggerate must be in 0..1, got {exaggerate}")
    if s.kind == "none":
        return StyleResult(img.copy(), None if lms is None else lms.copy(), "none", ("style none: input used as is",))
    if s.kind == "onnx":
        out, notes = _stylize_onnx(img, s)
        if lms is not None:
            notes = notes + ("landmarks carried through unchanged (the model is assumed to keep the geometry)",)
        return StyleResult(out, None if lms is None else lms.copy(), f"onnx:{s.path}", notes)
    return _stylize_toon(img, lms, float(exaggerate), person_mask)


# =========================================================================== exaggeration warp


def _smoothstep(x, e0, e1):
    return smoothstep((x - e0) / (e1 - e0))


@dataclass(frozen=True)
class _RadialField:
    """d(x) = gain * w(rho(x)) * (x - centre); rho = elliptical distance in the field's frame,
    w = exp(-rho^2 / (2 sigma^2)) shifted to reach 0 at rho = 3 sigma."""

    centre: np.ndarray      # (2,)
    centre_z: float
    axes: np.ndarray        # (2, 2) rows: unit axes u, v
    radii: np.ndarray       # (2,) unit-rho semi-axes along u, v (px)
    gain: float
    sigma: float

    def weight(self, p):
        q = (p - self.centre) @ self.axes.T / self.radii
        r2 = np.einsum("...i,...i->...", q, q) / (2.0 * self.sigma ** 2)
        cut = np.exp(-4.5)
        return np.maximum(np.exp(-np.minimum(r2, 50.0)) - cut, 0.0) / (1.0 - cut)

    def __call__(self, p):
        return (self.gain * self.weight(p))[..., None] * (p - self.centre)


@dataclass(frozen=True)
class _ChinField:
    """Pulls the lower face towards ``centre``: d(x) = -gain * s(t) * (x - centre), where t is the
    position along the face's downward axis (0 at the centre, 1 at the chin)."""

    centre: np.ndarray
    down: np.ndarray
    length: float
    gain: float

    def weight(self, p):
        t = (p - self.centre) @ self.down / self.length
        return _smoothstep(t, 0.25, 1.0)

    def __call__(self, p):
        return (-self.gain * self.weight(p))[..., None] * (p - self.centre)


@dataclass(frozen=True)
class FaceWarp:
    """The exaggeration as a forward displacement field ``x -> x + D(x)`` on image pixels.

    ``D`` is the sum of the fields times an attenuation that is 1 inside the face oval's fitted
    ellipse (normalised radius <= ``inner``) and 0 beyond ``outer``, so the background is fixed.
    """

    fields: tuple
    ellipse_centre: np.ndarray
    ellipse_axes: np.ndarray      # (2, 2) rows: unit axes
    ellipse_radii: np.ndarray     # (2,) semi-axes, px
    inner: float = 1.05
    outer: float = 1.4

    def attenuation(self, p):
        q = (p - self.ellipse_centre) @ self.ellipse_axes.T / self.ellipse_radii
        r = np.sqrt(np.einsum("...i,...i->...", q, q))
        return 1.0 - _smoothstep(r, self.inner, self.outer)

    def displacement(self, p: np.ndarray) -> np.ndarray:
        """(..., 2) float: D at the points ``p`` (..., 2), pixels."""
        p = np.asarray(p, dtype=np.float64)
        d = np.zeros_like(p)
        for f in self.fields:
            d += f(p)
        return d * self.attenuation(p)[..., None]

    def forward(self, landmarks: np.ndarray) -> np.ndarray:
        """Landmarks (n, 2|3) moved by the warp.  z follows the eye and nose scalings (depth
        about each feature's centre scales as its width does); the chin pull leaves z alone."""
        lm = np.asarray(landmarks, dtype=np.float64)
        out = lm.copy()
        xy = lm[:, :2]
        att = self.attenuation(xy)
        out[:, :2] = xy + self.displacement(xy)
        if lm.shape[1] > 2:
            dz = np.zeros(len(lm))
            for f in self.fields:
                if isinstance(f, _RadialField):
                    dz += f.gain * f.weight(xy) * (lm[:, 2] - f.centre_z)
            out[:, 2] = lm[:, 2] + att * dz
        return out

    def inverse(self, y: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Points x with x + D(x) = y (fixed-point iteration; D is a contraction here)."""
        y = np.asarray(y, dtype=np.float64)
        x = y.copy()
        for _ in range(iterations):
            x_new = y - self.displacement(x)
            if np.max(np.abs(x_new - x)) < 1e-3:
                x = x_new
                break
            x = x_new
        return x

    def backward_maps(self, size: tuple[int, int], step: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y) float32 (h, w) for cv2.remap: the source pixel of each output pixel.

        The inverse is solved on a grid of cell centres every ``step`` pixels (inside the
        attenuation ring's bounding box only) and upsampled bilinearly."""
        w, h = size
        nx, ny = -(-w // step), -(-h // step)
        gx = (np.arange(nx) + 0.5) * step - 0.5
        gy = (np.arange(ny) + 0.5) * step - 0.5
        disp = np.zeros((ny, nx, 2), np.float32)
        # bounding box of the ring where D can be non-zero (rotated ellipse, radius outer)
        ext = np.sqrt(((self.ellipse_axes * self.ellipse_radii[:, None]) ** 2).sum(0)) * self.outer + 2 * step
        x0, x1 = self.ellipse_centre[0] - ext[0], self.ellipse_centre[0] + ext[0]
        y0, y1 = self.ellipse_centre[1] - ext[1], self.ellipse_centre[1] + ext[1]
        ix = np.nonzero((gx >= x0) & (gx <= x1))[0]
        iy = np.nonzero((gy >= y0) & (gy <= y1))[0]
        if len(ix) and len(iy):
            yy, xx = np.meshgrid(gy[iy], gx[ix], indexing="ij")
            tgt = np.stack([xx, yy], -1)
            src = self.inverse(tgt)
            disp[iy[0]:iy[-1] + 1, ix[0]:ix[-1] + 1] = (src - tgt).astype(np.float32)
        up = cv2.resize(disp, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)[:h, :w]
        base_x = np.arange(w, dtype=np.float32)[None, :]
        base_y = np.arange(h, dtype=np.float32)[:, None]
        return up[..., 0] + base_x, up[..., 1] + base_y

    def apply(self, image: np.ndarray, step: int = 8) -> np.ndarray:
        """The warped image (same size), bilinear, borders replicated."""
        h, w = image.shape[:2]
        mx, my = self.backward_maps((w, h), step)
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u = b - a
    u = u / max(np.linalg.norm(u), 1e-9)
    return np.array([u, [-u[1], u[0]]])


def exaggeration_warp(landmarks: np.ndarray, exaggerate: float = 0.5) -> FaceWarp | None:
    """The landmark-driven cartoon exaggeration warp, or None when ``exaggerate`` is 0.

    Larger eyes (contours scaled about each eye centre by about ``1 + 0.35 * exaggerate``),
    a smaller nose, the chin and jaw pulled up towards the face centre.
    """
    e = float(exaggerate)
    if e <= 0.0:
        return None
    lm = np.asarray(landmarks, dtype=np.float64)
    xy = lm[:, :2]
    z = lm[:, 2] if lm.shape[1] > 2 else np.zeros(len(lm))
    fields = []
    sigma_eye = 1.5
    w1 = np.exp(-1.0 / (2 * sigma_eye ** 2))
    w1 = (w1 - np.exp(-4.5)) / (1 - np.exp(-4.5))
    for contour, outer, inner in ((mpt.RIGHT_EYE, mpt.RIGHT_EYE_OUTER, mpt.RIGHT_EYE_INNER),
                                  (mpt.LEFT_EYE, mpt.LEFT_EYE_OUTER, mpt.LEFT_EYE_INNER)):
        pts = xy[contour]
        c = pts.mean(0)
        axes = _frame(xy[outer], xy[inner])
        q = (pts - c) @ axes.T
        half_w = max(0.5 * np.linalg.norm(xy[inner] - xy[outer]), 1.0)
        half_h = max(np.abs(q[:, 1]).max(), 0.5)
        radii = np.array([1.1 * half_w, max(1.3 * half_h, 0.75 * half_w)])
        # the corners sit at rho ~ 0.9: scale there is 1 + gain * w(0.9) ~ 1 + EYE_GAIN * e
        fields.append(_RadialField(c, float(z[contour].mean()), axes, radii, EYE_GAIN * e / w1, sigma_eye))
    # nose: shrink about its centre
    npts = xy[_NOSE_PTS]
    nc = npts.mean(0)
    eye_mid = 0.5 * (xy[mpt.RIGHT_EYE].mean(0) + xy[mpt.LEFT_EYE].mean(0))
    down = xy[mpt.CHIN] - eye_mid
    face_len = max(np.linalg.norm(down), 1.0)
    down = down / face_len
    across = np.array([down[1], -down[0]])
    axes = np.array([across, down])
    half_nw = max(0.5 * abs((xy[_NOSE_WING[1]] - xy[_NOSE_WING[0]]) @ across), 1.0)
    half_nh = max(0.5 * abs((xy[mpt.NOSE_TIP] - xy[_NOSE_BRIDGE]) @ down), 1.0)
    fields.append(_RadialField(nc, float(z[_NOSE_PTS].mean()), axes, np.array([1.2 * half_nw, 1.1 * half_nh]),
                               -NOSE_GAIN * e, 1.0))
    # chin and jaw: pulled up/in towards the nose tip
    centre = xy[mpt.NOSE_TIP]
    length = max((xy[mpt.CHIN] - centre) @ down, 1.0)
    fields.append(_ChinField(centre, down, float(length), CHIN_GAIN * e))
    # attenuation ellipse around the face oval
    oval = xy[mpt.FACE_OVAL].astype(np.float32)
    (cx, cy), (da, db), ang = cv2.fitEllipse(oval)
    t = np.deg2rad(ang)
    eaxes = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    return FaceWarp(tuple(fields), np.array([cx, cy]), eaxes, np.array([max(da, 2.0) / 2, max(db, 2.0) / 2]))


# =========================================================================== cartoon look




def kmeans_centres(x: np.ndarray, k: int, iters: int = 12, seed: int = 0) -> np.ndarray:
    """k-means centres (k-means++ seeding, OpenCV's ``cv2.kmeans``; seeded, so the same pixels
    give the same palette) of (n, d) float32 points; returns (min(k, n), d) float32."""
    k = min(k, len(x))
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, iters, 0.05)
    _, _, centres = cv2.kmeans(np.ascontiguousarray(x, np.float32), k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    return centres


def _nearest(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    d = (x * x).sum(1)[:, None] - 2.0 * x @ c.T + (c * c).sum(1)[None, :]
    return np.argmin(d, 1)


_LAB_WEIGHT = np.array([1.0, 1.4, 1.4], np.float32)   # chroma counts more than lightness


def _rgb_grid_lab() -> np.ndarray:
    """(32768, 3) weighted Lab of the 32^3 RGB grid (cell centres), index r<<10 | g<<5 | b."""
    return _grid_lab_cached()


@lru_cache(maxsize=1)
def _grid_lab_cached() -> np.ndarray:
    v = (np.arange(32, dtype=np.float32) * 8 + 4) / 255.0
    r, g, b = np.meshgrid(v, v, v, indexing="ij")
    rgb = np.stack([r, g, b], -1).reshape(1, -1, 3)
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).reshape(-1, 3)
    return lab * _LAB_WEIGHT


def _palette(smooth: np.ndarray, face: np.ndarray | None, k: int) -> np.ndarray:
    """(k, 3) uint8 RGB palette from k-means in weighted CIELAB; face pixels are oversampled."""
    h, w = smooth.shape[:2]
    stride = max(1, int(np.sqrt(h * w / 5000)))
    sub = smooth[::stride, ::stride].reshape(-1, 3)
    samples = [sub]
    if face is not None:
        fm = face[::max(1, stride // 2), ::max(1, stride // 2)] > 0.5
        fs = smooth[::max(1, stride // 2), ::max(1, stride // 2)][fm]
        if len(fs):
            samples.append(fs[:: max(1, len(fs) // 5000)])
    s = np.concatenate(samples).astype(np.float32)[None] / 255.0
    lab = cv2.cvtColor(s, cv2.COLOR_RGB2LAB)[0] * _LAB_WEIGHT
    c = kmeans_centres(lab, k)
    c_lab = c / _LAB_WEIGHT
    # a touch more colour and contrast, as cartoons have
    c_lab[:, 1:] *= 1.12
    c_lab[:, 0] = np.clip(50.0 + (c_lab[:, 0] - 50.0) * 1.06, 0, 100)
    rgb = cv2.cvtColor(c_lab[None].astype(np.float32), cv2.COLOR_LAB2RGB)[0]
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8), c


def _apply_palette(img: np.ndarray, centres_wlab: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Map every pixel to its nearest palette colour through a 32^3 RGB lookup table."""
    grid = _rgb_grid_lab()
    lut = palette[_nearest(grid, centres_wlab)]                     # (32768, 3)
    idx = (img[..., 0].astype(np.uint16) >> 3) << 10
    idx |= (img[..., 1].astype(np.uint16) >> 3) << 5
    idx |= img[..., 2].astype(np.uint16) >> 3
    return np.take(lut, idx, axis=0)


def _outline_strength(gray: np.ndarray, skin: np.ndarray | None, scale_px: float) -> np.ndarray:
    """(h, w) float32 in [0, 1]: ink coverage from a difference of Gaussians of lightness."""
    g = gray.astype(np.float32)
    s1 = max(0.8, scale_px)
    d = cv2.GaussianBlur(g, (0, 0), s1) - cv2.GaussianBlur(g, (0, 0), 1.6 * s1)
    # dark side of edges only: d < 0 where a pixel is darker than its surroundings
    thr = np.full(g.shape, 3.2, np.float32)
    if skin is not None:
        thr += 7.0 * skin                       # only strong edges on skin (no speckle)
    ink = np.clip((-d - thr) / 3.0, 0.0, 1.0)
    # remove specks: keep connected components of some size
    binary = (ink > 0.25).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n > 1:
        min_area = max(6, int(0.6 * (scale_px * 6) ** 2 / 4))
        keep = np.zeros(n, np.float32)
        keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
        ink *= keep[lab]
    return ink




def _stylize_toon(img: np.ndarray, lms: np.ndarray | None, exaggerate: float,
                  person: np.ndarray | None = None) -> StyleResult:
    timings: dict[str, float] = {}
    notes: list[str] = []
    t0 = time.perf_counter()
    h, w = img.shape[:2]
    if lms is None:
        notes.append("no landmarks: exaggeration warp and feature drawing skipped (posterized look)")
        return StyleResult(_palette_look(img, timings), None, "toon", tuple(notes), timings)
    if person is None:
        try:
            person = detect_person_mask(img)
        except ToonfaceError:
            notes.append("no person mask (selfie segmenter unavailable): the whole image is taken as the person")
    elif person.shape[:2] != (h, w):
        raise ValueError(f"stylize: person_mask must be {(h, w)}, got {person.shape}")
    warp = exaggeration_warp(lms, exaggerate)
    warped, out_lms, out_person = img, lms.copy(), person
    if warp is not None:
        mx, my = warp.backward_maps((w, h))
        warped = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out_lms = warp.forward(lms)
        if person is not None:
            out_person = cv2.remap(np.asarray(person, np.float32), mx, my, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
    timings["warp"] = time.perf_counter() - t0
    result, regions = cartoon(warped, out_lms, out_person, timings)
    return StyleResult(result, out_lms, "toon", tuple(notes), timings,
                       None if out_person is None else np.asarray(out_person, np.float32), regions)


def _palette_look(img: np.ndarray, timings: dict) -> np.ndarray:
    """The look without landmarks: bilateral smoothing, a k-means palette, difference-of-Gaussian
    outlines (no regions can be told without the face)."""
    h, w = img.shape[:2]
    t0 = time.perf_counter()
    scale = min(1.0, 512.0 / max(h, w))
    sw, sh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    small = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA) if scale < 1 else img.copy()
    sm = cv2.bilateralFilter(small, 7, 40, 4)
    sm = cv2.bilateralFilter(sm, 7, 32, 4)
    sm = cv2.bilateralFilter(sm, 9, 26, 6)
    timings["smooth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    palette, centres = _palette(sm, None, 12)
    flat = cv2.medianBlur(_apply_palette(sm, centres, palette), 5)
    timings["palette"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ink = _outline_strength(cv2.cvtColor(sm, cv2.COLOR_RGB2GRAY), None, 1.0)
    if scale < 1:
        flat = cv2.resize(flat, (w, h), interpolation=cv2.INTER_LINEAR)
        ink = cv2.resize(ink, (w, h), interpolation=cv2.INTER_LINEAR)
        ink = np.clip((ink - 0.2) * 1.6, 0, 1)
    line = cv2.convertScaleAbs(flat, alpha=0.22, beta=8.0)
    a = (0.92 * ink).astype(np.float32)
    timings["outline"] = time.perf_counter() - t0
    return cv2.blendLinear(flat, line, 1.0 - a, a)


# =========================================================================== ONNX models


def _import_onnxruntime():
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ModelFileError("style onnx:...: onnxruntime is not installed (pip install onnxruntime)") from exc
    return ort


@lru_cache(maxsize=2)
def _session(path: str, mtime: float):
    ort = _import_onnxruntime()
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelFileError(f"{path}: onnxruntime could not load it as an ONNX model ({exc})") from exc


def _stylize_onnx(img: np.ndarray, s: StyleSpec) -> tuple[np.ndarray, tuple[str, ...]]:
    path = os.path.abspath(os.path.expanduser(s.path))
    if not os.path.isfile(path):
        raise ModelFileError(f"{s.path}: ONNX model file not found")
    try:
        mtime = os.path.getmtime(path)
    except OSError as exc:
        raise ModelFileError(f"{s.path}: cannot read the ONNX model ({exc})") from exc
    sess = _session(path, mtime)
    inputs = sess.get_inputs()
    if len(inputs) != 1:
        raise ModelFileError(f"{s.path}: expected a model with one image input, it has {len(inputs)}")
    inp = inputs[0]
    shape = list(inp.shape)
    if len(shape) != 4:
        raise ModelFileError(f"{s.path}: expected a 4-D image input ({s.layout.upper()}), got shape {shape}")
    hdim, wdim = (shape[2], shape[3]) if s.layout == "nchw" else (shape[1], shape[2])
    notes = []
    if s.size is not None:
        mw, mh = s.size
    elif isinstance(hdim, int) and isinstance(wdim, int) and hdim > 0 and wdim > 0:
        mw, mh = wdim, hdim
    else:
        mw = mh = 512
    notes.append(f"onnx model {os.path.basename(path)} run at {mw}x{mh}, {s.order}, range {s.value_range}, {s.layout}")
    h, w = img.shape[:2]
    x = cv2.resize(img, (mw, mh), interpolation=cv2.INTER_AREA if mw * mh < w * h else cv2.INTER_CUBIC)
    if s.order == "bgr":
        x = x[..., ::-1]
    lo, hi = _RANGES[s.value_range]
    x = x.astype(np.float32) * ((hi - lo) / 255.0) + lo
    x = x.transpose(2, 0, 1)[None] if s.layout == "nchw" else x[None]
    dtype = np.float16 if "float16" in str(inp.type) else np.float32
    try:
        y = sess.run(None, {inp.name: np.ascontiguousarray(x, dtype=dtype)})[0]
    except Exception as exc:
        raise ModelFileError(f"{s.path}: the model failed on a 1x{mh}x{mw}x3 image ({exc})") from exc
    y = np.asarray(y, dtype=np.float32)
    if y.ndim == 4:
        y = y[0]
    if y.ndim != 3:
        raise ModelFileError(f"{s.path}: expected an image output, got shape {list(np.shape(y))}")
    if s.layout == "nchw" and y.shape[0] in (1, 3) and y.shape[-1] not in (1, 3):
        y = y.transpose(1, 2, 0)
    elif s.layout == "nhwc" and y.shape[-1] not in (1, 3) and y.shape[0] in (1, 3):
        y = y.transpose(1, 2, 0)
    elif s.layout == "nchw" and y.shape[0] in (1, 3):
        y = y.transpose(1, 2, 0)
    if y.shape[-1] == 1:
        y = np.repeat(y, 3, axis=-1)
    if y.shape[-1] != 3:
        raise ModelFileError(f"{s.path}: expected a 3-channel image output, got shape {list(y.shape)}")
    y = (y - lo) * (255.0 / (hi - lo))
    y = np.clip(y + 0.5, 0, 255).astype(np.uint8)
    if s.order == "bgr":
        y = y[..., ::-1]
    if y.shape[:2] != (h, w):
        y = cv2.resize(np.ascontiguousarray(y), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(y), tuple(notes)

"""Landmark and photometric evaluation against hand-labelled 68-point annotations (``toonface eval``).

What is measured (see docs/EVALUATION.md for the full definitions):
* landmark error per region as in the paper's Table 1 (eyes 36-47, nose 27-35, brow 17-26,
  mouth 48-67, contour 0-16, total 0-67): the mean Euclidean distance in pixels of the
  *original* input image (the paper's unnormalised error) and the normalised mean error
  NME = that distance / |gt[36] - gt[45]| (outer-eye-corner distance);
* failures: images where no face is found, the pipeline raises, or the total NME > 10 %;
* photometric error: mean absolute difference, per channel on a 0-255 scale, between the
  unlit render of the textured avatar in the input's camera and the working image, over the
  render's face mask eroded by 2 px;
* stage timings of the full reconstruction and pose() throughput.

Variants (the paper's Tables 1-2):
``detector``      the raw MediaPipe detections mapped to iBUG-68 by the same weighted mixes
                  (data/ibug68_mediapipe.json) that define the template's 68 surface points,
                  evaluated on the detected 2D points, not on the mesh;
``coarse``        the coarse fit's mesh (paper 3.1);
``fine``          the final mesh, eye refinement on (paper 3.2, what ``make`` produces);
``fine-eyes``     the final mesh with eye refinement on (off by default);
``adjust-exp``    template-only alignment: pose + expression coefficients of the template's
                  expression basis (n/a when the template has none, as the builtin);
``adjust-id-exp`` the same with the identity basis too (n/a without one).

Annotation readers take one format each and return ``(68, 2) float`` ``x, y`` pixels with the
image's top-left pixel centre at (0, 0).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from toonface.apps.progress import Progress
from toonface.apps.validate import LIMIT_RANGE, MAX_SIDE_RANGE, check_input_dir, check_output, integer
from toonface.errors import InputNotFoundError, OutputError, ToonfaceError
from toonface.fit.coarse import fit_pose
from toonface.io.files import atomic_output_dir
from toonface.io.image import load_image
from toonface.landmarks.detect import detect_faces
from toonface.landmarks.ibug68 import detector_landmarks68  # the detector baseline lives with the pipeline
from toonface.pipeline import Options, Timer, fit_face, landmarks68_px, reconstruct
from toonface.render.gl import RenderUnavailable, image_view, render_avatar
from toonface.version import __version__

__all__ = [
    "REGIONS", "VARIANTS", "FAILURE_NME", "Sample",
    "read_pts", "read_txt", "read_npy", "read_ljson", "read_annotation", "scan_dataset",
    "point_errors", "region_errors_px", "eye_corner_distance", "region_nme", "is_failure",
    "ced_curve", "auc", "photometric_error", "face_region_mask", "detector_landmarks68",
    "fit_template_only", "synthetic_expressions", "evaluate_image", "run_eval", "summarise",
    "write_report", "add_eval_command",
]

# ----------------------------------------------------------------------------- definitions
REGIONS: dict[str, np.ndarray] = {
    "eyes": np.arange(36, 48),
    "nose": np.arange(27, 36),
    "brow": np.arange(17, 27),
    "mouth": np.arange(48, 68),
    "contour": np.arange(0, 17),
    "total": np.arange(0, 68),
}
VARIANTS = ("detector", "coarse", "fine", "fine-eyes", "adjust-exp", "adjust-id-exp")
VARIANT_TITLES = {
    "detector": "raw detector (MediaPipe -> 68)",
    "coarse": "coarse (3.1)",
    "fine": "fine (the default pipeline: eye refinement off)",
    "fine-eyes": "fine with eye refinement on (paper 3.2.1)",
    "adjust-exp": "Adjust Exp (template only)",
    "adjust-id-exp": "Adjust Id+Exp (template only)",
}
FAILURE_NME = 0.10
FAILURE_DEFINITION = ("an image fails for a variant when no face is found, the pipeline raises, "
                      f"or its total NME exceeds {FAILURE_NME:.0%}")
IMAGE_EXTENSIONS = {".jpg", ".jpeg", ".png", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}
ANNOTATION_EXTENSIONS = (".pts", ".ljson", ".npy", ".txt")
CED_MAX = 0.15
TIMING_STAGES = ("load", "stylize", "detect", "template", "coarse", "fine", "texture", "rig", "export")
TARGETS = {"caricature": {"total": 0.05, "eyes": 0.03}, "real": {"total": 0.03}}


# ----------------------------------------------------------------------------- readers
def _as68(points: np.ndarray, path) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"{path}: expected rows of x y, got shape {pts.shape}")
    pts = pts[:, :2]
    if pts.shape[0] != 68:
        raise ValueError(f"{path}: expected 68 points, found {pts.shape[0]}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: non-finite coordinates")
    return pts


def read_pts(path, one_based: bool = True) -> np.ndarray:
    """iBUG/300-W ``.pts``: optional ``version: / n_points: / {`` header and ``}`` footer, then
    ``x y`` lines.  300-W coordinates are 1-based (Matlab; the eos and menpo readers subtract 1),
    so ``one_based=True`` subtracts 1 to give 0-based pixel centres.  Headerless files (the
    HELEN re-upload) are the same values without the header."""
    text = Path(path).read_text(errors="replace")
    if "{" in text:
        text = text.split("{", 1)[1].split("}", 1)[0]
    rows = []
    for line in text.splitlines():
        parts = line.replace(",", " ").split()
        if len(parts) >= 2:
            try:
                rows.append((float(parts[0]), float(parts[1])))
            except ValueError:
                continue  # header lines such as "version: 1" when there is no brace
    pts = _as68(np.array(rows).reshape(-1, 2), path)
    return pts - 1.0 if one_based else pts


def read_txt(path) -> np.ndarray:
    """Plain text, one ``x y`` per line (caricature_wu2018), 0-based pixels as stored."""
    rows = []
    for line in Path(path).read_text(errors="replace").splitlines():
        parts = line.replace(",", " ").split()
        if len(parts) >= 2:
            rows.append((float(parts[0]), float(parts[1])))
    return _as68(np.array(rows).reshape(-1, 2), path)


def read_npy(path) -> np.ndarray:
    """NumPy ``(68, 2)`` ``x y`` (caricatureface_cai2021 ``landmarks_gt/X.jpg.npy``)."""
    return _as68(np.load(path, allow_pickle=False), path)


def read_ljson(path, group: str | None = None) -> np.ndarray:
    """menpo ``.ljson``: points are stored as **(y, x)**; this returns (x, y).

    Version 2 files keep them under ``groups[name].landmarks.points`` (the 68-point group is
    chosen: ``group`` if given, else the first with 68 points, preferring "LJSON"/"iBUG");
    version 1 files under ``landmarks.points``.  ``null`` (missing) points raise."""
    data = json.loads(Path(path).read_text())
    candidates = []
    if isinstance(data.get("groups"), dict):
        groups = data["groups"]
        names = [group] if group else sorted(groups, key=lambda n: (n.upper() not in ("LJSON", "IBUG", "IBUG_68"), n))
        for name in names:
            lm = groups.get(name, {}).get("landmarks", {})
            candidates.append(lm.get("points") if isinstance(lm, dict) else None)
    elif isinstance(data.get("landmarks"), dict):
        candidates.append(data["landmarks"].get("points"))
    for pts in candidates:
        if pts is not None and len(pts) == 68:
            if any(p is None or None in p for p in pts):
                raise ValueError(f"{path}: missing points")
            if any(len(p) != 2 for p in pts):
                raise ValueError(f"{path}: points are not 2D (a 3D landmark file?)")
            yx = np.asarray(pts, dtype=np.float64)
            return _as68(yx[:, [1, 0]], path)
    raise ValueError(f"{path}: no 68-point landmark group")


def read_annotation(path) -> np.ndarray:
    """Dispatch on the suffix: .pts, .txt, .npy, .ljson."""
    p = Path(path)
    suffix = p.suffix.lower()
    readers = {".pts": read_pts, ".txt": read_txt, ".npy": read_npy, ".ljson": read_ljson}
    if suffix not in readers:
        raise ValueError(f"{path}: unknown annotation format (expected {', '.join(readers)})")
    return readers[suffix](p)


# ----------------------------------------------------------------------------- scanner
@dataclass(frozen=True)
class Sample:
    """One image and its annotation.  ``dataset`` is the folder it is reported under."""

    image: Path
    annotation: Path
    dataset: str

    @property
    def name(self) -> str:
        return f"{self.dataset}/{self.image.name}"


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", str(p))]


def _find_annotation(img: Path) -> Path | None:
    folder = img.parent
    candidates = [folder / (img.stem + ext) for ext in ANNOTATION_EXTENSIONS]
    candidates += [folder / (img.name + ".npy")]
    for side in ("landmarks_gt", "landmarks", "annotations"):
        candidates += [folder.parent / side / (img.name + ".npy"), folder.parent / side / (img.stem + ".npy")]
        candidates += [folder.parent / side / (img.stem + ext) for ext in (".pts", ".ljson", ".txt")]
    for c in candidates:
        if c.is_file():
            try:
                read_annotation(c)
            except (ValueError, OSError):
                continue
            return c
    return None


def scan_dataset(root, limit: int | None = None) -> tuple[list[Sample], list[str]]:
    """Images under ``root`` (recursive) paired with a 68-point annotation.

    Pairing: ``stem.{pts,ljson,npy,txt}`` beside the image, ``name.ext.npy`` beside it, or the
    same names in a sibling ``landmarks_gt/`` (``landmarks/``, ``annotations/``) folder.  The
    dataset label is the first folder below ``root`` (``root``'s own name when everything is in
    one folder).  ``limit`` keeps the first N images (natural sort) of each dataset.
    Returns (samples, notes about unpaired images)."""
    root = Path(root)
    if not root.is_dir():
        raise InputNotFoundError(f"{root}: not a directory")
    images = sorted((p for p in root.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
                     and not any(part.startswith(".") for part in p.relative_to(root).parts)), key=_natural_key)
    pairs, unpaired = [], []
    for img in images:
        ann = _find_annotation(img)
        if ann is None:
            unpaired.append(img)
            continue
        rel = img.relative_to(root).parts
        pairs.append((img, ann, rel[0] if len(rel) > 1 else root.name))
    if pairs and len({d for _, _, d in pairs}) == 1:
        pairs = [(i, a, root.resolve().name) for i, a, _ in pairs]
    samples, counts = [], {}
    for img, ann, ds in pairs:
        counts[ds] = counts.get(ds, 0) + 1
        if limit is None or counts[ds] <= limit:
            samples.append(Sample(img, ann, ds))
    notes = []
    if unpaired:
        by_folder: dict[str, int] = {}
        for p in unpaired:
            key = str(p.parent.relative_to(root)) if p.parent != root else "."
            by_folder[key] = by_folder.get(key, 0) + 1
        notes.append("images without a 68-point annotation (skipped): "
                     + ", ".join(f"{k} ({v})" for k, v in sorted(by_folder.items())))
    return samples, notes


# ----------------------------------------------------------------------------- metrics
def point_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(68,) Euclidean distance of each predicted point to its annotation."""
    return np.linalg.norm(np.asarray(pred, float)[:, :2] - np.asarray(gt, float)[:, :2], axis=1)


def region_errors_px(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Mean point error per region, in the units of the inputs (pixels)."""
    e = point_errors(pred, gt)
    return {r: float(e[idx].mean()) for r, idx in REGIONS.items()}


def eye_corner_distance(gt: np.ndarray) -> float:
    """|gt[36] - gt[45]|: the outer-eye-corner (inter-ocular) distance of the annotation."""
    return float(np.linalg.norm(np.asarray(gt, float)[36] - np.asarray(gt, float)[45]))


def region_nme(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Per-region mean point error divided by :func:`eye_corner_distance` (a fraction)."""
    d = eye_corner_distance(gt)
    if d <= 0:
        raise ValueError("annotation has coincident outer eye corners")
    return {r: v / d for r, v in region_errors_px(pred, gt).items()}


def is_failure(nme_total: float | None) -> bool:
    """No result (None / NaN) or total NME above :data:`FAILURE_NME`."""
    return nme_total is None or not math.isfinite(nme_total) or nme_total > FAILURE_NME


def ced_curve(nmes: Sequence[float | None], thresholds: np.ndarray) -> np.ndarray:
    """Fraction of images with NME <= each threshold; images without a result count as misses."""
    vals = np.array([np.inf if v is None else v for v in nmes], dtype=float)
    if len(vals) == 0:
        return np.zeros(len(thresholds))
    return (vals[None, :] <= np.asarray(thresholds, float)[:, None]).mean(axis=1)


def auc(nmes: Sequence[float | None], limit: float = FAILURE_NME, steps: int = 1001) -> float:
    """Area under the CED curve on [0, limit], divided by limit (1 = every image perfect)."""
    t = np.linspace(0.0, limit, steps)
    y = ced_curve(nmes, t)
    return float(np.sum((y[1:] + y[:-1]) * 0.5 * np.diff(t)) / limit)


def face_region_mask(render_mask: np.ndarray, erode_px: int = 2) -> np.ndarray:
    """The render's coverage mask eroded by ``erode_px`` pixels (square structuring element of
    side 2*erode_px+1, i.e. Chebyshev distance), so edge pixels mixing face and background drop out."""
    import cv2

    m = np.asarray(render_mask).astype(np.uint8)
    if erode_px <= 0:
        return m.astype(bool)
    k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
    return cv2.erode(m, k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def photometric_error(rendered: np.ndarray, image: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """(mean absolute difference per channel on 0-255, pixel count) over ``mask``.
    Returns (nan, 0) for an empty mask."""
    m = np.asarray(mask, bool)
    n = int(m.sum())
    if n == 0:
        return float("nan"), 0
    diff = np.abs(rendered[m].astype(np.float64) - image[m].astype(np.float64))
    return float(diff.mean()), n


# ----------------------------------------------------------------------------- template-only variants
def fit_template_only(model, obs, use_identity: bool, iterations: int = 4, identity_ridge: float = 1e-3) -> np.ndarray:
    """Paper Table 1 "Adjust Exp" / "Adjust Id+Exp": only the template's own bases move.

    Alternates the similarity pose (coarse.fit_pose) with a bounded linear least-squares solve
    of the expression weights (in [0, 1]) and, with ``use_identity``, identity coefficients
    (ridge-regularised, unbounded) so the projected landmark vertices meet the detections.
    Returns (n, 3) model-frame vertices.  Raises ValueError when the template lacks the basis."""
    from scipy.optimize import lsq_linear

    exp = np.stack(list(model.expressions.values())) if model.expressions else np.zeros((0,) + model.vertices.shape)
    ident = model.identity_basis if (use_identity and model.identity_basis is not None) else np.zeros((0,) + model.vertices.shape)
    if len(exp) == 0:
        raise ValueError(f"template {model.name!r} has no expression basis")
    if use_identity and len(ident) == 0:
        raise ValueError(f"template {model.name!r} has no identity basis")
    basis = np.concatenate([exp, ident])  # (k, n, 3)
    lmv = model.landmark_vertices
    has = np.flatnonzero(lmv >= 0)
    target = obs.landmarks[has, :2]
    lo = np.r_[np.zeros(len(exp)), np.full(len(ident), -np.inf)]
    hi = np.r_[np.ones(len(exp)), np.full(len(ident), np.inf)]
    coef = np.zeros(len(basis))
    verts = model.vertices
    for _ in range(iterations):
        pose = fit_pose(model, obs, verts)
        # image x = s*(R v + t/s)_x ; image y = -(s R v + t)_y  (scaled orthographic, y down)
        sr = pose.scale * pose.rotation[:2]  # (2, 3)
        flip = np.array([1.0, -1.0])
        base = (model.vertices[lmv[has]] @ sr.T + pose.translation[:2]) * flip  # (m, 2)
        cols = np.einsum("kmd,ed->kme", basis[:, lmv[has]], sr) * flip  # (k, m, 2)
        a = cols.reshape(len(basis), -1).T
        b = (target - base).reshape(-1)
        if len(ident):
            scale = np.sqrt(identity_ridge) * np.linalg.norm(a, axis=0).max()
            reg = np.zeros((len(ident), len(basis)))
            reg[:, len(exp):] = np.eye(len(ident)) * scale
            a = np.vstack([a, reg])
            b = np.r_[b, np.zeros(len(ident))]
        coef = lsq_linear(a, b, bounds=(lo, hi)).x
        verts = model.vertices + np.tensordot(coef, basis, axes=1)
    return verts


def synthetic_expressions(n_vertices: int, k: int = 52, seed: int = 0, scale: float = 0.002) -> dict[str, np.ndarray]:
    """A stand-in ``k``-shape basis (random smooth-free displacements, metres) for timing
    pose() when a face is not rigged yet.  Values are meaningless; only the cost is."""
    rng = np.random.default_rng(seed)
    return {f"synthetic_{i:02d}": rng.normal(0, scale, (n_vertices, 3)) for i in range(k)}


def pose_throughput(avatar, seconds: float = 0.3, max_calls: int = 2000) -> tuple[float, bool]:
    """(poses per second of ``avatar.pose`` with random weights, rig_is_synthetic)."""
    synthetic = not avatar.expressions
    av = replace(avatar, expressions=synthetic_expressions(len(avatar.vertices))) if synthetic else avatar
    k = len(av.expressions)
    rng = np.random.default_rng(1)
    ws = rng.random((64, k))
    av.pose(ws[0])
    n, t0 = 0, time.perf_counter()
    while n < max_calls and (time.perf_counter() - t0) < seconds:
        av.pose(ws[n % 64])
        n += 1
    return n / (time.perf_counter() - t0), synthetic


# ----------------------------------------------------------------------------- one image
def _choose_face(image, gt_working: np.ndarray, model_path: str | None) -> int | None:
    """Index of the detected face whose landmark box overlaps the annotation's box most."""

    faces = detect_faces(image, model_path)
    if not faces:
        return None
    if len(faces) == 1:
        return 0
    g0, g1 = gt_working.min(0), gt_working.max(0)
    best, best_iou = 0, -1.0
    for f in faces:
        x0, y0, x1, y1 = f.bbox
        ix = max(0.0, min(x1, g1[0]) - max(x0, g0[0]))
        iy = max(0.0, min(y1, g1[1]) - max(y0, g0[1]))
        inter = ix * iy
        union = (x1 - x0) * (y1 - y0) + float(np.prod(g1 - g0)) - inter
        iou = inter / union if union > 0 else 0.0
        if iou > best_iou:
            best, best_iou = f.face_index, iou
    return best


def _metrics(pred, gt) -> dict:
    return {"px": region_errors_px(pred, gt), "nme": region_nme(pred, gt), "points68": np.round(pred, 2).tolist()}


def evaluate_image(sample: Sample, variants: Sequence[str] = VARIANTS, template: str = "builtin",
                   max_side: int = 2048, photometric: bool = True, export: bool = True) -> dict:
    """Run the pipeline on one annotated image and measure every requested variant.

    One ``fit_face`` with eye refinement off (gives detector, coarse and the template-only
    variants), one with it on (fine-eyes), and one full ``reconstruct`` with the default options
    (gives fine, the photometric error and the stage timings).  Landmark errors are in original-image pixels."""

    rec: dict = {"image": str(sample.image), "annotation": str(sample.annotation), "dataset": sample.dataset,
                 "variants": {}, "errors": {}, "warnings": [], "timings_s": {}}
    gt = read_annotation(sample.annotation)
    rec["eye_corner_distance_px"] = eye_corner_distance(gt)
    t0 = time.perf_counter()
    try:
        image = load_image(sample.image, max_side=max_side)
    except ToonfaceError as exc:
        rec["errors"]["load"] = str(exc)
        return rec
    rec["timings_s"]["load"] = time.perf_counter() - t0
    rec["image_size"] = list(image.original_size)
    rec["working_size"] = list(image.size)
    inv = 1.0 / image.scale
    try:
        face_index = _choose_face(image, gt * image.scale, None)
    except ToonfaceError as exc:
        rec["errors"]["detect"] = str(exc)
        return rec
    if face_index is None:
        rec["errors"]["detect"] = "no face found"
        return rec
    rec["face_index"] = face_index
    want = set(variants)

    def record(name, fn):
        try:
            rec["variants"][name] = _metrics(fn(), gt)
        except (ToonfaceError, ValueError, np.linalg.LinAlgError) as exc:
            rec["errors"][name] = f"{type(exc).__name__}: {exc}"

    needs_noeye = want & {"detector", "coarse", "adjust-exp", "adjust-id-exp"}
    if needs_noeye:
        try:
            fit = fit_face(image, Options(face_index=face_index, template=template, style="none", eye_refine=False, max_side=max_side))
        except ToonfaceError as exc:
            for v in needs_noeye:
                rec["errors"][v] = f"{type(exc).__name__}: {exc}"
            fit = None
        if fit is not None:
            model, obs = fit.model, fit.observation
            if "detector" in want:
                record("detector", lambda: detector_landmarks68(obs.landmarks) * inv)
            if "coarse" in want:
                record("coarse", lambda: landmarks68_px(model, fit.coarse.vertices, fit.coarse.pose) * inv)
            for v, use_id in (("adjust-exp", False), ("adjust-id-exp", True)):
                if v not in want:
                    continue
                if not model.expressions or (use_id and model.identity_basis is None):
                    rec["variants"][v] = None  # n/a: the template lacks the basis
                    continue

                def _tpl(use_id=use_id):
                    verts = fit_template_only(model, obs, use_id)
                    return landmarks68_px(model, verts, fit_pose(model, obs, verts)) * inv

                record(v, _tpl)
    if "fine-eyes" in want:
        try:
            fit_e = fit_face(image, Options(face_index=face_index, template=template, style="none", eye_refine=True,
                                            max_side=max_side))
            record("fine-eyes", lambda: landmarks68_px(fit_e.model, fit_e.fine.vertices, fit_e.coarse.pose) * inv)
        except ToonfaceError as exc:
            rec["errors"]["fine-eyes"] = f"{type(exc).__name__}: {exc}"
    if "fine" in want or photometric:
        timer = Timer()
        try:
            # keep_expression: the photometric error compares the fitted (expressive) geometry
            # with the photo; the neutralised rest pose would not line up with it
            avatar = reconstruct(image, Options(face_index=face_index, template=template, style="none", eye_refine=False,
                                                keep_expression=True,
                                                max_side=max_side), timer)
        except ToonfaceError as exc:
            rec["errors"]["fine"] = f"{type(exc).__name__}: {exc}"
            avatar = None
        if avatar is not None:
            rec["warnings"] = list(avatar.report.get("warnings", []))
            if "fine" in want:
                record("fine", lambda: np.asarray(avatar.landmarks68))
            tim = timer.timings
            for st in ("stylize", "detect", "template", "coarse", "fine", "texture"):
                if st in tim:
                    rec["timings_s"][st] = tim[st]
            if "rig" in tim or "eyes" in tim:
                rec["timings_s"]["rig"] = tim.get("rig", 0.0) + tim.get("eyes", 0.0)
            if export:
                with tempfile.TemporaryDirectory(prefix="toonface-eval-export-") as tmp:
                    t0 = time.perf_counter()
                    try:
                        avatar.save(Path(tmp) / "avatar", preview=False)
                        rec["timings_s"]["export"] = time.perf_counter() - t0
                    except ToonfaceError as exc:
                        rec["errors"]["export"] = str(exc)
            rate, synthetic = pose_throughput(avatar)
            rec["pose_per_s"] = rate
            rec["pose_basis"] = "synthetic 52-shape basis (avatar not rigged)" if synthetic else f"{len(avatar.expressions)} shapes"
            if photometric:
                _photometric(rec, avatar, image)
    return rec


def _photometric(rec: dict, avatar, image) -> None:
    try:
        t0 = time.perf_counter()
        rgb, mask = render_avatar(avatar, image_view(avatar.camera, image.size), image.size, shading="unlit", samples=1)
        region = face_region_mask(mask, 2)
        mae, n = photometric_error(rgb, image.pixels, region)
        rec["photometric"] = {"mae_0_255": mae, "pixels": n, "render_s": time.perf_counter() - t0}
    except RenderUnavailable as exc:
        rec["errors"]["photometric"] = str(exc)


# ----------------------------------------------------------------------------- aggregation
def _stats(values: list[float]) -> dict:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return {"mean": None, "median": None, "n": 0}
    return {"mean": float(np.mean(vals)), "median": float(statistics.median(vals)), "n": len(vals)}


def _group_of(dataset: str) -> str | None:
    """caricature / cartoon sets vs real photographs, by folder name (None: neither)."""
    low = dataset.lower()
    if any(k in low for k in ("caricature", "cartoon", "toon")):
        return "caricature"
    if low.startswith("real"):
        return "real"
    return None


def summarise(records: list[dict], variants: Sequence[str]) -> dict:
    """Aggregates per dataset folder and per group (folder-name prefix: caricature / real):
    mean and median of every region's NME and px error per variant, failures, AUC@10 %,
    photometric error and stage timings."""
    sets: dict[str, list[dict]] = {}
    for r in records:
        sets.setdefault(r["dataset"], []).append(r)
    groups: dict[str, list[dict]] = {}
    for r in records:
        g = _group_of(r["dataset"])
        if g is not None:
            groups.setdefault(g + " (all)", []).append(r)
    if len(groups) > 1 or len(sets) > 1:
        groups["all"] = list(records)
    out = {}
    for label, recs in list(sets.items()) + [(k, v) for k, v in groups.items() if k not in sets]:
        out[label] = _summarise_set(recs, variants)
        out[label]["kind"] = "dataset" if label in sets else "group"
    return out


def _summarise_set(recs: list[dict], variants: Sequence[str]) -> dict:
    s: dict = {"images": len(recs), "variants": {}}
    for v in variants:
        vals = [r["variants"].get(v) for r in recs]
        if all(x is None for x in vals) and any(v in r["variants"] for r in recs):
            s["variants"][v] = None  # n/a
            continue
        totals = [x["nme"]["total"] if x else None for x in vals]
        s["variants"][v] = {
            "nme": {reg: _stats([x["nme"][reg] for x in vals if x]) for reg in REGIONS},
            "px": {reg: _stats([x["px"][reg] for x in vals if x]) for reg in REGIONS},
            "failures": int(sum(is_failure(t) for t in totals)),
            "no_result": int(sum(t is None for t in totals)),
            "auc_10": auc(totals),
        }
    s["photometric_mae_0_255"] = _stats([r.get("photometric", {}).get("mae_0_255") for r in recs])
    s["timings_s"] = {st: _stats([r["timings_s"].get(st) for r in recs]) for st in TIMING_STAGES}
    s["pose_per_s"] = _stats([r.get("pose_per_s") for r in recs])
    return s


# ----------------------------------------------------------------------------- report
def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.2f}"


def _num(x, fmt="{:.2f}") -> str:
    return "n/a" if x is None else fmt.format(x)


def _markdown(report: dict) -> str:
    variants = report["variants"]
    summ = report["summary"]
    regs = list(REGIONS)
    lines = [
        "# toonface eval", "",
        f"- data: `{report['data_dir']}`; {report['images']} annotated images; template `{report['template']}`; "
        f"toonface {report['toonface_version']}; {report['elapsed_s']:.0f} s on {report['machine']}",
        "- NME = mean point-to-point distance / outer-eye-corner distance |p36 - p45| of the annotation, in %;",
        "  px = the same mean distance in pixels of the original input image (the paper's unnormalised error).",
        f"- Failures: {FAILURE_DEFINITION}. Means/medians are over the images that have a result.",
        "- Photometric: mean |render - input| per channel, 0-255 scale, over the unlit render's face mask eroded by 2 px,",
        "  at the working image size (inputs longer than max_side are downscaled first).",
        "- Regions (paper Table 1): eyes 36-47, nose 27-35, brow 17-26, mouth 48-67, contour 0-16, total 0-67.",
        "- `adjust-exp` / `adjust-id-exp` are n/a when the template has no expression / identity basis.",
        "",
    ]
    for note in report.get("notes", []):
        lines.append(f"- note: {note}")
    lines.append("")
    lines += _targets_section(summ)
    for label, s in summ.items():
        lines += [f"## {label} ({s['images']} images{', aggregate' if s['kind'] == 'group' else ''})", "",
                  "Mean NME % per region (`median total` = median of the per-image total NME):", "",
                  "| variant | " + " | ".join(regs) + " | median total | failures | AUC@10% |",
                  "|---|" + "---:|" * (len(regs) + 3)]
        for v in variants:
            d = s["variants"].get(v)
            if d is None:
                lines.append(f"| {v} | " + " | ".join("n/a" for _ in regs) + " | n/a | n/a | n/a |")
                continue
            lines.append(f"| {v} | " + " | ".join(_pct(d["nme"][r]["mean"]) for r in regs)
                         + f" | {_pct(d['nme']['total']['median'])} | {d['failures']}/{s['images']} | {d['auc_10']:.3f} |")
        lines += ["", "Mean error in original-image pixels:", "",
                  "| variant | " + " | ".join(regs) + " |", "|---|" + "---:|" * len(regs)]
        for v in variants:
            d = s["variants"].get(v)
            lines.append(f"| {v} | " + " | ".join("n/a" if d is None else _num(d["px"][r]["mean"]) for r in regs) + " |")
        ph = s["photometric_mae_0_255"]
        lines += ["", f"Photometric error (0-255): mean {_num(ph['mean'])}, median {_num(ph['median'])} over {ph['n']} images.", ""]
        if s["kind"] == "dataset":
            lines += [f"![NME per region]({report['plots'].get(label + ':bars', '')})",
                      f"![CED]({report['plots'].get(label + ':ced', '')})", ""]
    lines += _timings_section(report)
    lines += ["## Per image (total NME %, fine)", "", "| image | detector | coarse | fine | fine-eyes | photometric | note |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for r in report["per_image"]:
        cells = []
        for v in ("detector", "coarse", "fine", "fine-eyes"):
            d = r["variants"].get(v)
            cells.append(_pct(d["nme"]["total"]) if d else "n/a")
        ph = r.get("photometric", {}).get("mae_0_255")
        note = "; ".join(f"{k}: {e}" for k, e in r["errors"].items())[:120]
        lines.append(f"| {r['dataset']}/{Path(r['image']).name} | " + " | ".join(cells) + f" | {_num(ph)} | {note} |")
    lines.append("")
    return "\n".join(lines)


def _targets_section(summ: dict) -> list[str]:
    lines = ["## Where we stand (final mesh = `fine`)", "",
             "| set | total NME % | target | eyes % | target | worst region | status |", "|---|---:|---:|---:|---:|---|---|"]
    for label, s in summ.items():
        if s["kind"] != "group" or label == "all":
            continue
        grp = label.split(" ")[0]
        tgt = TARGETS.get(grp)
        d = s["variants"].get("fine")
        if d is None or tgt is None:
            continue
        tot, eyes = d["nme"]["total"]["mean"], d["nme"]["eyes"]["mean"]
        parts = {r: d["nme"][r]["mean"] for r in REGIONS if r != "total" and d["nme"][r]["mean"] is not None}
        worst = max(parts, key=parts.get) if parts else "n/a"
        ok = tot is not None and tot <= tgt["total"] and (eyes is not None and eyes <= tgt.get("eyes", 1.0))
        lines.append(f"| {label} | {_pct(tot)} | {100 * tgt['total']:.0f} | {_pct(eyes)} | "
                     f"{'%.0f' % (100 * tgt['eyes']) if 'eyes' in tgt else '-'} | {worst} ({_pct(parts.get(worst))}) | "
                     f"{'meets' if ok else 'misses'} |")
    lines.append("")
    return lines


def _timings_section(report: dict) -> list[str]:
    allrec = report["summary"].get("all") or next(iter(report["summary"].values()))
    lines = ["## Stage timings (seconds per image, full `reconstruct` with the default options, style none, "
             "expression kept)", "",
             "Median and mean over images; the first image also pays the one-off model/template loading.", "",
             "| stage | median | mean | n |", "|---|---:|---:|---:|"]
    for st in TIMING_STAGES:
        t = allrec["timings_s"][st]
        lines.append(f"| {st} | {_num(t['median'], '{:.3f}')} | {_num(t['mean'], '{:.3f}')} | {t['n']} |")
    p = allrec["pose_per_s"]
    bases = sorted({r.get("pose_basis") for r in report["per_image"] if r.get("pose_basis")})
    lines += ["", f"pose() throughput: median {_num(p['median'], '{:.0f}')} poses/s ({'; '.join(bases) or 'n/a'}). "
              "`stylize` is 0: the evaluation images are fitted as given (style none), so the hand labels "
              "stay valid; `rig` = deformation transfer of the 52 shapes + eyeballs; "
              "`export` = avatar.save without preview (glb + obj).", ""]
    return lines


def _plots(report: dict, folder: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = {}
    variants = [v for v in report["variants"]]
    regs = list(REGIONS)
    for label, s in report["summary"].items():
        if s["kind"] != "dataset":
            continue
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", label)
        have = [v for v in variants if s["variants"].get(v)]
        fig, ax = plt.subplots(figsize=(8, 4))
        width = 0.8 / max(1, len(have))
        for i, v in enumerate(have):
            vals = [100 * (s["variants"][v]["nme"][r]["mean"] or 0) for r in regs]
            ax.bar(np.arange(len(regs)) + (i - (len(have) - 1) / 2) * width, vals, width, label=v)
        ax.set_xticks(np.arange(len(regs)), regs)
        ax.set_ylabel("mean NME (%)")
        ax.set_title(f"{label}: NME per region ({s['images']} images)")
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        name = f"bars_{safe}.png"
        fig.savefig(folder / name, dpi=100)
        plt.close(fig)
        plots[label + ":bars"] = name
        fig, ax = plt.subplots(figsize=(6, 4))
        t = np.linspace(0, CED_MAX, 301)
        recs = [r for r in report["per_image"] if r["dataset"] == label]
        for v in have:
            totals = [(r["variants"].get(v) or {}).get("nme", {}).get("total") for r in recs]
            ax.plot(100 * t, ced_curve(totals, t), label=f"{v} (AUC@10% {auc(totals):.2f})")
        ax.axvline(100 * FAILURE_NME, color="grey", ls=":", lw=1)
        ax.set_xlabel("NME (%)")
        ax.set_ylabel("fraction of images")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{label}: cumulative error distribution")
        ax.legend(fontsize=8, loc="lower right")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        name = f"ced_{safe}.png"
        fig.savefig(folder / name, dpi=100)
        plt.close(fig)
        plots[label + ":ced"] = name
    return plots


def _machine() -> str:
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def run_eval(data_dir, variants: Sequence[str] = VARIANTS, template: str = "builtin", limit: int | None = None,
             max_side: int = 2048, progress=None) -> dict:
    """Evaluate every annotated image under ``data_dir``; returns the report dict (see write_report)."""

    variants = [v for v in VARIANTS if v in set(variants)]
    samples, notes = scan_dataset(data_dir, limit)
    t0 = time.perf_counter()
    records = []
    for i, s in enumerate(samples):
        rec = evaluate_image(s, variants, template, max_side)
        records.append(rec)
        if progress:
            fine = (rec["variants"].get("fine") or {}).get("nme", {}).get("total")
            det = (rec["variants"].get("detector") or {}).get("nme", {}).get("total")
            progress(f"[{i + 1}/{len(samples)}] {s.name}: detector {_pct(det)} %  fine {_pct(fine)} %"
                     + (f"  ({'; '.join(rec['errors'])} failed)" if rec["errors"] else ""))
    return {
        "toonface_version": __version__, "data_dir": str(data_dir), "template": template,
        "variants": variants, "variant_titles": {v: VARIANT_TITLES[v] for v in variants},
        "regions": {k: [int(v[0]), int(v[-1])] for k, v in REGIONS.items()},
        "definitions": {
            "px": "mean Euclidean distance between predicted and annotated points, pixels of the original input image",
            "nme": "px / |gt[36] - gt[45]| (outer-eye-corner distance), as a fraction",
            "failure": FAILURE_DEFINITION,
            "photometric": "mean absolute difference per channel, 0-255, unlit render (image_view, samples=1) vs the "
                           "working image, over the render mask eroded by 2 px",
            "detector": "MediaPipe 478 detections mixed into 68 points by data/ibug68_mediapipe.json",
            "pts_convention": ".pts coordinates are 1-based and shifted by -1; .txt/.npy/.ljson are used as stored",
            "limit": "at most N images per dataset folder" if limit else "all images",
        },
        "machine": _machine(), "images": len(records), "elapsed_s": time.perf_counter() - t0,
        "notes": notes, "per_image": records, "summary": summarise(records, variants),
    }


def write_report(report: dict, outdir, force: bool = False) -> Path:
    """Write report.json, report.md and the PNG plots into ``outdir`` atomically (temp + rename)."""

    outdir = Path(outdir)
    _refuse_foreign(outdir, force)
    with atomic_output_dir(outdir) as tmp:
        report["plots"] = _plots(report, tmp)
        (tmp / "report.md").write_text(_markdown(report))
        (tmp / "report.json").write_text(json.dumps(report, indent=1, default=_json_default))
    return outdir


def _refuse_foreign(outdir: Path, force: bool) -> None:
    if outdir.exists() and not outdir.is_dir():
        raise OutputError(f"{outdir}: exists and is not a directory")
    if outdir.is_dir() and any(outdir.iterdir()) and not (outdir / "report.json").exists() and not force:
        raise OutputError(f"{outdir}: exists, is not empty and holds no earlier report (use --force to replace it)")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


# ----------------------------------------------------------------------------- CLI
EPILOG_EVAL = """\
examples:
  toonface eval ../shared/evaldata -o evalreport/              # every annotated set below the folder
  toonface eval ../shared/evaldata/caricature_wu2018 -o r/ --limit 6 --variant detector --variant fine

input: images (jpg, png, ppm, ...) found recursively, each paired with a 68-point iBUG annotation:
  NAME.pts (300-W, with or without the version/n_points/{ } header; 1-based, shifted by -1),
  NAME.txt (68 lines "x y"), NAME.ljson (menpo, points stored as y x), NAME.npy or NAME.jpg.npy
  ((68, 2) x y), beside the image or in a sibling landmarks_gt/ folder.

outputs (in REPORT_DIR, written atomically):
  report.json   per image, per variant, per region: px error and NME; aggregates per dataset folder
  report.md     Table-1-style tables per dataset (NME %, px), failures, photometric error, timings
  bars_*.png    NME per region per dataset;  ced_*.png  cumulative error distribution per variant

failure = no face found, pipeline error, or total NME > 10 %.
"""


def cmd_eval(args: argparse.Namespace) -> int:
    variants = args.variant or list(VARIANTS)
    check_input_dir(args.data_dir, "data folder")
    check_output(args.output, "dir")
    _refuse_foreign(Path(args.output), args.force)
    shown = Progress.for_command(args.quiet, args.progress)
    report = run_eval(args.data_dir, variants, args.template, args.limit, args.max_side,
                      shown.note if shown.enabled else None)
    if not report["images"]:
        raise InputNotFoundError(f"{args.data_dir}: no images with a 68-point annotation found")
    write_report(report, args.output, args.force)
    if not args.quiet:
        for label, s in report["summary"].items():
            cells = []
            for v in report["variants"]:
                d = s["variants"].get(v)
                cells.append(f"{v} {_pct(d['nme']['total']['mean']) if d else 'n/a'}")
            print(f"{label:<26} n={s['images']:<3} NME%: " + ", ".join(cells))
        print(f"wrote {args.output}/ (report.json, report.md, {len(report['plots'])} plots)")
    return 0


def add_eval_command(subparsers) -> None:
    """Register ``toonface eval`` on an argparse subparsers object."""
    e = subparsers.add_parser("eval", help="landmark / photometric accuracy on annotated images -> report",
                              description="Measure landmark error (per region, px and NME), failures, photometric "
                                          "error and stage timings on folders of 68-point annotated images.",
                              epilog=EPILOG_EVAL, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("data_dir", metavar="DIR", help="folder searched recursively for image + annotation pairs")
    e.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="report folder (replaced atomically)")
    e.add_argument("--template", default="builtin", help="face template (default: builtin)")
    e.add_argument("--variant", action="append", choices=VARIANTS, metavar="NAME",
                   help="variant to measure, repeatable (default: all of " + ", ".join(VARIANTS) + ")")
    e.add_argument("--limit", type=integer(*LIMIT_RANGE), metavar="N",
                   help="at most N images per dataset folder (natural sort order)")
    e.add_argument("--max-side", type=integer(*MAX_SIDE_RANGE, "PX"), default=2048, metavar="PX",
                   help=f"working-image longest side, {MAX_SIDE_RANGE[0]}..{MAX_SIDE_RANGE[1]} (default 2048)")
    e.add_argument("-f", "--force", action="store_true", help="replace REPORT_DIR even if it holds other files")
    e.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    e.add_argument("--progress", action="store_true", help="per-image progress even when stderr is not a terminal")
    e.set_defaults(func=cmd_eval)

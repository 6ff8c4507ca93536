"""Face detection: MediaPipe FaceLandmarker (Tasks API), offline, from a packaged model file.

Gives, per face, 478 landmarks (468 mesh points + 10 iris points) in pixels with relative
depth, the 52 ARKit-named blendshape scores and the 4x4 facial transformation matrix.
"""
from __future__ import annotations

import atexit
import os
import threading
from contextlib import contextmanager
from functools import lru_cache

import numpy as np

from toonface.errors import ModelFileError, NoFaceError
from toonface.geom.mesh import mirror_map
from toonface.io.assets import FACE_LANDMARKER, SELFIE_SEGMENTER, ModelFile, load_model
from toonface.landmarks.canonical_mesh import read_canonical_mesh
from toonface.types import FaceObservation, LoadedImage

MIN_FACE_PX = 40          # narrower faces are refused
SMALL_FACE_PX = 120       # narrower faces get a warning
MAX_FACES = 8

gl_lock = threading.Lock()


def quiet_native_logs() -> None:
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


@contextmanager
def native_stderr_silenced():
    """MediaPipe's C++ side logs start-up chatter straight to file descriptor 2; hide it while
    a graph is created and first run (Python exceptions still carry their messages).
    ``TOONFACE_NATIVE_LOGS=1`` shows it."""
    if os.environ.get("TOONFACE_NATIVE_LOGS") == "1":
        yield
        return
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_open_tasks: list = []


@atexit.register
def _close_tasks() -> None:
    """Close MediaPipe tasks before interpreter teardown (their __del__ fails late in shutdown)."""
    while _open_tasks:
        task = _open_tasks.pop()
        try:
            task.close()
        except Exception:
            pass


@lru_cache(maxsize=4)
def _landmarker(model: ModelFile):
    quiet_native_logs()
    from mediapipe.tasks.python import BaseOptions, vision

    opts = vision.FaceLandmarkerOptions(
        base_options=BaseOptions(model_asset_buffer=model.data),
        output_face_blendshapes=True,
        output_facial_transformation_matrixes=True,
        num_faces=MAX_FACES,
        min_face_detection_confidence=0.4,
        min_face_presence_confidence=0.4,
    )
    try:
        with native_stderr_silenced():
            task = vision.FaceLandmarker.create_from_options(opts)
            task.detect(mp_image(np.zeros((64, 64, 3), np.uint8)))  # first run logs too
    except Exception as exc:  # mediapipe raises RuntimeError/ValueError on a bad model
        raise ModelFileError(f"{model.path}: MediaPipe could not load it as a face landmarker ({exc})") from exc
    _open_tasks.append(task)
    return task


@lru_cache(maxsize=4)
def _segmenter(model: ModelFile):
    quiet_native_logs()
    from mediapipe.tasks.python import BaseOptions, vision

    opts = vision.ImageSegmenterOptions(
        base_options=BaseOptions(model_asset_buffer=model.data),
        output_confidence_masks=True,
        output_category_mask=False,
    )
    try:
        with native_stderr_silenced():
            task = vision.ImageSegmenter.create_from_options(opts)
            task.segment(mp_image(np.zeros((64, 64, 3), np.uint8)))
    except Exception as exc:
        raise ModelFileError(f"{model.path}: MediaPipe could not load it as an image segmenter ({exc})") from exc
    _open_tasks.append(task)
    return task


def mp_image(pixels: np.ndarray):
    import mediapipe as mp

    return mp.Image(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(pixels))


def person_mask(pixels: np.ndarray, model_path: str | None = None) -> np.ndarray:
    """(h, w) float32 in [0, 1]: probability that a pixel shows the person (selfie segmenter)."""
    seg = _segmenter(load_model(SELFIE_SEGMENTER, model_path))
    with gl_lock:
        result = seg.segment(mp_image(pixels))
    # a copy: the view is MediaPipe's buffer, which its next segmentation overwrites
    mask = np.array(result.confidence_masks[0].numpy_view(), dtype=np.float32, copy=True)
    return mask.reshape(pixels.shape[:2])


def _raw_detect(model: ModelFile, pixels: np.ndarray) -> list[tuple[np.ndarray, dict, np.ndarray]]:
    """MediaPipe's faces on ``pixels``: [(landmarks (478, 3) px, scores, 4x4 matrix)]."""
    h, w = pixels.shape[:2]
    with gl_lock:
        result = _landmarker(model).detect(mp_image(pixels))
    faces = []
    for k, lms in enumerate(result.face_landmarks):
        pts = np.array([[p.x * w, p.y * h, p.z * w] for p in lms], dtype=np.float64)
        scores = {c.category_name: float(c.score) for c in result.face_blendshapes[k]} if result.face_blendshapes else {}
        mat = np.asarray(result.facial_transformation_matrixes[k], dtype=np.float64) if result.facial_transformation_matrixes else np.eye(4)
        faces.append((pts, scores, mat))
    return faces


@lru_cache(maxsize=1)
def mirror_landmark_index() -> np.ndarray:
    """(478,) the landmark that each MediaPipe landmark becomes in a mirrored image (from the
    symmetry of the canonical mesh; the two irises swap)."""

    v, _, _ = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    mesh = mirror_map(v)
    # right iris 468 (centre), 469-472 (ring: right, top, left, bottom) <-> left iris 473, 474-477
    iris = {468: 473, 469: 476, 470: 475, 471: 474, 472: 477}
    iris.update({b: a for a, b in list(iris.items())})
    return np.concatenate([mesh, [iris[i] for i in range(468, 478)]]).astype(np.int64)


def _mirror_name(name: str) -> str:
    if name.endswith("Left"):
        return name[:-4] + "Right"
    if name.endswith("Right"):
        return name[:-5] + "Left"
    return {"mouthLeft": "mouthRight", "mouthRight": "mouthLeft", "jawLeft": "jawRight", "jawRight": "jawLeft"}.get(name, name)


def _average_with_mirror(faces, mirrored, width: int):
    """Average each face with its counterpart found in the mirrored image (landmarks mapped
    back and re-indexed, scores with Left/Right swapped); faces without one are kept as they are."""
    if not mirrored:
        return faces
    index = mirror_landmark_index()
    back = []
    for pts, scores, _ in mirrored:
        p = pts[index].copy()
        p[:, 0] = width - p[:, 0]
        back.append((p, {_mirror_name(k): v for k, v in scores.items()}))
    out = []
    for pts, scores, mat in faces:
        centre = pts[:, :2].mean(axis=0)
        size = float(np.ptp(pts[:, 0]))
        p2, s2 = min(back, key=lambda b: np.linalg.norm(b[0][:, :2].mean(axis=0) - centre))
        if np.linalg.norm(p2[:, :2].mean(axis=0) - centre) > 0.2 * size:
            out.append((pts, scores, mat))
            continue
        out.append(((pts + p2) / 2, {k: (v + s2.get(k, v)) / 2 for k, v in scores.items()}, mat))
    return out


def detect_faces(image: LoadedImage, model_path: str | None = None, mirror_average: bool = True) -> list[FaceObservation]:
    """All faces MediaPipe finds, largest (by landmark bounding-box area) first.

    mirror_average : also run on the mirrored image and average each face with its mirrored
        counterpart (test-time augmentation; measured on ../shared/evaldata: caricatures
        10.52 -> 10.17 % NME, HELEN 4.32 -> 4.28 %, for one more 20-30 ms inference)."""
    model = load_model(FACE_LANDMARKER, model_path)
    w, h = image.size
    faces = _raw_detect(model, image.pixels)
    if mirror_average and faces:
        faces = _average_with_mirror(faces, _raw_detect(model, np.ascontiguousarray(image.pixels[:, ::-1])), w)
    faces.sort(key=lambda f: -np.prod(np.ptp(f[0][:, :2], axis=0)))
    return [FaceObservation(p, s, m, (w, h), face_index=i, num_faces=len(faces)) for i, (p, s, m) in enumerate(faces)]


def detect_face(image: LoadedImage, *, face_index: int = 0, model_path: str | None = None,
                segmenter_path: str | None = None, with_mask: bool = True,
                mirror_average: bool = True) -> tuple[FaceObservation, list[str]]:
    """The chosen face (0 = largest) plus warnings; raises NoFaceError naming the image."""
    faces = detect_faces(image, model_path, mirror_average)
    if not faces:
        raise NoFaceError(f"{image.source}: no face found (MediaPipe found none; a frontal or three-quarter "
                          "face at least ~100 px wide works best)")
    if face_index < 0 or face_index >= len(faces):
        raise NoFaceError(f"{image.source}: face index {face_index} requested but only {len(faces)} "
                          f"face(s) found (valid: 0..{len(faces) - 1})")
    obs = faces[face_index]
    warnings = []
    width = float(np.ptp(obs.landmarks[:, 0]))
    if width < MIN_FACE_PX:
        raise NoFaceError(f"{image.source}: the face is only {width:.0f} px wide; at least {MIN_FACE_PX} px "
                          "is needed (use a larger or closer crop)")
    if width < SMALL_FACE_PX:
        warnings.append(f"small face ({width:.0f} px wide): detail and texture will be coarse")
    if len(faces) > 1:
        warnings.append(f"{len(faces)} faces found; using face {face_index} (largest first; --face-index to choose)")
    if with_mask:
        mask = person_mask(image.pixels, segmenter_path)
        obs = FaceObservation(obs.landmarks, obs.blendshapes, obs.transform, obs.image_size,
                              obs.face_index, obs.num_faces, mask)
    return obs, warnings

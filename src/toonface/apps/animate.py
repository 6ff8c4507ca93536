"""Video- and file-driven animation of an avatar (paper 4.4).

    toonface animate avatar.glb --video talk.mp4 -o out.mp4 --side-by-side
    toonface animate avatar.glb --weights take.csv -o out.mp4

Per frame a *driver* gives the expression weights (ARKit names) and the head rotation:
* :class:`VideoDriver` runs MediaPipe's FaceLandmarker in VIDEO mode on every frame of a clip:
  its 52 blendshape scores become the weights and the rotation part of its facial
  transformation matrix the head pose, both smoothed with a :class:`OneEuroFilter`.
* :class:`WeightsPlayer` plays weights recorded in a CSV / JSON file (:func:`read_weights`;
  the format is in docs/ANIMATION.md).

:func:`animate` poses the avatar with each frame's weights (``render_avatar(..., weights=w)``),
turns the head about its bounding-box centre by the head rotation (a skinned avatar: its head
about the ``Head`` joint by its skin weights, :func:`head_turn`), renders it with a fixed
orthographic front camera and writes an MP4 (optionally the input frame beside it).

Head rotation
-------------
MediaPipe's canonical face frame has our model frame's axes (+y up, +z out of the face
towards the camera, +x the subject's left; centimetres instead of metres, which does not
matter for a rotation), and the transformation matrix maps it into a camera frame that looks
along -z, like our render camera.  So the rotation block ``R`` applies unchanged:
``view = front_view @ T(c) @ R @ T(-c)``.  It is carried as Euler angles in degrees,
``R = Ry(yaw) @ Rx(pitch) @ Rz(roll)`` (right-handed about the model axes: positive yaw turns
the face to the subject's left, positive pitch lowers the chin, positive roll tips the head
towards the subject's right shoulder), the columns ``headYaw``, ``headPitch``, ``headRoll``
of a weights file.
"""
from __future__ import annotations

import csv
import difflib
import io
import json
import math
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from toonface.apps.progress import Progress
from toonface.apps.validate import (
    BETA_RANGE,
    DAMAGED_FRAMES_MAX,
    FPS_RANGE,
    MAX_FRAMES_RANGE,
    MIN_CUTOFF_RANGE,
    SIZE_RANGE,
    check_input_file,
    check_model_file,
    check_output,
    integer,
    range_text,
    real,
)
from toonface.avatar_import import load_glb
from toonface.errors import (
    InputNotFoundError,
    InvalidImageError,
    InvalidWeightsError,
    ModelFileError,
    OutputError,
    exit_codes_text,
)
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.io.files import atomic_write_bytes, commit_file, discard_file, temporary_sibling
from toonface.landmarks.detect import mp_image, native_stderr_silenced, quiet_native_logs
from toonface.landmarks.topology import ARKIT_NAMES
from toonface.render.gl import orbit_view, render_avatar, render_meshes

__all__ = [
    "HEAD_CHANNELS",
    "OneEuroFilter",
    "DrivenFrame",
    "VideoDriver",
    "WeightsPlayer",
    "read_weights",
    "write_weights",
    "euler_to_matrix",
    "matrix_to_euler",
    "animate",
    "add_animate_command",
]

HEAD_CHANNELS = ("headYaw", "headPitch", "headRoll")  # degrees, see the module docstring
TIME_COLUMNS = ("time", "frame")
IGNORED_NAMES = ("_neutral",)  # MediaPipe's extra score: accepted in weights files, not used
DEFAULT_FPS = 30.0
BACKGROUND = (232, 232, 232)
MAX_WEIGHTS_BYTES = 256 * 2**20  # a weights file larger than this is refused (about 2 h at 60 fps of 52 channels)
MAX_JSON_DEPTH = 16              # the format needs 3 levels: {"frames": [{name: weight}]}
MAX_FAILED_READS = 300           # consecutive failed video reads before the rest counts as lost
if os.environ.get("TOONFACE_NATIVE_LOGS") != "1":
    # ffmpeg's own lines about a damaged clip (OpenCV reads this once, before its first video):
    # the frames that fail to decode are counted and reported instead
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _check_fps(value, what: str) -> float:
    """A frame rate in :data:`FPS_RANGE` (ValueError naming ``what`` otherwise)."""
    try:
        fps = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ValueError(f"{what} {value!r} is out of range (allowed: {range_text(*FPS_RANGE, 'FPS')})")
    return fps


# --------------------------------------------------------------------------- smoothing
class OneEuroFilter:
    """One Euro filter (Casiez, Roussel, Vogel, CHI 2012), vectorised over channels.

    An exponential low-pass whose cutoff rises with the signal's speed: slow movements are
    smoothed strongly (no jitter), fast ones pass with little lag.

    min_cutoff : Hz, the cutoff at rest.  Lower = less jitter, more lag when moving slowly.
    beta : s (per unit of the signal), how fast the cutoff grows with speed:
        ``cutoff = min_cutoff + beta * |dx/dt|`` (dx/dt itself low-passed at d_cutoff).
        Higher = less lag on fast movements.
    d_cutoff : Hz, the cutoff of the speed estimate (1 Hz is the paper's recommendation).

    ``f(x, dt)`` filters one sample ``x`` (any shape, all channels at once) taken ``dt``
    seconds after the previous one (``1 / fps`` for video) and returns the filtered value
    (float64, same shape).  The first sample passes unchanged.
    """

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.05, d_cutoff: float = 1.0):
        if not (math.isfinite(min_cutoff) and math.isfinite(d_cutoff) and math.isfinite(beta)) \
                or min_cutoff <= 0 or d_cutoff <= 0 or beta < 0:
            raise ValueError(f"OneEuroFilter needs min_cutoff > 0, d_cutoff > 0, beta >= 0 "
                             f"(got {min_cutoff}, {d_cutoff}, {beta})")
        self.min_cutoff = float(min_cutoff)
        self.beta = float(beta)
        self.d_cutoff = float(d_cutoff)
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None

    @staticmethod
    def _alpha(cutoff, dt: float):
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x, dt: float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self._x is None:
            self._x = x.copy()
            self._dx = np.zeros_like(x)
            return self._x.copy()
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        dx = (x - self._x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self._dx = self._dx + a_d * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self._dx)
        a = self._alpha(cutoff, dt)
        self._x = self._x + a * (x - self._x)
        return self._x.copy()

    def filter_series(self, xs: np.ndarray, fps: float) -> np.ndarray:
        """Filter a whole (frames, ...) series sampled at ``fps`` (resets first)."""
        self.reset()
        xs = np.asarray(xs, dtype=np.float64)
        return np.stack([self(x, 1.0 / fps) for x in xs]) if len(xs) else xs.copy()


# --------------------------------------------------------------------------- head rotation
def euler_to_matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) ``Ry(yaw) @ Rx(pitch) @ Rz(roll)`` (degrees, right-handed about the model axes)."""
    return Rotation.from_euler("YXZ", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_matrix()


def matrix_to_euler(rotation: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) degrees of a rotation matrix (inverse of :func:`euler_to_matrix`;
    the matrix is first projected onto the nearest rotation)."""
    m = np.asarray(rotation, dtype=np.float64)[:3, :3]
    u, _, vt = np.linalg.svd(m)
    if np.linalg.det(u @ vt) < 0:
        u[:, -1] *= -1
    return Rotation.from_matrix(u @ vt).as_euler("YXZ", degrees=True)


# --------------------------------------------------------------------------- weights files
def _close(name: str) -> str:
    near = difflib.get_close_matches(name, list(ARKIT_NAMES) + list(HEAD_CHANNELS) + list(TIME_COLUMNS), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def _check_name(path: Path, name: str, where: str) -> None:
    if name not in ARKIT_NAMES and name not in HEAD_CHANNELS and name not in IGNORED_NAMES:
        raise InvalidWeightsError(f"{path}: {where}: {name!r} is not an ARKit blendshape name{_close(name)} "
                                  f"(columns are the 52 ARKit names, {', '.join(HEAD_CHANNELS)}, "
                                  "and optionally 'time' or 'frame')")


def _number(path: Path, text, where: str) -> float:
    if isinstance(text, bool):
        raise InvalidWeightsError(f"{path}: {where}: {text!r} is not a number")
    try:
        value = float(text)
    except (TypeError, ValueError, OverflowError):
        raise InvalidWeightsError(f"{path}: {where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InvalidWeightsError(f"{path}: {where}: {text!r} is not a finite number")
    return value


def _fps_from_times(path: Path, times: Sequence[float]) -> float | None:
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return None
    d = np.diff(t)
    if np.any(d <= 0):
        row = int(np.flatnonzero(d <= 0)[0]) + 1
        raise InvalidWeightsError(f"{path}: the 'time' column must increase (frame {row}: {t[row]} after "
                                  f"{t[row - 1]})")
    # the mean step (time stamps are rounded to microseconds, so the mean is the precise one)
    fps = float((len(t) - 1) / (t[-1] - t[0]))
    if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        raise InvalidWeightsError(f"{path}: the 'time' column gives {fps:g} frames per second "
                                  f"(allowed: {range_text(*FPS_RANGE, 'FPS')})")
    return round(fps, 3)


def _finish(path: Path, names: list[str], rows: np.ndarray, row_label: Callable[[int], str]) -> np.ndarray:
    """Clamp the ARKit columns to [0, 1] with one warning per column; drop ignored names."""
    for j, name in enumerate(names):
        if name in HEAD_CHANNELS:
            continue
        col = rows[:, j]
        bad = np.flatnonzero((col < 0.0) | (col > 1.0))
        if bad.size:
            warnings.warn(f"{path}: column {name!r}: {bad.size} value(s) outside [0, 1] clamped "
                          f"(first at {row_label(int(bad[0]))}: {col[bad[0]]:g})", UserWarning, stacklevel=3)
            rows[:, j] = np.clip(col, 0.0, 1.0)
    return rows


def read_weights(path: str | os.PathLike) -> tuple[list[str], np.ndarray, float | None]:
    """Recorded expression weights: ``(names, weights (frames, k) float64, fps or None)``.

    CSV (``.csv``, or any file not starting with ``[`` / ``{``): a header row of column
    names, then one row per frame.  Columns: any of the 52 ARKit names (missing names are 0),
    optionally ``headYaw`` / ``headPitch`` / ``headRoll`` in degrees, and optionally ``time``
    (seconds; fps = 1 / mean step, to 3 decimals) or ``frame`` (an index, only checked to increase).
    Lines starting with ``#`` and blank lines are skipped.

    JSON: a list of ``{name: weight}`` objects (one per frame), or
    ``{"fps": 30, "frames": [{name: weight}, ...]}``; an object may carry ``"time"``.
    Names missing from a frame are 0 for that frame.

    ``names`` are in the file's order (without time / frame and MediaPipe's ``_neutral``).
    ARKit weights outside [0, 1] are clamped, with a :class:`UserWarning` naming the column,
    the count and the first row.  Unknown names, non-numbers, ragged rows and an empty file
    raise :class:`~toonface.errors.InvalidWeightsError` naming the file, row and column.
    """
    path = check_input_file(path, "weights file")
    if path.stat().st_size > MAX_WEIGHTS_BYTES:
        raise InvalidWeightsError(f"{path}: {path.stat().st_size / 2**20:.0f} MiB is more than a weights file may "
                                  f"hold ({MAX_WEIGHTS_BYTES // 2**20} MiB)")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InvalidWeightsError(f"{path}: not a text (UTF-8) file") from None
    except OSError as exc:
        raise InputNotFoundError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    stripped = text.lstrip()
    if path.suffix.lower() == ".json" or stripped[:1] in ("[", "{"):
        return _read_json(path, text)
    try:
        return _read_csv(path, text)
    except csv.Error as exc:  # a NUL byte, a field over the csv module's size limit
        raise InvalidWeightsError(f"{path}: not a readable CSV file ({exc})") from None


def _read_csv(path: Path, text: str) -> tuple[list[str], np.ndarray, float | None]:
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InvalidWeightsError(f"{path}: empty (expected a header row of ARKit names, then one row per frame)")
    reader = csv.reader(io.StringIO("\n".join(line for _, line in lines)))
    table = list(reader)
    if not table or not table[0]:
        raise InvalidWeightsError(f"{path}: empty (expected a header row of ARKit names, then one row per frame)")
    header = [h.strip() for h in table[0]]
    header_line = lines[0][0]
    seen: set[str] = set()
    for col, name in enumerate(header):
        where = f"line {header_line} (header), column {col + 1}"
        if not name:
            raise InvalidWeightsError(f"{path}: {where}: empty column name")
        if name in seen:
            raise InvalidWeightsError(f"{path}: {where}: column {name!r} appears twice")
        seen.add(name)
        if name not in TIME_COLUMNS:
            _check_name(path, name, where)
    if "time" in seen and "frame" in seen:
        raise InvalidWeightsError(f"{path}: give either a 'time' or a 'frame' column, not both")
    if len(table) < 2:
        raise InvalidWeightsError(f"{path}: a header but no frames")
    values = np.empty((len(table) - 1, len(header)), dtype=np.float64)
    for r, row in enumerate(table[1:]):
        line = lines[r + 1][0]
        if len(row) != len(header):
            raise InvalidWeightsError(f"{path}: line {line}: {len(row)} values for {len(header)} columns")
        for c, cell in enumerate(row):
            values[r, c] = _number(path, cell.strip(), f"line {line}, column {header[c]!r}")
    fps = None
    if "time" in header:
        fps = _fps_from_times(path, values[:, header.index("time")])
    if "frame" in header:
        f = values[:, header.index("frame")]
        if np.any(np.diff(f) <= 0):
            r = int(np.flatnonzero(np.diff(f) <= 0)[0]) + 1
            raise InvalidWeightsError(f"{path}: line {lines[r + 1][0]}: the 'frame' column must increase")
    keep = [j for j, n in enumerate(header) if n not in TIME_COLUMNS and n not in IGNORED_NAMES]
    names = [header[j] for j in keep]
    rows = _finish(path, names, values[:, keep].copy(), lambda i: f"line {lines[i + 1][0]}")
    return names, rows, fps


def _json_depth(text: str) -> int:
    """How deeply the arrays and objects of a JSON text nest (brackets inside strings ignored)."""
    code = np.frombuffer(_JSON_STRING.sub('""', text).encode("utf-8", "surrogatepass"), np.uint8)
    at = np.flatnonzero((code == 0x5B) | (code == 0x7B) | (code == 0x5D) | (code == 0x7D))
    if not at.size:
        return 0
    steps = np.where((code[at] == 0x5B) | (code[at] == 0x7B), 1, -1)
    return int(np.cumsum(steps).max())


def _read_json(path: Path, text: str) -> tuple[list[str], np.ndarray, float | None]:
    depth = _json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise InvalidWeightsError(f"{path}: JSON nested {depth} levels deep (a weights file needs 3, "
                                  f"at most {MAX_JSON_DEPTH} are read)")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidWeightsError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        raise InvalidWeightsError(f"{path}: not valid JSON ({exc})") from None
    fps = None
    if isinstance(data, dict):
        if "frames" not in data:
            raise InvalidWeightsError(f"{path}: a JSON object needs a \"frames\" list (and optionally \"fps\")")
        if data.get("fps") is not None:
            fps = _number(path, data["fps"], "\"fps\"")
            if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
                raise InvalidWeightsError(f"{path}: \"fps\" {fps:g} is out of range "
                                          f"(allowed: {range_text(*FPS_RANGE, 'FPS')})")
        frames = data["frames"]
    else:
        frames = data
    if not isinstance(frames, list) or not frames:
        raise InvalidWeightsError(f"{path}: expected a non-empty list of frames ({{name: weight}} objects)")
    names: list[str] = []
    index: dict[str, int] = {}
    times = []
    parsed = []
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise InvalidWeightsError(f"{path}: frame {i}: expected an object {{name: weight}}, got "
                                      f"{type(frame).__name__}")
        row = {}
        for name, value in frame.items():
            where = f"frame {i}, {name!r}"
            if name == "time":
                times.append(_number(path, value, where))
                continue
            if name == "frame" or name in IGNORED_NAMES:
                continue
            _check_name(path, name, f"frame {i}")
            row[name] = _number(path, value, where)
            if name not in index:
                index[name] = len(names)
                names.append(name)
        parsed.append(row)
    if times and len(times) != len(frames):
        raise InvalidWeightsError(f"{path}: \"time\" is given for {len(times)} of {len(frames)} frames (all or none)")
    if times and fps is None:
        fps = _fps_from_times(path, times)
    values = np.zeros((len(frames), len(names)), dtype=np.float64)
    for i, row in enumerate(parsed):
        for name, v in row.items():
            values[i, index[name]] = v
    return names, _finish(path, names, values, lambda i: f"frame {i}"), fps


def write_weights(path: str | os.PathLike, names: Sequence[str], weights: np.ndarray, fps: float | None) -> Path:
    """Write weights (and head angles) as the CSV :func:`read_weights` reads, atomically.

    A ``time`` column (seconds, ``frame / fps``) comes first when ``fps`` is given.
    """

    w = np.asarray(weights, dtype=np.float64).reshape(len(weights), len(names))
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow((["time"] if fps else []) + list(names))
    for i, row in enumerate(w):
        cells = [f"{i / fps:.6f}"] if fps else []
        cells += [f"{v:.4f}" if n in HEAD_CHANNELS else f"{v:.6f}" for n, v in zip(names, row)]
        out.writerow(cells)
    return atomic_write_bytes(path, buf.getvalue().encode())


# --------------------------------------------------------------------------- drivers
@dataclass
class DrivenFrame:
    """One frame of animation.

    weights : (k,) float, in the driver's ``names`` order (the avatar's expression names).
    head : (3,) float, yaw / pitch / roll in degrees (see the module docstring).
    image : (h, w, 3) uint8 RGB input frame, or None (weights files).
    face_found : False when the detector saw no face (weights and head are held).
    timings : seconds spent on this frame per stage ("decode", "detect", "smooth").
    """

    weights: np.ndarray
    head: np.ndarray
    image: np.ndarray | None = None
    face_found: bool = True
    timings: dict = field(default_factory=dict)

    @property
    def rotation(self) -> np.ndarray:
        return euler_to_matrix(*self.head)


class VideoDriver:
    """Expression weights and head pose per frame of a video, from MediaPipe (VIDEO mode).

    path : the video (anything OpenCV's ffmpeg backend decodes).
    names : the weight channels to produce, e.g. ``avatar.expression_names`` (default the 52
        ARKit names); names MediaPipe does not score (``tongueOut``) stay 0.
    min_cutoff, beta, d_cutoff : the :class:`OneEuroFilter` settings for weights and head
        angles (degrees are scaled to radians for the filter so one ``beta`` suits both).
    head_pose : False keeps the head still (only expressions are driven).
    max_frames : stop after this many frames (None = all).
    model_path : another face_landmarker.task.

    Iterate it for :class:`DrivenFrame` objects; ``fps`` is the clip's frame rate and
    ``frame_count`` its (container-reported) length.  Frames where no face is found hold the
    last weights and head pose (neutral before the first face) and have ``face_found=False``.
    A separate landmarker instance is created per driver and closed at the end of iteration.
    """

    def __init__(self, path: str | os.PathLike, names: Sequence[str] | None = None, *, min_cutoff: float = 1.0,
                 beta: float = 0.05, d_cutoff: float = 1.0, head_pose: bool = True, max_frames: int | None = None,
                 model_path: str | None = None):
        import cv2

        self.path = check_input_file(path, "video file")
        self.names = list(names) if names is not None else list(ARKIT_NAMES)
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        OneEuroFilter(min_cutoff, beta, d_cutoff)  # validate now
        self.head_pose = head_pose
        self.max_frames = max_frames
        self.model_path = model_path

        with native_stderr_silenced():  # ffmpeg logs its complaints about a bad file on fd 2
            cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise InvalidImageError(f"{self.path}: not a video OpenCV can decode")
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self.fps = fps if math.isfinite(fps) and 0.5 <= fps <= 1000 else DEFAULT_FPS
            count = float(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
            count = int(count) if math.isfinite(count) and 0 < count < 1e9 else 0
            self.frame_count = min(count, max_frames) if max_frames is not None else count
            self.frames_damaged = 0  # frames that failed to decode, known after iterating
            self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        finally:
            cap.release()

    def __len__(self) -> int:
        return max(0, self.frame_count)

    def _landmarker(self):
        quiet_native_logs()
        from mediapipe.tasks.python import BaseOptions, vision

        model = load_model(FACE_LANDMARKER, self.model_path)
        opts = vision.FaceLandmarkerOptions(
            base_options=BaseOptions(model_asset_buffer=model.data),
            running_mode=vision.RunningMode.VIDEO,
            output_face_blendshapes=True,
            output_facial_transformation_matrixes=True,
            num_faces=1,
            min_face_detection_confidence=0.4,
            min_face_presence_confidence=0.4,
            min_tracking_confidence=0.4,
        )
        try:
            with native_stderr_silenced():
                task = vision.FaceLandmarker.create_from_options(opts)
        except Exception as exc:
            raise ModelFileError(f"{model.path}: MediaPipe could not load it as a face landmarker ({exc})") from exc
        return task, mp_image, native_stderr_silenced

    def __iter__(self) -> Iterator[DrivenFrame]:
        import cv2

        task, mp_image, silenced = self._landmarker()
        with silenced():  # ffmpeg's own complaints about a damaged file go to fd 2
            cap = cv2.VideoCapture(str(self.path))
        expected = len(self)
        self.frames_damaged = 0
        failed_in_a_row = 0
        index = {n: i for i, n in enumerate(self.names)}
        k = len(self.names)
        wf = OneEuroFilter(self.min_cutoff, self.beta, self.d_cutoff)
        hf = OneEuroFilter(self.min_cutoff, self.beta, self.d_cutoff)
        weights = np.zeros(k)
        head = np.zeros(3)
        dt_frame = 1.0 / self.fps
        since_last = 0
        last_ts = -1
        i = 0
        try:
            while self.max_frames is None or i < self.max_frames:
                t0 = time.perf_counter()
                with silenced():
                    ok, bgr = cap.read()
                if not ok:
                    # a frame that fails to decode: count it and read on, up to the clip's length
                    if i + self.frames_damaged < expected and failed_in_a_row < MAX_FAILED_READS:
                        self.frames_damaged += 1
                        failed_in_a_row += 1
                        continue
                    break
                failed_in_a_row = 0
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                t1 = time.perf_counter()
                ts = max(int(round(i * 1000.0 / self.fps)), last_ts + 1)  # strictly increasing ms
                last_ts = ts
                if i == 0:
                    with silenced():  # the first run logs start-up chatter on fd 2
                        result = task.detect_for_video(mp_image(rgb), ts)
                else:
                    result = task.detect_for_video(mp_image(rgb), ts)
                t2 = time.perf_counter()
                since_last += 1
                found = bool(result.face_landmarks)
                if found:
                    raw = np.zeros(k)
                    if result.face_blendshapes:
                        for c in result.face_blendshapes[0]:
                            j = index.get(c.category_name)
                            if j is not None:
                                raw[j] = c.score
                    raw_head = np.zeros(3)
                    if self.head_pose and result.facial_transformation_matrixes:
                        raw_head = matrix_to_euler(np.asarray(result.facial_transformation_matrixes[0]))
                    dt = since_last * dt_frame
                    weights = np.clip(wf(raw, dt), 0.0, 1.0)
                    head = np.degrees(hf(np.radians(raw_head), dt))
                    since_last = 0
                t3 = time.perf_counter()
                yield DrivenFrame(weights.copy(), head.copy(), rgb, found,
                                  {"decode": t1 - t0, "detect": t2 - t1, "smooth": t3 - t2})
                i += 1
            self.frames_damaged = max(self.frames_damaged, expected - i)  # a truncated clip ends early
        finally:
            cap.release()
            try:
                task.close()
            except Exception:
                pass


class WeightsPlayer:
    """Plays recorded weights (:func:`read_weights`) on an avatar's expression channels.

    names, weights : the file's columns and (frames, k) values; ``headYaw`` / ``headPitch`` /
        ``headRoll`` columns (degrees) turn the head, other names must be the avatar's.
    fps : frame rate of the output (the file's own fps, else ``DEFAULT_FPS``).
    avatar_names : the avatar's expression names, the order of the produced weights.
    smooth : optional (min_cutoff, beta) to One-Euro filter the recorded values too.
    """

    def __init__(self, names: Sequence[str], weights: np.ndarray, avatar_names: Sequence[str],
                 fps: float | None = None, *, smooth: tuple[float, float] | None = None,
                 max_frames: int | None = None, source: str = "<weights>"):
        self.fps = _check_fps(fps, "fps") if fps is not None else DEFAULT_FPS
        self.avatar_names = list(avatar_names)
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != len(names):
            raise ValueError(f"weights must be (frames, {len(names)}), got {w.shape}")
        if max_frames is not None:
            w = w[:max_frames]
        index = {n: i for i, n in enumerate(self.avatar_names)}
        self.weights = np.zeros((len(w), len(self.avatar_names)))
        self.head = np.zeros((len(w), 3))
        unknown = []
        for j, name in enumerate(names):
            if name in HEAD_CHANNELS:
                self.head[:, HEAD_CHANNELS.index(name)] = w[:, j]
            elif name in index:
                self.weights[:, index[name]] = np.clip(w[:, j], 0.0, 1.0)
            elif name not in IGNORED_NAMES:
                unknown.append(name)
        if unknown:
            warnings.warn(f"{source}: the avatar has no expression(s) {', '.join(unknown)}: ignored", UserWarning,
                          stacklevel=2)
        if smooth is not None:
            f = OneEuroFilter(*smooth)
            self.weights = np.clip(f.filter_series(self.weights, self.fps), 0.0, 1.0)
            self.head = np.degrees(f.filter_series(np.radians(self.head), self.fps))
        self.frame_count = len(self.weights)

    @classmethod
    def from_file(cls, path, avatar_names: Sequence[str], fps: float | None = None, **kwargs) -> "WeightsPlayer":
        names, w, file_fps = read_weights(path)
        return cls(names, w, avatar_names, fps or file_fps, source=str(path), **kwargs)

    def __len__(self) -> int:
        return self.frame_count

    def __iter__(self) -> Iterator[DrivenFrame]:
        for w, h in zip(self.weights, self.head):
            yield DrivenFrame(w.copy(), h.copy(), None, True, {})


# --------------------------------------------------------------------------- rendering
def head_view(vertices: np.ndarray, size: tuple[int, int], margin: float = 0.14) -> tuple[np.ndarray, np.ndarray]:
    """(front orthographic view, rotation centre): the head framed with room to turn."""

    v = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return orbit_view(v, 0.0, 0.0, size=size, margin=margin), centre


NECK_SHARE = 0.5        # a skinned avatar's neck joint takes this share of the head turn
FRAME_BELOW_NECK_M = 0.1  # a skinned avatar is framed from this far below its neck joint up
FRAME_HALF_WIDTH_M = 0.25  # ... and this far either side of its head joint (a full body's arms cut)


@dataclass(frozen=True)
class HeadTurn:
    """How :func:`animate` turns a skinned avatar's head (one with a ``Head`` joint):
    ``weight`` (n,) how much of the turn each mesh vertex takes (its skin weights on the head
    and the joints below it, plus :data:`NECK_SHARE` of its neck weights; the eyeballs take it
    all), about ``centre`` (3,) the head joint; ``framed`` the vertices the camera frames (the
    head, neck and shoulders: everything above ``FRAME_BELOW_NECK_M`` under the neck joint and
    within ``FRAME_HALF_WIDTH_M`` of the head joint sideways); ``hair_weight`` the same share for
    each hair vertex (1: hair skinned rigidly to the head)."""

    weight: np.ndarray
    centre: np.ndarray
    framed: np.ndarray
    hair_weight: np.ndarray | float = 1.0


def head_turn(avatar) -> HeadTurn | None:
    """The :class:`HeadTurn` of a skinned avatar, None for one without a skeleton or a ``Head``
    joint (turned rigidly about its bounding-box centre instead)."""
    sk, skin = avatar.skeleton, avatar.skin
    if sk is None or skin is None or "Head" not in sk.names:
        return None
    head = sk.names.index("Head")
    share = np.zeros(len(sk.names))
    share[head] = 1.0
    for j, parent in enumerate(sk.parents):     # parents come before children
        if parent >= 0 and share[parent] == 1.0:
            share[j] = 1.0
    neck = sk.names.index("Neck") if "Neck" in sk.names else -1
    if neck >= 0:
        share[neck] = NECK_SHARE
    weight = np.sum(share[skin.joints] * skin.weights, axis=1)
    v = np.asarray(avatar.vertices, dtype=np.float64)
    floor = sk.positions[neck if neck >= 0 else head, 1] - FRAME_BELOW_NECK_M
    eyes = [np.asarray(e.vertices) for e in avatar.eyeballs or ()]
    near = (v[:, 1] > floor) & (np.abs(v[:, 0] - sk.positions[head, 0]) < FRAME_HALF_WIDTH_M)
    hair = [np.asarray(avatar.hair.vertices)] if getattr(avatar, "hair", None) is not None else []
    framed = np.concatenate([v[near]] + eyes + hair)
    hair_skin = getattr(getattr(avatar, "hair", None), "skin", None)
    hair_weight = 1.0 if hair_skin is None else np.sum(share[hair_skin.joints] * hair_skin.weights, axis=1)
    return HeadTurn(weight, np.asarray(sk.positions[head], dtype=np.float64), framed, hair_weight)


def turned(vertices: np.ndarray, rotation: np.ndarray, centre: np.ndarray, weight: np.ndarray | float) -> np.ndarray:
    """``vertices`` moved ``weight`` of the way to their rotation by ``rotation`` about ``centre``."""
    v = np.asarray(vertices, dtype=np.float64)
    rot = (v - centre) @ np.asarray(rotation, dtype=np.float64).T + centre
    w = np.asarray(weight, dtype=np.float64)
    return v + (w[:, None] if w.ndim else w) * (rot - v)


def render_turned(avatar, turn: HeadTurn, view: np.ndarray, size: int, weights: np.ndarray,
                  rotation: np.ndarray, background, samples: int) -> np.ndarray:
    """One frame of a skinned avatar: posed by its morph targets, the head (and half the neck)
    turned about the head joint by ``rotation``, the eyeballs with it."""
    verts = turned(avatar.pose(weights), rotation, turn.centre, turn.weight)
    meshes = [(verts, avatar.faces, avatar.texture.uv, avatar.texture.image)]
    for eye, ev in zip(avatar.eyeballs or (), avatar.pose_eyes(weights)):
        meshes.append((turned(ev, rotation, turn.centre, 1.0), eye.faces, eye.uv, eye.texture))
    hair = getattr(avatar, "hair", None)
    if hair is not None:   # skinned to the head (long hair's ends partly to the neck and chest)
        meshes.append((turned(hair.vertices, rotation, turn.centre, turn.hair_weight), hair.faces, hair.uv,
                       hair.texture))
    rgb, _ = render_meshes(meshes, view, (size, size), background=background, shading="lambert", samples=samples)
    return rgb


def posed_view(front: np.ndarray, centre: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``front @ T(centre) @ R @ T(-centre)``: the head turned about its centre."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = centre - rotation @ centre
    return front @ m


def _side_panel(image: np.ndarray, height: int) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    new_w = max(2, int(round(w * height / h / 2.0)) * 2)  # even width: friendlier to codecs
    interp = cv2.INTER_AREA if height < h else cv2.INTER_LINEAR
    return cv2.resize(image, (new_w, height), interpolation=interp)


class _Writer:
    """cv2.VideoWriter into a temporary sibling .mp4, renamed into place on success."""

    def __init__(self, out_path: Path, fps: float, size: tuple[int, int]):
        import cv2

        self.out_path = out_path
        self.tmp = temporary_sibling(out_path, suffix=".tmp.mp4", create_parent=True)
        self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), size)
        if not self.writer.isOpened():
            self.abort()
            raise OutputError(f"{out_path}: OpenCV cannot open an MP4 (mp4v) writer there "
                              f"({size[0]}x{size[1]} at {fps:g} fps)")
        self.size = size

    def write(self, rgb: np.ndarray) -> None:
        import cv2

        self.writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))

    def finish(self) -> None:
        self.writer.release()
        try:
            if self.tmp.stat().st_size == 0:
                raise OutputError(f"{self.out_path}: the video encoder wrote nothing")
            commit_file(self.tmp, self.out_path)
        except OSError as exc:
            self.abort()
            raise OutputError(f"{self.out_path}: cannot write ({exc.strerror or exc})") from exc
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        try:
            self.writer.release()
        except Exception:
            pass
        discard_file(self.tmp)


def animate(avatar, source, out_path: str | os.PathLike, *, side_by_side: bool = False, size: int = 512,
            fps: float | None = None, max_frames: int | None = None,
            progress: Callable[[int, int, float], None] | None = None,
            dump_weights: str | os.PathLike | None = None, background: Sequence[int] = BACKGROUND,
            samples: int = 4, accept_damaged: bool = False) -> dict:
    """Render an animation of ``avatar`` driven by ``source`` into the MP4 ``out_path``.

    avatar : an :class:`~toonface.avatar.Avatar` with expressions (e.g. ``load_glb``).
    source : a :class:`VideoDriver`, a :class:`WeightsPlayer`, any iterable of
        :class:`DrivenFrame` (with ``fps`` / ``len`` where known), or a path: ``.csv`` /
        ``.json`` = a weights file, anything else = a video (default smoothing).
    side_by_side : put the input frame (scaled to ``size`` high) left of the avatar; needs a
        video source.
    size : the avatar panel is ``size`` x ``size`` pixels.
    fps : output frame rate (default: the source's, else 30).
    max_frames : stop after this many frames.
    progress : called as ``progress(frames_done, frames_total_or_0, frames_per_second)``.
    dump_weights : also write the (smoothed) weights and head angles used, as a weights CSV.
    accept_damaged : animate a video even when more than :data:`DAMAGED_FRAMES_MAX` of its
        frames fail to decode (otherwise InvalidImageError, and nothing is written); any loss
        is reported as a UserWarning and in the summary's ``frames_damaged``.

    The MP4 (fourcc ``mp4v``) is written to a temporary file in the same folder and renamed
    into place, so ``out_path`` is complete or untouched.  Returns a summary: ``frames``,
    ``fps_in`` (the source's rate), ``fps`` (frames processed per second, everything
    included), ``frames_without_face``, ``frames_damaged`` (video frames that failed to
    decode, skipped), ``size`` [w, h], ``seconds``, ``median_ms`` per stage
    (``decode``, ``detect``, ``smooth``, ``render``, ``encode``), ``output``.
    """

    out_path = Path(out_path)
    if not getattr(avatar, "expressions", None):
        raise ValueError("the avatar has no expressions (morph targets) to animate")
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not SIZE_RANGE[0] <= size <= SIZE_RANGE[1]:
        raise ValueError(f"size must be a whole number, {range_text(*SIZE_RANGE, 'size')}; got {size!r}")
    size = int(size)
    if fps is not None:
        fps = _check_fps(fps, "fps")
    if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer))
                                   or max_frames < 1):
        raise ValueError(f"max_frames must be a positive whole number, got {max_frames!r}")
    if isinstance(source, (str, os.PathLike)):
        p = Path(source)
        if p.suffix.lower() in (".csv", ".json"):
            source = WeightsPlayer.from_file(p, avatar.expression_names, fps, max_frames=max_frames)
        else:
            source = VideoDriver(p, avatar.expression_names, max_frames=max_frames)
    if side_by_side and isinstance(source, WeightsPlayer):
        raise ValueError("side_by_side needs a video source (a weights file has no input frames)")
    fps_in = float(getattr(source, "fps", 0.0) or 0.0) or None
    out_fps = _check_fps(fps or fps_in or DEFAULT_FPS, "the frame rate")
    try:
        total = len(source)
    except TypeError:
        total = 0
    if max_frames is not None:
        total = min(total, max_frames) if total else max_frames
    names = avatar.expression_names
    eyes = [e.vertices for e in avatar.eyeballs or ()]
    turn = head_turn(avatar)
    frame_verts = np.concatenate([np.asarray(avatar.vertices)] + [np.asarray(e) for e in eyes])
    front, centre = head_view(frame_verts if turn is None else turn.framed, (size, size))

    writer = None
    stages: dict[str, list[float]] = {k: [] for k in ("decode", "detect", "smooth", "render", "encode")}
    used_w, used_h = [], []
    frames = no_face = 0
    t_start = time.perf_counter()
    try:
        for frame in source:
            if max_frames is not None and frames >= max_frames:
                break
            for k, v in frame.timings.items():
                stages.setdefault(k, []).append(v)
            no_face += not frame.face_found
            t0 = time.perf_counter()
            if turn is None:
                view = posed_view(front, centre, frame.rotation)
                rgb, _ = render_avatar(avatar, view, (size, size), shading="lambert", background=background,
                                       weights=np.asarray(frame.weights, np.float32), samples=samples)
            else:
                rgb = render_turned(avatar, turn, front, size, np.asarray(frame.weights, np.float32),
                                    frame.rotation, background, samples)
            t1 = time.perf_counter()
            if side_by_side:
                if frame.image is None:
                    raise ValueError("side_by_side needs a video source (this frame has no input image)")
                rgb = np.concatenate([_side_panel(frame.image, size), rgb], axis=1)
            if writer is None:
                writer = _Writer(out_path, out_fps, (rgb.shape[1], rgb.shape[0]))
            elif (rgb.shape[1], rgb.shape[0]) != writer.size:  # a clip changing size mid-way
                import cv2

                rgb = cv2.resize(rgb, writer.size, interpolation=cv2.INTER_AREA)
            writer.write(rgb)
            t2 = time.perf_counter()
            stages["render"].append(t1 - t0)
            stages["encode"].append(t2 - t1)
            used_w.append(np.asarray(frame.weights, np.float64))
            used_h.append(np.asarray(frame.head, np.float64))
            frames += 1
            if progress is not None:
                progress(frames, total, frames / max(time.perf_counter() - t_start, 1e-9))
        where = getattr(source, "path", None) or "the source"
        damaged = int(getattr(source, "frames_damaged", 0) or 0)
        if writer is None:
            raise InvalidImageError(f"{where}: no frames to animate (no decodable frame"
                                    + (f"; {damaged} failed to decode)" if damaged else ")"))
        if damaged:
            lost = f"{damaged} of {frames + damaged} frames could not be decoded"
            if damaged > DAMAGED_FRAMES_MAX * (frames + damaged) and not accept_damaged:
                raise InvalidImageError(f"{where}: {lost} (more than {DAMAGED_FRAMES_MAX:.0%}); the video is "
                                        "damaged (--accept-damaged animates the frames that decode)")
            warnings.warn(f"{where}: {lost}; they were skipped", UserWarning, stacklevel=2)
        writer.finish()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    seconds = time.perf_counter() - t_start
    if dump_weights is not None:
        write_weights(dump_weights, list(names) + list(HEAD_CHANNELS),
                      np.concatenate([np.stack(used_w), np.stack(used_h)], axis=1), out_fps)
    return {
        "output": str(out_path),
        "frames": frames,
        "fps_in": fps_in,
        "fps_out": out_fps,
        "fps": frames / seconds if seconds > 0 else float("inf"),
        "frames_without_face": int(no_face),
        "frames_damaged": damaged,
        "size": list(writer.size),
        "seconds": seconds,
        "median_ms": {k: 1000.0 * float(np.median(v)) for k, v in stages.items() if v},
        "weights_range": {n: [float(np.min(c)), float(np.max(c))]
                          for n, c in zip(names, np.stack(used_w).T) if np.ptp(c) > 0},
    }


# --------------------------------------------------------------------------- command line
EPILOG_ANIMATE = """\
examples:
  toonface animate out/avatar.glb --video talk.mp4 -o talk_toon.mp4
  toonface animate out/avatar.glb --video talk.mp4 -o sbs.mp4 --side-by-side --dump-weights take.csv
  toonface animate out/avatar.glb --weights take.csv -o replay.mp4          # play recorded weights
  toonface animate out/avatar.glb --weights take.json --fps 24 -o replay.mp4

weights files (one row / object per frame; docs/ANIMATION.md has the details):
  CSV   header row of ARKit names (eyeBlinkLeft, jawOpen, ...), optional 'time' (s) or
        'frame' column, optional headYaw/headPitch/headRoll (degrees); missing names are 0
          time,jawOpen,eyeBlinkLeft,headYaw
          0.000,0.10,0.0,0
          0.033,0.35,0.0,2.5
  JSON  [{"jawOpen": 0.1}, {"jawOpen": 0.35, "eyeBlinkLeft": 1}]
        or {"fps": 30, "frames": [{"jawOpen": 0.1}, ...]}
  ARKit weights outside [0, 1] are clamped (with a warning).

smoothing (video): a One Euro filter per channel; lower --min-cutoff = steadier but laggier,
higher --beta = less lag on fast movements.
"""


def cmd_animate(args) -> int:
    parser = args._parser
    if args.side_by_side and args.weights:
        parser.error("--side-by-side needs --video (a weights file has no input frames)")
    # the numbers were checked by their argparse types; now the paths, before any work
    check_input_file(args.avatar, "avatar file")
    check_input_file(args.video or args.weights, "video file" if args.video else "weights file")
    check_model_file(args.landmarker_model, "--landmarker-model")
    check_output(args.output, "file")
    if args.dump_weights:
        check_output(args.dump_weights, "file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        avatar = load_glb(args.avatar)
        if args.video:
            source = VideoDriver(args.video, avatar.expression_names, min_cutoff=args.min_cutoff, beta=args.beta,
                                 head_pose=not args.no_head_pose, max_frames=args.max_frames,
                                 model_path=args.landmarker_model)
        else:
            source = WeightsPlayer.from_file(args.weights, avatar.expression_names, args.fps,
                                             max_frames=args.max_frames)
        bar = Progress.for_command(args.quiet, args.progress)
        try:
            summary = animate(avatar, source, args.output, side_by_side=args.side_by_side, size=args.size,
                              fps=args.fps, max_frames=args.max_frames,
                              progress=lambda done, total, fps: bar.count("animate", done, total, fps),
                              dump_weights=args.dump_weights, accept_damaged=args.accept_damaged)
        finally:
            bar.close()
    if not args.quiet:
        for w in caught:
            print(f"toonface: warning: {w.message}", file=sys.stderr)
        if args.video and summary["frames_without_face"] == summary["frames"]:
            print(f"toonface: warning: {args.video}: no face found in any frame; the avatar stayed neutral",
                  file=sys.stderr)
        extra = f", {summary['frames_without_face']} without a face (held)" if args.video else ""
        if summary["frames_damaged"]:
            extra += f", {summary['frames_damaged']} damaged (skipped)"
        print(f"wrote {summary['output']} ({summary['frames']} frames, {summary['size'][0]}x{summary['size'][1]} "
              f"at {summary['fps_out']:g} fps{extra}) in {summary['seconds']:.1f}s = {summary['fps']:.1f} frames/s")
        if args.dump_weights:
            print(f"wrote {args.dump_weights}")
    if args.json:
        print(json.dumps(summary, indent=1))
    return 0


def add_animate_command(subparsers) -> None:
    """Register ``toonface animate`` on the CLI's subparsers."""
    import argparse

    a = subparsers.add_parser(
        "animate", help="drive an avatar.glb with a video or recorded weights -> MP4",
        description="Animate an avatar: per frame, MediaPipe's blendshape scores and head pose from a video "
                    "(smoothed with a One Euro filter), or weights from a CSV / JSON file, pose the "
                    "avatar; the renders are written as an MP4.",
        epilog=EPILOG_ANIMATE + "\n" + exit_codes_text(), formatter_class=argparse.RawDescriptionHelpFormatter)
    a.add_argument("avatar", help="an avatar.glb written by 'toonface make'")
    src = a.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", metavar="IN.mp4", help="drive the avatar with the face in this video")
    src.add_argument("--weights", metavar="FILE", help="play recorded weights (CSV or JSON, one row per frame)")
    a.add_argument("-o", "--output", required=True, metavar="OUT.mp4", help="the MP4 to write")
    a.add_argument("--fps", type=real(*FPS_RANGE, "FPS"), metavar="FPS",
                   help=f"output frame rate, {range_text(*FPS_RANGE, 'FPS')} (default: the video's, or the "
                        "weights file's 'time'/'fps', else 30)")
    a.add_argument("--side-by-side", action="store_true", help="input frame | avatar (with --video)")
    a.add_argument("--size", type=integer(*SIZE_RANGE, "PX"), default=512, metavar="PX",
                   help=f"avatar panel size in pixels, {SIZE_RANGE[0]}..{SIZE_RANGE[1]} (default 512)")
    a.add_argument("--min-cutoff", type=real(*MIN_CUTOFF_RANGE, "HZ", lo_open=True), default=1.0, metavar="HZ",
                   help="One Euro filter cutoff at rest, Hz, 0 < HZ <= 1000 (default 1.0; lower = steadier, laggier)")
    a.add_argument("--beta", type=real(*BETA_RANGE, "BETA"), default=0.05,
                   help="One Euro filter speed coefficient, 0..1000 (default 0.05; higher = less lag when moving fast)")
    a.add_argument("--no-head-pose", action="store_true", help="keep the head still (expressions only)")
    a.add_argument("--max-frames", type=integer(*MAX_FRAMES_RANGE), metavar="N", help="stop after N frames")
    a.add_argument("--accept-damaged", action="store_true",
                   help=f"animate a video even when more than {DAMAGED_FRAMES_MAX:.0%} of its frames fail to decode "
                        "(they are skipped; the count is always reported)")
    a.add_argument("--dump-weights", metavar="OUT.csv",
                   help="also save the (smoothed) weights and head angles per frame, in the --weights CSV format")
    a.add_argument("--landmarker-model", metavar="PATH", help="another face_landmarker.task")
    a.add_argument("--json", action="store_true", help="print the summary (frames, fps, timings) as JSON")
    a.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    a.add_argument("--progress", action="store_true", help="show the progress bar even when stderr is not a terminal")
    a.set_defaults(func=cmd_animate, _parser=a)

"""Small fast inputs for the hostile-input tests (test_hardening.py, test_properties.py and
tools/probe_inputs.py): a tiny rigged avatar (an icosphere with two morph targets, no
pipeline run), damaged videos, a huge-but-small PNG."""
from __future__ import annotations

import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np

from toonface.avatar import Avatar
from toonface.types import Pose, Texture


def tiny_avatar() -> Avatar:
    """A 162-vertex sphere with ``jawOpen`` and ``eyeBlinkLeft``: enough to save, load, pose and render."""
    import trimesh

    m = trimesh.creation.icosphere(2, 0.1)
    v = np.asarray(m.vertices, np.float64)
    uv = (v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], 0)
    lower = (v[:, 1:2] < 0).astype(np.float64)
    expressions = {"jawOpen": np.tile([0.0, -0.01, 0.0], (len(v), 1)) * lower,
                   "eyeBlinkLeft": np.tile([0.0, 0.005, 0.0], (len(v), 1)) * (1.0 - lower)}
    return Avatar(name="tiny", vertices=v, faces=np.asarray(m.faces, np.int64),
                  texture=Texture(uv=uv, image=np.full((16, 16, 3), 180, np.uint8)), eyeballs=(),
                  camera=Pose(rotation=np.eye(3), scale=1.0, translation=np.zeros(3)),
                  input_image=np.zeros((64, 64, 3), np.uint8), landmarks68=np.zeros((68, 2)),
                  landmarks478=np.zeros((478, 2)), expressions=expressions,
                  report={"warnings": [], "timings_s": {}})


def write_tiny_glb(path: Path) -> Path:
    from toonface.io.gltf_write import write_glb

    write_glb(tiny_avatar(), path)
    return path


def synthetic_frames(n: int = 29, size: int = 96) -> list[np.ndarray]:
    """BGR frames of a moving gradient (no face: the driver holds the neutral pose)."""
    y, x = np.mgrid[0:size, 0:size]
    return [np.dstack([(x * 2 + 5 * i) % 256, (y * 2) % 256, np.full_like(x, 40 + 5 * i)]).astype(np.uint8)
            for i in range(n)]


def write_video(path: Path, fourcc: str = "MJPG", n: int = 29, fps: float = 15.0) -> Path:
    import cv2

    frames = synthetic_frames(n)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (frames[0].shape[1], frames[0].shape[0]))
    for f in frames:
        w.write(f)
    w.release()
    return path


def truncated_video(path: Path, keep: float = 0.5) -> Path:
    """An AVI cut at ``keep`` of its bytes: its header still says 29 frames."""
    write_video(path)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def corrupted_video(path: Path, at: float = 0.35, seed: int = 0) -> Path:
    """An MP4 (mp4v) with 300 random bytes written over its frame data at ``at``."""
    write_video(path, "mp4v")
    data = bytearray(path.read_bytes())
    start = data.find(b"mdat")
    pos = start + int((len(data) - start) * at)
    data[pos: pos + 300] = np.random.default_rng(seed).integers(0, 256, 300, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    return path


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def flat_png(path: Path, w: int, h: int, rgb=(200, 150, 120)) -> Path:
    """A real w x h RGB PNG of one colour, written row by row (a few hundred KB for 196 MP)."""
    co = zlib.compressobj(9)
    row = b"\0" + bytes(rgb) * w
    data = b"".join([co.compress(row) for _ in range(h)] + [co.flush()])
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                     + _chunk(b"IDAT", data) + _chunk(b"IEND", b""))
    return path


def dead_pid() -> int:
    """The id of a process that has just ended (not reused this quickly in practice)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def leftovers(folder: Path) -> list[str]:
    """Hidden temporaries (``.NAME.*``) anywhere below ``folder``."""
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob(".*") if "tmp" in p.name or "old-" in p.name
                  or p.name.startswith(".toonface-probe"))


def env_with_src() -> dict:
    src = str(Path(__file__).resolve().parents[1] / "src")
    return dict(os.environ, PYTHONPATH=src + os.pathsep + str(Path(__file__).resolve().parent))

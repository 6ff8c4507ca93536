"""Frames per second of ``toonface animate`` (paper 4.4): decode + detect + smooth + render + encode.

    PYTHONPATH=src python bench/bench_animate.py [--video PATH] [--frames 150] [--size 512]
                                                 [--side-by-side] [--avatar AVATAR.glb]

Drives an avatar (``--avatar``, else one made from ``toonface.sample_portrait(512)`` with
style "none") with ``../shared/evaldata/video_vtoonify/529.mp4`` (MediaPipe in VIDEO mode,
One Euro smoothing).  When that clip is absent it plays a SYNTHETIC weights file instead
(a jawOpen / blink / head-yaw cycle) and says so: then there is no decode / detect stage.
One short warm-up run (GL context, shaders, the landmarker graph), then the measured run.
Prints the median milliseconds per frame of each stage and the total frames per second
(wall clock of the whole run divided by frames, so it includes everything).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_VIDEO = REPO.parent / "shared" / "evaldata" / "video_vtoonify" / "529.mp4"


def _synthetic_weights(path: Path, frames: int, fps: float = 30.0) -> Path:
    from toonface.apps.animate import write_weights

    t = np.arange(frames) / fps
    names = ["jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight", "headYaw", "headPitch"]
    jaw = 0.5 - 0.5 * np.cos(2 * np.pi * 1.5 * t)
    blink = (np.mod(t, 2.0) < 0.15).astype(float)
    smile = 0.5 - 0.5 * np.cos(2 * np.pi * 0.3 * t)
    values = np.stack([jaw, blink, blink, smile, smile, 20 * np.sin(2 * np.pi * 0.4 * t),
                       8 * np.sin(2 * np.pi * 0.25 * t)], axis=1)
    return write_weights(path, names, values, fps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--video", type=Path, default=DEFAULT_VIDEO)
    ap.add_argument("--avatar", type=Path, help="an avatar.glb (default: made from the sample portrait)")
    ap.add_argument("--frames", type=int, default=150, help="frames to measure (default 150)")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--side-by-side", action="store_true")
    ap.add_argument("--json", action="store_true", help="also print the summary as JSON")
    args = ap.parse_args(argv)

    import toonface
    from toonface.apps.animate import VideoDriver, WeightsPlayer, animate
    from toonface.render.gl import get_context

    if args.avatar:
        from toonface.avatar_import import load_glb

        avatar = load_glb(args.avatar)
    else:
        avatar = toonface.make_avatar(toonface.sample_portrait(512), options=toonface.Options(style="none"))
    ctx = get_context()
    renderer = ctx.info.get("GL_RENDERER", "?")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.video.exists():
            kind = f"video {args.video.name}"

            def source(n):
                return VideoDriver(args.video, avatar.expression_names, max_frames=n)
        else:
            weights = _synthetic_weights(tmp / "synthetic.csv", args.frames)
            kind = f"SYNTHETIC weights ({args.video} is absent)"

            def source(n):
                return WeightsPlayer.from_file(weights, avatar.expression_names, max_frames=n)

        sbs = args.side_by_side and args.video.exists()
        animate(avatar, source(5), tmp / "warmup.mp4", size=args.size, side_by_side=sbs, max_frames=5)
        s = animate(avatar, source(args.frames), tmp / "out.mp4", size=args.size, side_by_side=sbs,
                    max_frames=args.frames)
    print(f"toonface animate benchmark: {kind}, {s['frames']} frames, output {s['size'][0]}x{s['size'][1]}"
          f"{' (side by side)' if sbs else ''}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; GL renderer: {renderer}")
    print(f"{'stage':<8} {'median ms/frame':>16}")
    for stage, ms in s["median_ms"].items():
        print(f"{stage:<8} {ms:16.2f}")
    print(f"total    {1000.0 / s['fps']:16.2f}   ({s['fps']:.1f} frames/s; input clip {s['fps_in'] or 0:g} fps; "
          f"{s['frames_without_face']} frames without a face)")
    if args.json:
        s.pop("weights_range", None)
        print(json.dumps(s, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

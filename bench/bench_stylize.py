"""Benchmark: stylize('toon') on a 1024x1024 portrait (target <= 0.3 s on a 2-core CPU).

    PYTHONPATH=src python bench/bench_stylize.py [--repeats 15] [--size 1024] [--exaggerate 0.5]

Prints the median total and the median of each internal stage (warp, smooth, palette, outline).
Landmarks and the person mask are found once on the photo (not timed), as the pipeline does;
the mask is passed only to a stylize that takes it (so the script also times older trees:
PYTHONPATH=/old/tree/src).
"""
from __future__ import annotations

import argparse
import inspect
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--exaggerate", type=float, default=0.5)
    args = ap.parse_args()

    import cv2

    from toonface import sample_portrait
    from toonface.landmarks.detect import detect_faces, person_mask
    from toonface.stylize.styles import stylize

    image = sample_portrait(args.size)
    faces = detect_faces(image)
    landmarks = faces[0].landmarks if faces else None
    extra = {}
    if "person_mask" in inspect.signature(stylize).parameters:
        extra["person_mask"] = person_mask(image.pixels)
    stylize(image.pixels, landmarks, "toon", args.exaggerate, **extra)   # warm-up (caches, LUT grid)
    totals, stages = [], {}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = stylize(image.pixels, landmarks, "toon", args.exaggerate, **extra)
        totals.append(time.perf_counter() - t0)
        for k, v in res.timings.items():
            stages.setdefault(k, []).append(v)
    print(f"stylize toon {args.size}x{args.size}, exaggerate {args.exaggerate}, {args.repeats} repeats, "
          f"cv2 threads {cv2.getNumThreads()}, face {'found' if landmarks is not None else 'NOT found'}")
    for k, v in stages.items():
        print(f"  {k:<8} {1000 * np.median(v):7.1f} ms")
    print(f"  {'total':<8} {1000 * np.median(totals):7.1f} ms  (min {1000 * min(totals):.1f}, "
          f"max {1000 * max(totals):.1f})")


if __name__ == "__main__":
    main()

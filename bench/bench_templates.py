"""``make`` time and glb size per template, in one run (so the numbers share a machine state).

    PYTHONPATH=src python bench/bench_templates.py [--size 768] [--repeats 3] [--templates builtin makehuman]

For each template: one warm-up make (model build, caches, MediaPipe's measured response), then
the median of N makes of ``toonface.sample_portrait(size)`` (default options) per stage and in
total, and the size of ``avatar.glb`` written by ``Avatar.save`` (timed separately as ``save``,
preview included).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import toonface
from toonface.pipeline import Options, make_avatar


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=768)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--templates", nargs="+", default=["builtin", "makehuman"])
    args = ap.parse_args(argv)
    image = toonface.sample_portrait(args.size)
    rows = []
    for name in args.templates:
        opt = Options(template=name)
        make_avatar(image, options=opt)                      # warm-up
        totals, saves, stages, size = [], [], {}, 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            avatar = make_avatar(image, options=opt)
            totals.append(time.perf_counter() - t0)
            for k, v in avatar.report["timings_s"].items():
                stages.setdefault(k, []).append(v)
            with tempfile.TemporaryDirectory() as tmp:
                t1 = time.perf_counter()
                out = avatar.save(Path(tmp) / "out")
                saves.append(time.perf_counter() - t1)
                size = (out / "avatar.glb").stat().st_size
        med = {k: statistics.median(v) for k, v in stages.items()}
        rows.append((name, statistics.median(totals), statistics.median(saves), size, med))
    print(f"sample portrait {args.size} px, median of {args.repeats} after a warm-up")
    print("| template | make s | save s | glb MB | coarse | fine | texture | rig | eyes |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, total, save, size, med in rows:
        cells = " | ".join(f"{med.get(k, 0.0):.2f}" for k in ("coarse", "fine", "texture", "rig", "eyes"))
        print(f"| {name} | {total:.2f} | {save:.2f} | {size / 2 ** 20:.1f} | {cells} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The hair stage's share of ``make`` (issue 14: make time not worse by more than 10 %).

    PYTHONPATH=src python bench/bench_hair.py [--template makehuman] [--size 512] [--repeats 3]

One warm-up make (the template's one-off build and measured response), then N makes of
``toonface.sample_portrait(size)``; prints the median seconds of the whole make and of its
``hair`` stage (fit/hair.py's segmentation plus fit/hair_shell.py's mesh), and the share.
"""
from __future__ import annotations

import argparse
import statistics
import time

import toonface
from toonface.pipeline import Options, make_avatar


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--template", default="makehuman")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    image = toonface.sample_portrait(args.size)
    opt = Options(template=args.template)
    make_avatar(image, options=opt)
    totals, hairs = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        avatar = make_avatar(image, options=opt)
        totals.append(time.perf_counter() - t0)
        hairs.append(avatar.report["timings_s"].get("hair", 0.0))
    total, hair = statistics.median(totals), statistics.median(hairs)
    faces = 0 if avatar.hair is None else len(avatar.hair.faces)
    print(f"{args.template} {args.size}px x{args.repeats}: make {total:.2f} s, hair stage {hair:.3f} s "
          f"({100 * hair / total:.1f} % of make), hair mesh {faces} triangles")


if __name__ == "__main__":
    main()

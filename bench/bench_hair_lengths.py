"""Hair length on the hand-labelled ../shared/evaldata portraits (issue 14): how many come out the
right length (long past the chin, short above it, no hair over the neck), on the cartoon path
(``--style toon``: the drawn hair the 3D hair follows) and the photo path (``--style none``).

    PYTHONPATH=src python bench/bench_hair_lengths.py [--size 512]
    PYTHONPATH=/old/tree/src python bench/bench_hair_lengths.py     # the same count for an older tree

The labels and the measure are tests/hair_helpers.py's (tests/test_hair_segmentation.py asserts
them); prints one row per portrait and the totals.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from hair_helpers import KNOWN_MISSES, LONG, LONG_BELOW_CHIN, NECK_HAIR_MAX, SHORT, hair_length  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--evaldata", default=str(REPO.parent / "shared" / "evaldata"))
    args = ap.parse_args()
    from toonface.io.image import load_image
    from toonface.pipeline import Options, fit_face

    root = Path(args.evaldata)
    if not root.is_dir():
        sys.exit(f"{root}: the evaluation data is not on this machine")
    totals = {"toon": 0, "none": 0}
    print(f"{'portrait':46s} {'label':5s} {'toon: lowest/neck':>18s} {'none: lowest/neck':>18s}")
    rows = [(r, "long") for r in LONG] + [(r, "short") for r in SHORT] + list(KNOWN_MISSES.items())
    for rel, want in rows:
        cells = []
        for style in ("toon", "none"):
            fit = fit_face(load_image(root / rel, max_side=args.size), Options(template="makehuman", style=style))
            low, neck = hair_length(fit.pixels, fit.observation)
            if want == "long":
                good = low is not None and low >= LONG_BELOW_CHIN
            else:
                good = low is None or low <= 0.0
            good = good and neck <= NECK_HAIR_MAX
            totals[style] += good
            cells.append(f"{'-' if low is None else f'{low:+.2f}'}/{neck:.2f} {'ok ' if good else 'BAD'}")
        miss = "  (known miss)" if rel in KNOWN_MISSES else ""
        print(f"{rel:46s} {want:5s} {cells[0]:>18s} {cells[1]:>18s}{miss}")
    n = len(rows)
    print(f"right length: cartoon path {totals['toon']}/{n}, photo path {totals['none']}/{n}")


if __name__ == "__main__":
    main()

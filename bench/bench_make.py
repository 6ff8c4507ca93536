"""End-to-end ``toonface make`` benchmark: median seconds per stage and in total, peak RSS.

    PYTHONPATH=src python bench/bench_make.py [--size 1024] [--repeats 5] [--no-preview] [--template NAME]

``--template`` (default: the package's default template) is passed to ``make_avatar``; the
script also runs on older trees (``PYTHONPATH=/path/to/old/src``), so one script times both
sides of a comparison, e.g. the built-in template's rig against an older commit's.

The input is ``toonface.sample_portrait(SIZE)`` encoded as a PNG in memory, so the ``load``
stage (decode) is measured too.  One warm-up run (model loading, template cache, JIT-free but
first-touch costs) is excluded from the medians and reported separately.  ``export`` is
``Avatar.save`` (glb + obj + preview.png unless --no-preview), as the CLI does.
"""
from __future__ import annotations

import argparse
import io
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _peak_rss_mib() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2 ** 20


def run_once(png: bytes, outdir: Path, preview: bool, template: str | None = None) -> dict[str, float]:
    from toonface import make_avatar

    t0 = time.perf_counter()
    avatar = make_avatar(png) if template is None else make_avatar(png, template=template)
    t1 = time.perf_counter()
    avatar.save(outdir, preview=preview)
    t2 = time.perf_counter()
    timings = dict(avatar.report["timings_s"])
    timings["export"] = t2 - t1
    timings["total"] = t2 - t0
    return timings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-preview", action="store_true")
    ap.add_argument("--template", default=None, help="template name (default: the package's default)")
    args = ap.parse_args(argv)

    from PIL import Image

    import toonface

    img = toonface.sample_portrait(args.size)
    buf = io.BytesIO()
    Image.fromarray(img.pixels).save(buf, format="PNG")
    png = buf.getvalue()
    rss0 = _peak_rss_mib()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-make-") as tmp:
        t0 = time.perf_counter()
        run_once(png, Path(tmp) / "warm", not args.no_preview, args.template)
        cold_s = time.perf_counter() - t0
        runs = [run_once(png, Path(tmp) / f"r{i}", not args.no_preview, args.template) for i in range(args.repeats)]
    stages = [k for k in runs[0] if k != "total"] + ["total"]
    print(f"toonface {toonface.__version__} ({Path(toonface.__file__).parent}) make on sample_portrait({args.size}) "
          f"({args.size}x{args.size}, {len(png) / 1024:.0f} KiB PNG), template {args.template or 'default'}, "
          f"{args.repeats} runs after 1 warm-up")
    try:
        from toonface.apps.evaluate import _machine
    except ImportError:                       # an older tree's flat layout
        from toonface.evaluate import _machine
    print(f"machine: {_machine()}")
    print(f"{'stage':<10} {'median s':>9} {'min s':>8} {'max s':>8}")
    for st in stages:
        vals = [r.get(st, 0.0) for r in runs]
        print(f"{st:<10} {statistics.median(vals):9.3f} {min(vals):8.3f} {max(vals):8.3f}")
    print(f"warm-up run (first call in the process): {cold_s:.2f} s total")
    print(f"load average (1 min): {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    print(f"peak RSS: {_peak_rss_mib():.0f} MiB (after imports {rss0:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

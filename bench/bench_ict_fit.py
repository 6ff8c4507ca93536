"""Time the ICT-FaceKit template: cold and warm load, and fit_face / make_avatar on a portrait.

    PYTHONPATH=src python bench/bench_ict_fit.py [ICT_PATH] [IMAGE]

Cold load uses a fresh temporary cache directory (parse + MediaPipe registration)."""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ICT = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "ict-facekit"
IMAGE = Path(sys.argv[2]) if len(sys.argv) > 2 else ROOT.parent / "shared" / "evaldata" / "caricature_wu2018" / "Caricature_w_landmark" / "1.jpg"


def main() -> None:
    from toonface.io.image import load_image
    from toonface.pipeline import Options, Timer, fit_face, make_avatar
    from toonface.templates.ict import mesh as template_ict

    with tempfile.TemporaryDirectory() as tmp:
        old = os.environ.get("TOONFACE_CACHE_DIR")
        os.environ["TOONFACE_CACHE_DIR"] = tmp
        t0 = time.perf_counter()
        template_ict.load_ict_template(ICT)
        cold = time.perf_counter() - t0
        template_ict._LOADED.clear()
        t0 = time.perf_counter()
        template_ict.load_ict_template(ICT)
        warm = time.perf_counter() - t0
        if old is None:
            del os.environ["TOONFACE_CACHE_DIR"]
        else:
            os.environ["TOONFACE_CACHE_DIR"] = old
    print(f"load cold {cold:.2f} s, warm (disk cache) {warm:.3f} s")
    opt = Options(template=f"ict:{ICT}")
    image = load_image(IMAGE)
    fit_face(image, opt)  # warm-up: detector, factorisations
    for _ in range(2):
        timer = Timer()
        t0 = time.perf_counter()
        fit_face(image, opt, timer)
        print(f"fit_face {time.perf_counter() - t0:.3f} s", {k: round(v, 3) for k, v in timer.timings.items()})
    t0 = time.perf_counter()
    avatar = make_avatar(image, options=opt)
    print(f"make_avatar {time.perf_counter() - t0:.3f} s", {k: round(v, 3) for k, v in avatar.report["timings_s"].items()})
    make_median(opt)


def make_median(opt, repeats: int = 5) -> None:
    """End-to-end ``make`` with the ICT template on the 1024 x 1024 sample portrait (PNG bytes,
    so loading is a real decode): median / min / max of ``repeats`` runs after one warm-up, per
    stage, plus ``Avatar.save`` (glb + obj + preview) and the glb's size."""
    import io
    import statistics

    import numpy as np
    from PIL import Image

    import toonface
    from toonface.pipeline import make_avatar

    buf = io.BytesIO()
    Image.fromarray(toonface.sample_portrait(1024).pixels).save(buf, "PNG")
    data = buf.getvalue()
    make_avatar(data, options=opt)
    totals, saves, stages = [], [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            t0 = time.perf_counter()
            avatar = make_avatar(data, options=opt)
            totals.append(time.perf_counter() - t0)
            for k, v in avatar.report["timings_s"].items():
                stages.setdefault(k, []).append(v)
            t0 = time.perf_counter()
            out = avatar.save(Path(tmp) / f"a{i}")
            saves.append(time.perf_counter() - t0)
        glb = (out / "avatar.glb").stat().st_size
    for k, v in stages.items():
        print(f"  {k:9s} median {statistics.median(v):.3f} s  (min {min(v):.3f}, max {max(v):.3f})")
    print(f"make (ICT, 1024 sample) median {statistics.median(totals):.3f} s (min {min(totals):.3f}, max {max(totals):.3f}); "
          f"save median {statistics.median(saves):.3f} s; make + save median {statistics.median(np.add(totals, saves)):.3f} s; "
          f"glb {glb / 2 ** 20:.1f} MiB, {len(avatar.expressions)} morph targets")


if __name__ == "__main__":
    main()

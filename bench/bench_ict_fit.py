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
    from toonface import template_ict
    from toonface.io_image import load_image
    from toonface.pipeline import Options, Timer, fit_face, make_avatar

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


if __name__ == "__main__":
    main()

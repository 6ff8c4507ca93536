"""The ICT atlas's image layer against its base: how hard the seam is where the face ends.

    PYTHONPATH=src python bench/bench_ict_atlas.py [ICT_PATH] [--repeats 3]

For the sample portrait (768 px; ``toon`` and ``none`` styles) the head is fitted once, then the
atlas is built with the edge matching off (``BLEND_REACH_TEXELS = 0``: the image laid over the
one-colour base with a 4-texel feather, as before) and on.  Printed: the seam jump, the median
over the face region's outer edge of the colour difference (RGB, 0-255) between local means 1-3
texels inside and 1-3 texels outside it, and the median time of ``build_texture_ict``.
It does not show how the matched band looks (a wider, smooth change of colour, darker on the
temples where the hair meets the face); look at preview.png for that.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def seam_jump(atlas: np.ndarray, inside: np.ndarray, sigma: float = 4.0) -> float:
    from toonface.templates.ict.texture import _fill_holes

    region = _fill_holes(inside)
    q = atlas[:region.shape[0], :region.shape[1]].astype(np.float32)
    r8, k = region.astype(np.uint8), np.ones((3, 3), np.uint8)
    ring_in = region & ~cv2.erode(r8, k, iterations=3).astype(bool)
    ring_out = cv2.dilate(r8, k, iterations=3).astype(bool) & ~region & (q.sum(axis=-1) > 0)

    def local(mask):
        num = cv2.GaussianBlur(q * mask[..., None], (0, 0), sigma)
        den = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), sigma)
        return num / np.maximum(den, 1e-6)[..., None], den

    mi, di = local(ring_in)
    mo, do = local(ring_out)
    edge = (ring_in | ring_out) & (di > 0.15) & (do > 0.15)
    return float(np.median(np.linalg.norm(mi[edge] - mo[edge], axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ict", nargs="?", default=str(ROOT.parent / "shared" / "ict-facekit"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if not (Path(args.ict) / "FaceXModel" / "generic_neutral_mesh.obj").is_file():
        print(f"skipped: no ICT-FaceKit at {args.ict}")
        return
    from toonface.io.samples import sample_portrait
    from toonface.pipeline import Options, fit_face
    from toonface.templates.ict import texture as ti

    reach = ti.BLEND_REACH_TEXELS
    for style in ("toon", "none"):
        fit = fit_face(sample_portrait(768), Options(template=f"ict:{args.ict}", style=style))
        size = (2 * ti.ATLAS_HEIGHT, ti.ATLAS_HEIGHT)
        uv = ti.eyeball_uv(fit.model)
        _, _, inside = ti.image_layer(fit.model, fit.coarse.pose, fit.fine.vertices, uv, fit.observation,
                                      fit.pixels.shape[1::-1], size)
        for r in (0, reach):
            ti.BLEND_REACH_TEXELS = r
            times, tex = [], None
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                tex = ti.build_texture_ict(fit.model, fit.coarse.pose, fit.fine.vertices, fit.pixels, fit.observation)
                times.append(time.perf_counter() - t0)
            print(f"style {style:4s} edge matching {'on ' if r else 'off'} (reach {r:2d}): seam jump "
                  f"{seam_jump(tex.image, inside):5.1f}, build_texture_ict median {statistics.median(times):.2f} s",
                  flush=True)
        ti.BLEND_REACH_TEXELS = reach


if __name__ == "__main__":
    main()

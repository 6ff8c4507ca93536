"""Contact sheet of the pipeline on a fixed list of portraits (issue 14's gallery).

    PYTHONPATH=src python tools/gallery.py --sample                 # docs/gallery.png (in the repository)
    PYTHONPATH=src python tools/gallery.py [-o out/gallery_evaldata.png] [--cell 256] [--template makehuman]
                                           [--evaldata ../shared/evaldata] [--look cartoon|photo]

One row per portrait: input | 2D cartoon (the stylized image the avatar is fitted to) | avatar
front | three-quarter (35 degrees) | smile.  Renders use render/gl.py's preview framing and lambert
shading.  Portraits are read from the evaluation data (../shared/evaldata by default), which
is not part of the repository and is research-only: its sheet goes to out/ (ignored by git) and
must not be committed or published; a missing file is skipped with a note.  ``--sample`` draws
the sheet the repository shows, from the bundled public-domain sample portrait only, one row per
setting (SAMPLE_ROWS).  The script only uses
APIs that older toonface versions have too, so ``PYTHONPATH=/old/tree/src`` draws a "before"
sheet with the same layout (``--look`` is passed only when given).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from toonface.io.files import atomic_write_bytes
from toonface.io.image import load_image
from toonface.pipeline import make_avatar
from toonface.render.gl import PREVIEW_BACKGROUND, orbit_view, preview_frame, render_avatar

# single-face, frontal-ish portraits: photos (VToonify inputs, HELEN) and drawings (caricatures)
PORTRAITS = (
    "toon_pairs_vtoonify/077436_input.jpg",
    "toon_pairs_vtoonify/077559_input.jpg",
    "toon_pairs_vtoonify/081680_input.jpg",
    "real_300w_helen_test/3002247464_1.jpg",
    "real_300w_helen_test/3029583659_1.jpg",
    "real_300w_helen_test/3070875477_1.jpg",
    "caricature_wu2018/Caricature_w_landmark/4.jpg",
    "caricature_wu2018/Caricature_w_landmark/20.jpg",
    "caricature_wu2018/Caricature_w_landmark/8.jpg",
)
# --sample: the public-domain sample under the settings a user picks between
SAMPLE_ROWS = (
    {"template": "makehuman"},                       # the default: bust, cartoon look
    {"template": "makehuman", "exaggerate": 1.0},    # stronger caricature
    {"template": "makehuman", "look": "photo"},      # the paper's photo projection
    {"template": "makehuman", "style": "none"},      # the photo itself as the input
    {"template": "builtin"},                         # the paper's face-only mask
)
SMILE = {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0}
GAP = 4
BELOW_HEAD_M = 0.07    # renders frame a body avatar's vertices above this far under its Head joint


def head_frame(avatar) -> np.ndarray:
    """The vertices the renders frame: the head, its hair and some neck of an avatar whose
    skeleton has a ``Head`` joint (a bust or a body), else render/gl.py's preview frame (a face).
    (Not render/gl.py's ``preview_frame(avatar, below, width)``: older trees' takes no limits.)"""
    skeleton = getattr(avatar, "skeleton", None)
    if skeleton is None or "Head" not in skeleton.names:
        return preview_frame(avatar)
    v = np.asarray(avatar.vertices)
    hair = getattr(avatar, "hair", None)
    if hair is not None:   # the hair stands above the scalp: frame it too (as the preview does)
        v = np.concatenate([v, np.asarray(hair.vertices, v.dtype)])
    head_y = float(skeleton.positions[skeleton.names.index("Head"), 1])
    return v[v[:, 1] > head_y - BELOW_HEAD_M]


def face_crop(image: np.ndarray, bbox, cell: int, margin: float = 0.55) -> np.ndarray:
    """A (cell, cell, 3) square crop centred on the face box, ``margin`` face sizes around it,
    padded with the background colour where it leaves the image."""
    x0, y0, x1, y1 = bbox
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2 - 0.1 * (y1 - y0)
    s = cell / side
    m = np.array([[s, 0, cell / 2 - s * cx], [0, s, cell / 2 - s * cy]], np.float32)
    return cv2.warpAffine(image, m, (cell, cell), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=PREVIEW_BACKGROUND)


def encode_png(rgb: np.ndarray, colours: int) -> bytes:
    """PNG bytes of ``rgb``, as a ``colours``-entry palette image (median cut, dithered) unless 0."""
    import io

    from PIL import Image

    img = Image.fromarray(rgb)
    if colours:
        img = img.quantize(colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.FLOYDSTEINBERG)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def row(source, cell: int, kwargs: dict) -> tuple[np.ndarray, float]:
    """One sheet row for ``source`` (a path or an image) made with ``make_avatar(**kwargs)``, and
    the make's seconds."""
    image = load_image(source)
    t0 = time.perf_counter()
    avatar = make_avatar(image, **kwargs)
    seconds = time.perf_counter() - t0
    bbox = np.asarray(avatar.report["face"]["bbox_px"]) * image.scale
    panels = [face_crop(image.pixels, bbox, cell), face_crop(np.asarray(avatar.input_image), bbox, cell)]
    frame = head_frame(avatar)
    size = (cell, cell)
    for yaw, weights in ((0.0, None), (35.0, None), (0.0, SMILE)):
        view = orbit_view(frame, yaw, 0.0, size=size, margin=0.06)
        rgb, _ = render_avatar(avatar, view, size, shading="lambert", background=PREVIEW_BACKGROUND,
                               weights=weights)
        panels.append(rgb)
    out = np.full((cell, len(panels) * cell + (len(panels) - 1) * GAP, 3), 255, np.uint8)
    for i, p in enumerate(panels):
        out[:, i * (cell + GAP):i * (cell + GAP) + cell] = p
    return out, seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default=None,
                    help="default: docs/gallery.png with --sample, else out/gallery_evaldata.png")
    ap.add_argument("--sample", action="store_true", help="the bundled sample portrait under SAMPLE_ROWS' settings")
    ap.add_argument("--cell", type=int, default=256)
    ap.add_argument("--template", default="makehuman")
    ap.add_argument("--look", default=None, help="cartoon or photo (passed to make only when given)")
    ap.add_argument("--evaldata", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "evaldata"))
    ap.add_argument("--colours", type=int, default=256, help="PNG palette size (0: full colour); keeps the sheet small")
    ap.add_argument("--only", type=int, default=0, help="the first N portraits only (0: all)")
    args = ap.parse_args(argv)
    root = Path(args.evaldata)
    rows, times = [], []
    if args.sample:
        from toonface.io.samples import sample_portrait

        jobs = [(str(kw), sample_portrait(1024).pixels, kw) for kw in SAMPLE_ROWS]
    else:
        base = {"template": args.template, **({"look": args.look} if args.look else {})}
        jobs = [(rel, root / rel, base) for rel in PORTRAITS[: args.only or None]]
    output = args.output or ("docs/gallery.png" if args.sample else "out/gallery_evaldata.png")
    for label, source, kwargs in jobs:
        if isinstance(source, Path) and not source.is_file():
            print(f"skip {label}: not found under {root}", file=sys.stderr)
            continue
        r, sec = row(source, args.cell, kwargs)
        rows.append(r)
        times.append(sec)
        print(f"{label}: make {sec:.2f} s", flush=True)
    if not rows:
        print("no portraits found", file=sys.stderr)
        return 1
    sheet = np.full((len(rows) * args.cell + (len(rows) - 1) * GAP, rows[0].shape[1], 3), 255, np.uint8)
    for i, r in enumerate(rows):
        sheet[i * (args.cell + GAP):i * (args.cell + GAP) + args.cell] = r
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(output, encode_png(sheet, args.colours))
    print(f"wrote {output}: {len(rows)} rows, make median {np.median(times):.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``toonface stylize``: the stylization stage of ``make`` on its own, portrait -> cartoon PNG."""
from __future__ import annotations

import argparse
import sys
import time

from toonface.apps.validate import (
    EXAGGERATE_RANGE,
    MAX_SIDE_RANGE,
    check_input_file,
    check_model_file,
    check_output,
    integer,
    real,
)
from toonface.io.image import load_image, save_png_atomic
from toonface.landmarks.detect import detect_faces
from toonface.stylize.styles import parse_style, stylize


def add_stylize_command(subparsers) -> None:
    """Register ``toonface stylize IMAGE -o OUT.png [--style ...] [--exaggerate X] [--quiet]``."""
    p = subparsers.add_parser(
        "stylize", help="portrait -> cartoon PNG (the first stage of make)",
        description="Turn a portrait into a cartoon image (the stylization stage of 'make').",
        epilog="examples:\n"
               "  toonface stylize me.jpg -o me_toon.png\n"
               "  toonface stylize me.jpg -o big_eyes.png --exaggerate 1\n"
               "  toonface stylize me.jpg -o anime.png --style onnx:animeganv2.onnx,size=512,range=-1..1\n",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("image", help="input image")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="output PNG")
    p.add_argument("--style", default="toon", metavar="STYLE",
                   help="toon (default), none, or onnx:PATH[,size=N,order=rgb|bgr,range=-1..1|0..1|0..255,"
                        "layout=nchw|nhwc]")
    p.add_argument("--exaggerate", type=real(*EXAGGERATE_RANGE), default=0.5, metavar="X",
                   help="geometric exaggeration 0..1 for toon: larger eyes, smaller nose and chin (default 0.5)")
    p.add_argument("--max-side", type=integer(*MAX_SIDE_RANGE, "PX"), default=2048, metavar="PX",
                   help=f"downscale larger inputs, {MAX_SIDE_RANGE[0]}..{MAX_SIDE_RANGE[1]} (default 2048)")
    p.add_argument("--landmarker-model", metavar="PATH", help="another face_landmarker.task")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=cmd_stylize)


def cmd_stylize(args) -> int:
    spec = parse_style(args.style)
    check_input_file(args.image, "image")
    check_model_file(args.landmarker_model, "--landmarker-model")
    check_output(args.output, "file")
    t0 = time.perf_counter()
    image = load_image(args.image, max_side=args.max_side)
    warnings = list(image.warnings)
    landmarks = None
    if spec.kind == "toon":
        faces = detect_faces(image, args.landmarker_model)
        if faces:
            landmarks = faces[0].landmarks
            if len(faces) > 1:
                warnings.append(f"{len(faces)} faces found; exaggerating the largest")
        else:
            warnings.append(f"{image.source}: no face found; stylizing without the exaggeration warp")
    res = stylize(image.pixels, landmarks, spec, exaggerate=args.exaggerate)
    out = save_png_atomic(args.output, res.image)
    if not args.quiet:
        for wtext in warnings:
            print(f"toonface: warning: {wtext}", file=sys.stderr)
        print(f"wrote {out} ({res.style}, {time.perf_counter() - t0:.2f}s)")
    return 0


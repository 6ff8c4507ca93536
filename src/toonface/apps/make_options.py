"""What ``make`` and ``batch`` share: the options that say how one portrait becomes an avatar,
their checks before any work, and how a finished avatar's folder is written (atomically, by
``Avatar.save``, then report.json with the export time)."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from toonface.apps.validate import EXAGGERATE_RANGE, FACE_INDEX_RANGE, MAX_SIDE_RANGE, check_model_file, integer, real
from toonface.avatar import Avatar
from toonface.io.files import atomic_write_bytes
from toonface.pipeline import Options
from toonface.stylize.styles import parse_style
from toonface.templates.registry import DEFAULT_TEMPLATE, template_spec

#: the files a finished output folder holds (``Avatar.save``; preview.png unless --no-preview)
OUTPUT_FILES = "avatar.glb, avatar.obj, preview.png, report.json"


def add_make_options(m: argparse.ArgumentParser) -> None:
    """The options that shape one avatar (``make`` and ``batch`` take the same ones)."""
    m.add_argument("--face-index", type=integer(*FACE_INDEX_RANGE), default=0, metavar="N",
                   help="which face when there are several, largest first (default 0)")
    m.add_argument("--style", default="toon", metavar="STYLE",
                   help="toon (default: cartoon-stylize a photo), none (the input is already a cartoon), "
                        "or onnx:MODEL.onnx[,size=512,order=rgb,range=-1..1,layout=nchw]")
    m.add_argument("--exaggerate", type=real(*EXAGGERATE_RANGE), default=0.5, metavar="X",
                   help="toon style: how much to enlarge the eyes and shrink nose and chin, 0..1 (default 0.5)")
    m.add_argument("--keep-expression", action="store_true",
                   help="keep the portrait's expression in the rest pose (default: neutralise it)")
    m.add_argument("--no-rig", action="store_true", help="no morph targets (a static head)")
    m.add_argument("--template", default=DEFAULT_TEMPLATE, metavar="NAME",
                   help="makehuman[:bust|head|full] (default: MakeHuman's CC0 head and body with a Mixamo "
                        "skeleton, ARKit shapes and visemes; bust by default), builtin (the paper's face-only "
                        "mask) or ict:PATH (an ICT-FaceKit checkout)")
    m.add_argument("--body", choices=("head", "bust", "full"), default=None,
                   help="makehuman: how much of the body, head, bust (default) or full; "
                        "--template makehuman --body full is --template makehuman:full")
    m.add_argument("--geometric-landmarks", action="store_true",
                   help="ict: fit the landmarks through the registered canonical mesh instead of "
                        "MediaPipe's response to the template, measured on renders once (~1 min) and cached")
    m.add_argument("--eye-refine", action="store_true",
                   help="snap the eye-contour landmarks to the segmented eye boundary (paper 3.2.1); "
                        "off by default: on our evaluation it helps some drawn eyes and hurts photos")
    m.add_argument("--max-side", type=integer(*MAX_SIDE_RANGE, "PX"), default=2048, metavar="PX",
                   help=f"downscale larger inputs to this longest side, {MAX_SIDE_RANGE[0]}..{MAX_SIDE_RANGE[1]} "
                        "(default 2048)")
    m.add_argument("--landmarker-model", metavar="PATH", help="another face_landmarker.task")
    m.add_argument("--segmenter-model", metavar="PATH", help="another selfie_segmenter.tflite")
    m.add_argument("--no-preview", action="store_true", help="do not render preview.png")


def check_make_options(args: argparse.Namespace) -> None:
    """The model files (exit 6), the style and the template with its body (exit 8), before any work."""
    check_model_file(args.landmarker_model, "--landmarker-model")
    check_model_file(args.segmenter_model, "--segmenter-model")
    parse_style(args.style)
    template_spec(args.template, args.body)      # a --body the template takes no body for: exit 8 now


def options_from_args(args: argparse.Namespace) -> Options:
    """The pipeline's :class:`Options` for the parsed make options."""
    return Options(face_index=args.face_index, eye_refine=args.eye_refine, max_side=args.max_side,
                   style=args.style, exaggerate=args.exaggerate, rig=not args.no_rig,
                   keep_expression=args.keep_expression,
                   landmarker_model=args.landmarker_model, segmenter_model=args.segmenter_model,
                   template=args.template, body=args.body, detector_response=not args.geometric_landmarks)


def write_result(avatar: Avatar, outdir: str | Path, preview: bool = True) -> Path:
    """Write ``avatar``'s folder as ``make`` does: ``Avatar.save`` (a temporary sibling renamed
    into place: the folder is complete or untouched), then report.json again, atomically, with
    ``timings_s.export`` (the save's own seconds) filled in."""
    outdir = Path(outdir)
    t0 = time.perf_counter()
    avatar.report["timings_s"]["export"] = 0.0
    avatar.save(outdir, preview=preview)
    avatar.report["timings_s"]["export"] = time.perf_counter() - t0
    atomic_write_bytes(outdir / "report.json", json.dumps(avatar.report, indent=1).encode())
    return outdir

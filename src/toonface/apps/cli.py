"""The ``toonface`` command line.  Each subcommand mirrors a Python API call."""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from toonface.apps.animate import add_animate_command
from toonface.apps.evaluate import add_eval_command
from toonface.apps.progress import Progress
from toonface.apps.serve.command import add_serve_command
from toonface.apps.stylize_cmd import add_stylize_command
from toonface.apps.validate import (
    EXAGGERATE_RANGE,
    FACE_INDEX_RANGE,
    MAX_SIDE_RANGE,
    SAMPLE_SIZE_RANGE,
    check_input_file,
    check_model_file,
    check_output,
    integer,
    real,
)
from toonface.errors import Interrupted, OutputError, ToonfaceError, exit_codes_text
from toonface.io.files import atomic_write_bytes, defer_signal
from toonface.io.samples import sample_portrait
from toonface.pipeline import Options, make_avatar
from toonface.stylize.styles import parse_style
from toonface.templates.registry import DEFAULT_TEMPLATE, template_spec
from toonface.version import __version__

EPILOG_MAKE = """\
examples:
  toonface make portrait.jpg -o out/            # avatar.glb, avatar.obj, preview.png, report.json
  toonface make --sample -o out/                # the bundled public-domain sample portrait
  toonface make group.jpg --face-index 1 -o b/  # the second-largest face
  toonface make drawing.png --style none -o c/  # the input is already a cartoon
  toonface make me.jpg --body full -o d/        # the whole body (default: a bust)
  toonface make me.jpg --template builtin -o e/ # the paper's face-only mask

outputs (in OUTDIR, written atomically: the folder is complete or untouched):
  avatar.glb        glTF 2.0 binary: the textured head (and bust or body) with the 52 ARKit
                    morph targets (eyeBlinkLeft ... tongueOut) and 15 Oculus visemes, skinned
                    to a Mixamo skeleton (root node Armature), eyeballs with eyeLook* targets
  avatar.obj/.mtl   the same geometry as Wavefront OBJ, with avatar_texture.png and eye_*.png
  preview.png       the input beside front and three-quarter renders
  report.json       landmarks68 / landmarks478 (input pixels), timings_s, warnings, model files

environment:
  TOONFACE_FACE_LANDMARKER   path to another face_landmarker.task
  TOONFACE_SELFIE_SEGMENTER  path to another selfie_segmenter.tflite
  TOONFACE_CACHE_DIR         where the built template is cached (default ~/.cache/toonface)
"""


def _check_outdir(outdir: Path, force: bool) -> None:
    """Refuse to replace a folder that is not an earlier toonface result unless --force."""
    if outdir.exists() and not outdir.is_dir():
        raise OutputError(f"{outdir}: exists and is not a directory")
    if outdir.is_dir() and any(outdir.iterdir()) and not (outdir / "report.json").exists() and not force:
        raise OutputError(f"{outdir}: exists, is not empty and holds no earlier toonface result "
                          "(use --force to replace it)")


def cmd_make(args: argparse.Namespace) -> int:
    if not args.sample and not args.image:
        args._parser.error("give an IMAGE or --sample")
    if args.sample and args.image:
        args._parser.error("give an IMAGE or --sample, not both")
    # everything is checked before any work: the input, the models, the style, the output
    if args.image:
        check_input_file(args.image, "image")
    check_model_file(args.landmarker_model, "--landmarker-model")
    check_model_file(args.segmenter_model, "--segmenter-model")
    parse_style(args.style)
    template_spec(args.template, args.body)      # a --body the template takes no body for: exit 8 now
    outdir = Path(args.output)
    check_output(outdir, "dir")
    _check_outdir(outdir, args.force)
    progress = Progress.for_command(args.quiet, args.progress)
    opts = Options(face_index=args.face_index, eye_refine=args.eye_refine, max_side=args.max_side,
                   style=args.style, exaggerate=args.exaggerate, rig=not args.no_rig,
                   keep_expression=args.keep_expression,
                   landmarker_model=args.landmarker_model, segmenter_model=args.segmenter_model,
                   template=args.template, body=args.body, detector_response=not args.geometric_landmarks)
    source = sample_portrait(args.sample_size) if args.sample else args.image
    avatar = make_avatar(source, options=opts, progress=progress)
    progress("export", 0, 0)
    t0 = time.perf_counter()
    avatar.report["timings_s"]["export"] = 0.0
    avatar.save(outdir, preview=not args.no_preview)
    avatar.report["timings_s"]["export"] = time.perf_counter() - t0
    atomic_write_bytes(outdir / "report.json", json.dumps(avatar.report, indent=1).encode())
    if not args.quiet:
        for w in avatar.report.get("warnings", []):
            print(f"toonface: warning: {w}", file=sys.stderr)
        total = sum(avatar.report["timings_s"].values())
        print(f"wrote {outdir}/ (avatar.glb, avatar.obj, preview.png, report.json) in {total:.2f}s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="toonface",
        description="Turn one portrait photo (or a cartoon picture) into an animatable 3D head.",
        epilog="run 'toonface COMMAND --help' for a command's options and examples.\n\n" + exit_codes_text(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"toonface {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    m = sub.add_parser("make", help="portrait -> avatar.glb, avatar.obj, preview.png, report.json",
                       description="Reconstruct a textured 3D face from one portrait.",
                       epilog=EPILOG_MAKE + "\n" + exit_codes_text(),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    m.add_argument("image", nargs="?", help="input image (JPEG, PNG, WebP, TIFF, BMP, ...)")
    m.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    m.add_argument("--sample", action="store_true", help="use the bundled sample portrait instead of IMAGE")
    m.add_argument("--sample-size", type=integer(*SAMPLE_SIZE_RANGE, "PX"), default=1024, help=argparse.SUPPRESS)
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
    m.add_argument("-f", "--force", action="store_true", help="replace OUTDIR even if it holds other files")
    m.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    m.add_argument("--progress", action="store_true", help="show progress even when stderr is not a terminal")
    m.set_defaults(func=cmd_make, _parser=m)
    _add_more_commands(sub)
    return p


def _add_more_commands(sub) -> None:
    """Subcommands that live in their own modules register here."""

    add_eval_command(sub)
    add_stylize_command(sub)
    add_animate_command(sub)
    add_serve_command(sub)


SIGNALS = {signal.SIGINT: "interrupted (SIGINT)", signal.SIGTERM: "terminated (SIGTERM)"}


def _on_signal(signum, frame) -> None:
    """SIGINT / SIGTERM become :class:`Interrupted`, which unwinds through the atomic writers
    (each removes its temporary file or folder); inside their commit step it waits."""
    if defer_signal(signum):
        return
    for s in SIGNALS:  # a second signal must not cut the clean-up short
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum, SIGNALS.get(signum, f"signal {signum}"))


def _install_signal_handlers() -> dict:
    """Our handlers for SIGINT and SIGTERM (main thread only); returns the previous ones."""
    saved = {}
    try:
        for s in SIGNALS:
            saved[s] = signal.signal(s, _on_signal)
    except ValueError:  # not the main thread: leave the handlers alone
        pass
    return saved


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("GLOG_minloglevel", "2")
    saved = _install_signal_handlers()
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "command", None):
            parser.print_help()
            return 2
        try:
            return int(args.func(args) or 0)
        except ToonfaceError as exc:
            print(f"toonface: error: {exc}", file=sys.stderr)
            return exc.exit_code
        except Interrupted as exc:
            print(f"toonface: {exc.name}: stopped, temporary files removed", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print("toonface: interrupted (SIGINT): stopped, temporary files removed", file=sys.stderr)
            return 130
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    sys.exit(main())

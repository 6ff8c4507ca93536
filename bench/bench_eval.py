"""Accuracy tables on the evaluation data: runs ``toonface eval`` and prints its report.md tables.

    PYTHONPATH=src python bench/bench_eval.py [DATA_DIR] [-o REPORT_DIR] [--limit N]

DATA_DIR defaults to ../shared/evaldata beside the repository (research-only data: read it
there, never commit it).  REPORT_DIR defaults to a temporary folder, kept and printed.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data_dir", nargs="?", default=str(ROOT.parent / "shared" / "evaldata"))
    ap.add_argument("-o", "--output", default=None)
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args(argv)
    if not Path(args.data_dir).is_dir():
        print(f"bench_eval: {args.data_dir}: no evaluation data there", file=sys.stderr)
        return 2
    out = Path(args.output or tempfile.mkdtemp(prefix="toonface-eval-")) / "report"
    from toonface.apps.cli import main as toonface_main

    argv2 = ["eval", args.data_dir, "-o", str(out), "--quiet", "--force"]
    if args.limit:
        argv2 += ["--limit", str(args.limit)]
    rc = toonface_main(argv2)
    if rc:
        return rc
    md = (out / "report.md").read_text()
    # print everything up to the per-image table
    print(md.split("## Per image")[0])
    print(f"full report: {out}/report.md, report.json, *.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``toonface batch`` throughput: portraits per minute with 1 and 2 local workers and with Ray
(2 actors on a private local Ray), against a fresh ``toonface make`` process per image.

    PYTHONPATH=src python bench/bench_batch.py [--images 8] [--repeats 3] [--rig] [--preview] [--template T]

Inputs: the first N portraits of ../shared/evaldata/real_300w_helen_test (else copies of the
sample portrait).  Options: ``--max-side 512``, ``--template builtin`` (see ``--template``) and,
unless ``--rig`` / ``--preview``, no rig and no preview (the rig's 2-10 s an item would swamp
the per-process costs this measures).  Each configuration runs ``--repeats`` times into a fresh OUT_DIR; the wall time includes
starting the workers (and Ray).  Printed: medians over the repeats of the wall time,
portraits per minute, wall seconds per portrait, and the median item time the workers report
(manifest ``seconds.total``); for ``make``, one process per image, run one after another.
Also the CPU seconds (user + system, this process and its reaped descendants) per portrait:
on a machine shared with other work the wall times mostly measure the others (with Linux's
scheduler autogroups, all the processes of one session share one session's CPU share, so more
local workers cannot win CPU from other sessions), the CPU time much less.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HELEN = REPO.parent / "shared" / "evaldata" / "real_300w_helen_test"


def machine() -> str:
    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), "?") if Path("/proc/cpuinfo").exists() else "?"
    return f"{os.cpu_count()} cores, {model}"


def inputs(folder: Path, n: int) -> list[Path]:
    folder.mkdir(parents=True)
    if HELEN.is_dir():
        # the smaller HELEN portraits first (all are downscaled to 512 px anyway)
        src = sorted(HELEN.glob("*.jpg"), key=lambda p: p.stat().st_size)[:n]
        for p in src:
            shutil.copy(p, folder / p.name)
    else:
        from PIL import Image

        import toonface

        img = toonface.sample_portrait(512)
        for i in range(n):
            Image.fromarray(img.pixels).save(folder / f"sample_{i}.png")
    return sorted(folder.iterdir())


def cpu_s() -> float:
    """User + system seconds of this process and of every reaped descendant (workers, make
    processes, Ray's processes once shut down)."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


def median_item_s(out: Path) -> float:
    recs = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines() if x.strip()]
    return statistics.median(r["seconds"]["total"] for r in recs if r["status"] == "done")


def run_batch(folder: Path, out: Path, engine: str, workers: int, options: dict) -> dict:
    import toonface

    t0 = time.perf_counter()
    s = toonface.batch(folder, out, engine=engine, workers=workers, retries=0, **options)
    wall = time.perf_counter() - t0
    assert s.ok and s.made == s.total, s.table()
    return {"wall": wall, "made": s.made, "item": median_item_s(out)}


def run_make_processes(images: list[Path], out: Path, cli: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    per = []
    for img in images:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "toonface", "make", str(img), "-o", str(out / img.stem), "-q", *cli],
                       check=True, env=env)
        per.append(time.perf_counter() - t0)
    return {"wall": sum(per), "made": len(images), "item": statistics.median(per)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rig", action="store_true", help="with the rig (make's default)")
    ap.add_argument("--preview", action="store_true", help="with preview.png (make's default)")
    ap.add_argument("--template", default="builtin", help="make's --template (default builtin)")
    ap.add_argument("--configs", default="make,local1,local2,ray2",
                    help="which of make, local1, local2, ray2 (comma-separated)")
    args = ap.parse_args(argv)

    import toonface

    options = {"max_side": 512, "rig": args.rig, "preview": args.preview, "template": args.template}
    cli = ["--max-side", "512", "--template", args.template]
    cli += ([] if args.rig else ["--no-rig"]) + ([] if args.preview else ["--no-preview"])
    configs = args.configs.split(",")
    if "ray2" in configs:
        try:
            import ray  # noqa: F401
        except ImportError:
            print("ray is not installed: skipping ray2 (pip install 'toonface[ray]')")
            configs.remove("ray2")
    results: dict[str, list[dict]] = {c: [] for c in configs}
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp = Path(tmp)
        os.environ.setdefault("TOONFACE_CACHE_DIR", str(tmp / "cache"))
        images = inputs(tmp / "in", args.images)
        toonface.make_avatar(images[0], max_side=512, rig=False, template=args.template)   # the template cache
        for r in range(args.repeats):
            for c in configs:
                out = tmp / f"out-{c}-{r}"
                c0 = cpu_s()
                if c == "make":
                    res = run_make_processes(images, out, cli)
                else:
                    engine, workers = ("ray", int(c[3:])) if c.startswith("ray") else ("local", int(c[5:]))
                    res = run_batch(tmp / "in", out, engine, workers, options)
                res["cpu"] = cpu_s() - c0
                results[c].append(res)
                print(f"  repeat {r + 1} {c:<7} {res['wall']:7.1f}s for {res['made']} "
                      f"({60 * res['made'] / res['wall']:5.1f}/min)", flush=True)
                shutil.rmtree(out, ignore_errors=True)
    label = {"make": "make, 1 process per image", "local1": "batch, local, 1 worker",
             "local2": "batch, local, 2 workers", "ray2": "batch, ray, 2 actors"}
    print(f"\ntoonface {toonface.__version__} batch on {args.images} portraits, max-side 512, "
          f"rig {'on' if args.rig else 'off'}, preview {'on' if args.preview else 'off'}; "
          f"medians of {args.repeats} repeats")
    print(f"machine: {machine()}  (os.getloadavg at the end: "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})")
    print(f"{'configuration':<28} {'wall s':>8} {'portraits/min':>14} {'wall s/portrait':>16} "
          f"{'item s (worker)':>16} {'CPU s/portrait':>15}")
    for c in configs:
        rs = results[c]
        wall = statistics.median(r["wall"] for r in rs)
        per_min = statistics.median(60 * r["made"] / r["wall"] for r in rs)
        per = statistics.median(r["wall"] / r["made"] for r in rs)
        item = statistics.median(r["item"] for r in rs)
        cpu = statistics.median(r["cpu"] / r["made"] for r in rs)
        print(f"{label[c]:<28} {wall:8.1f} {per_min:14.1f} {per:16.2f} {item:16.2f} {cpu:15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

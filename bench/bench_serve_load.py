"""``toonface serve`` under load: concurrent uploads on loopback, a server killed in the middle.

    PYTHONPATH=src python bench/bench_serve_load.py [--clients 20] [--workers 2] [--queue 8]
        [--size 512] [--no-rig] [--template NAME] [--restart-after 2] [--timeout 1800]

Starts ``toonface serve --port 0`` on a fresh --data folder, then CLIENTS threads upload the
sample portrait (SIZE px JPEG) at the same moment.  Each upload must be accepted (202) or refused
with 429/503; anything else is counted as an error.  The accepted jobs are polled until they end.
After RESTART_AFTER of them are done the server is killed with SIGKILL (no clean-up at all) and
started again on the same folder; every accepted job must still finish ("lost": accepted jobs
that are unknown afterwards or never end).  Prints accepted / refused / done / failed / lost,
the job times (run: started -> finished; turnaround: upload -> finished, queueing included;
p50 and p95), how many jobs were redone after the restart, and the peak RSS of the server
process and of the server with its workers (sampled from /proc every 0.2 s).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from PIL import Image

from toonface.io.samples import sample_portrait

REPO = Path(__file__).resolve().parents[1]


def rss_kb(pid: int, field: str = "VmRSS") -> int:
    """A process's resident set (VmRSS) or its peak so far (VmHWM), in kB; 0 when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except (OSError, ValueError, IndexError):
                pass
    return out


class Sampler(threading.Thread):
    """Peak RSS of the current server process, alone and with its children (the sum of their
    RSS at one moment, sampled every 0.2 s), and each process's own peak (VmHWM)."""

    def __init__(self):
        super().__init__(daemon=True)
        self.pid = None
        self.peak_server = self.peak_total = 0
        self.hwm: dict[int, int] = {}
        self.running = True

    def run(self):
        while self.running:
            if self.pid:
                own = rss_kb(self.pid)
                kids = children(self.pid)
                total = own + sum(rss_kb(c) for c in kids)
                self.peak_server = max(self.peak_server, own)
                self.peak_total = max(self.peak_total, total)
                for p in [self.pid, *kids]:
                    self.hwm[p] = max(self.hwm.get(p, 0), rss_kb(p, "VmHWM"))
            time.sleep(0.2)


def start_server(data: Path, args, log) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "toonface", "serve", "--port", "0", "--data", str(data),
                             "--workers", str(args.workers), "--queue", str(args.queue), "-q"],
                            stdout=subprocess.PIPE, stderr=log, env=env, text=True)
    line = proc.stdout.readline()
    m = re.search(r"http://[\d.]+:\d+", line)
    if not m:
        raise SystemExit(f"server did not start: {line!r}")
    threading.Thread(target=proc.stdout.read, daemon=True).start()
    url = m.group(0)
    end = time.monotonic() + 300
    while time.monotonic() < end:
        try:
            h = httpx.get(url + "/healthz", timeout=5).json()
            if h["workers_ready"] == h["workers"]:
                return proc, url
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.2)
    raise SystemExit("server not ready in 300 s")


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    values = sorted(values)
    k = (len(values) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(values) - 1)
    return values[lo] + (values[hi] - values[lo]) * (k - lo)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--queue", type=int, default=8)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--no-rig", action="store_true")
    ap.add_argument("--template", default=None, help="the jobs' template (default: the server's default)")
    ap.add_argument("--restart-after", type=int, default=2, help="kill and restart the server after N jobs are done (0: never)")
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--data", default=None, help="the server's --data (default: a new temporary folder)")
    args = ap.parse_args(argv)

    data = Path(args.data or tempfile.mkdtemp(prefix="toonface-serve-load-"))
    buf = io.BytesIO()
    Image.fromarray(sample_portrait(args.size).pixels).save(buf, format="JPEG", quality=90)
    photo = buf.getvalue()
    log = open(data.parent / f"{data.name}-server.log", "ab")
    load_before = os.getloadavg()
    sampler = Sampler()
    sampler.start()
    proc, url = start_server(data, args, log)
    sampler.pid = proc.pid
    servers = {proc.pid}

    answers: list[tuple[int, dict]] = [None] * args.clients
    barrier = threading.Barrier(args.clients)

    def client(i: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as c:
            barrier.wait()
            r = c.post("/api/avatars", files={"image": (f"p{i}.jpg", photo, "image/jpeg")},
                       data={"rig": "false" if args.no_rig else "true", **({"template": args.template} if args.template else {})})
            try:
                answers[i] = (r.status_code, r.json())
            except ValueError:
                answers[i] = (r.status_code, {"error": r.text[:200]})

    t0 = time.time()
    threads = [threading.Thread(target=client, args=(i,)) for i in range(args.clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    accepted = [body["id"] for code, body in answers if code == 202]
    refused = [code for code, _ in answers if code in (429, 503)]
    errors = [(code, body) for code, body in answers if code not in (202, 429, 503)]
    print(f"{args.clients} uploads: {len(accepted)} accepted, {len(refused)} refused (429/503), "
          f"{len(errors)} other answers {errors[:3]}", flush=True)

    final: dict[str, dict] = {}
    restarted_at = None
    end = time.monotonic() + args.timeout
    while len(final) < len(accepted) and time.monotonic() < end:
        for job_id in accepted:
            if job_id in final:
                continue
            try:
                r = httpx.get(f"{url}/api/avatars/{job_id}", timeout=10)
            except httpx.HTTPError:
                continue
            if r.status_code == 404:
                final[job_id] = {"status": "lost"}
            elif r.status_code == 200 and r.json()["status"] in ("done", "failed"):
                final[job_id] = r.json()
        done = sum(1 for v in final.values() if v["status"] == "done")
        if args.restart_after and restarted_at is None and done >= args.restart_after:
            restarted_at = time.time() - t0
            running = [j for j in accepted if j not in final]
            print(f"{done} done at {restarted_at:.1f} s: killing the server (SIGKILL) with {len(running)} "
                  "accepted jobs unfinished, restarting on the same --data", flush=True)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            proc, url = start_server(data, args, log)
            sampler.pid = proc.pid
            servers.add(proc.pid)
        time.sleep(0.5)
    wall = time.time() - t0
    health = httpx.get(url + "/healthz", timeout=10).json()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    sampler.running = False
    load_after = os.getloadavg()

    views = [v for v in final.values() if v["status"] in ("done", "failed")]
    done = [v for v in views if v["status"] == "done"]
    failed = [v for v in views if v["status"] == "failed"]
    lost = len(accepted) - len(views)
    run = [v["finished"] - v["started"] for v in done if v.get("started")]
    turnaround = [v["finished"] - v["created"] for v in done]
    redone = sum(1 for v in done if v["attempts"] > 1)
    result = {
        "clients": args.clients, "workers": args.workers, "queue": args.queue, "rig": not args.no_rig,
        "template": args.template or "(server default)",
        "size": args.size, "accepted": len(accepted), "refused_429_503": len(refused), "other_answers": len(errors),
        "done": len(done), "failed": len(failed), "lost": lost, "redone_after_restart": redone,
        "restart_at_s": None if restarted_at is None else round(restarted_at, 1),
        "recovered": health.get("recovered"),
        "run_s_p50": round(pct(run, 0.5), 2), "run_s_p95": round(pct(run, 0.95), 2),
        "turnaround_s_p50": round(pct(turnaround, 0.5), 2), "turnaround_s_p95": round(pct(turnaround, 0.95), 2),
        "wall_s": round(wall, 1), "peak_rss_server_mb": round(sampler.peak_server / 1024),
        "peak_rss_server_and_workers_mb": round(sampler.peak_total / 1024),
        "peak_rss_per_worker_mb": sorted(round(v / 1024) for p, v in sampler.hwm.items() if p not in servers),
        "load_average_before": [round(x, 2) for x in load_before], "load_average_after": [round(x, 2) for x in load_after],
        "failures": [v["error"] for v in failed][:5],
    }
    print(json.dumps(result, indent=1))
    return 0 if lost == 0 and not errors and not failed else 1


if __name__ == "__main__":
    sys.exit(main())

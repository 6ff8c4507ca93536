"""``toonface serve``: the web page and HTTP API on uvicorn.

This module imports neither FastAPI nor uvicorn at load time, so the rest of the command line
works without the ``serve`` extra; ``toonface serve`` says what to install when they are missing.
The socket is bound here (``--port 0`` picks a free port) and the URL printed before uvicorn
builds the app from ``toonface.apps.serve.app:app_from_env`` with these settings.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import socket
import sys
from pathlib import Path

from toonface.apps.serve.settings import (
    ENV_VAR,
    JOB_TIMEOUT_RANGE,
    MAX_PIXELS,
    MAX_UPLOAD_MB,
    PIXELS_RANGE,
    QUEUE_RANGE,
    UPLOAD_MB_RANGE,
    WORKERS_RANGE,
    ServeSettings,
    default_data_dir,
)
from toonface.apps.validate import MAX_SIDE_RANGE, check_output, integer, real
from toonface.errors import ToonfaceError
from toonface.templates.registry import BODY_TEMPLATES, DEFAULT_TEMPLATE, TEMPLATES

PORT_RANGE = (0, 65535)
NEEDS = ("fastapi", "uvicorn", "multipart", "fastapi_offline")

EPILOG = """\
examples:
  toonface serve                          # http://127.0.0.1:8000/ : the page, the API, /docs
  toonface serve --port 0 --workers 2     # a free port (printed), two pipeline processes
  toonface serve --data /srv/toonface     # where jobs and results are kept (survive restarts)

API (all errors are JSON {"error": message}):
  POST   /api/avatars            multipart image [style template exaggerate body rig keep_expression]
                                 -> 202 {"id", "status_url"}; 413 too large, 415 not an image,
                                 400 bad option, 503 queue full
  GET    /api/avatars/ID         {"status": queued|running|done|failed, "progress", "stage",
                                  "error", "error_code", "files": {name: url}, ...}
  GET    /api/avatars/ID/FILE    avatar.glb, avatar.obj, preview.png, report.json, ...
                                 (a failed job's files answer its error_code: 422 face unusable)
  DELETE /api/avatars/ID         forget it (stops it when running)
  GET    /healthz                workers and queue

jobs live in DATA/<id>/ (job.json, the upload, result/); after a restart, jobs that were waiting
wait again and a job that was running is started again (once: a job running both times the
server died is marked failed, "server restarted"; Ctrl-C puts a running job back uncounted)
"""


def add_serve_command(sub) -> None:
    s = sub.add_parser("serve", help="the web page and HTTP API: upload a photo, watch it build, view and drive it",
                       description="Serve the toonface page and HTTP API (FastAPI on uvicorn). Nothing is "
                                   "fetched from the internet, by the server or by the page.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=integer(*PORT_RANGE, "PORT"), default=8000,
                   help="port (default 8000; 0 picks a free one)")
    s.add_argument("--data", metavar="DIR", default=None,
                   help=f"where jobs and results are kept (default {default_data_dir()})")
    s.add_argument("--workers", type=integer(*WORKERS_RANGE, "N"), default=1, metavar="N",
                   help="pipeline processes, each running one job at a time (default 1)")
    s.add_argument("--queue", type=integer(*QUEUE_RANGE, "N"), default=8, metavar="N",
                   help="jobs that may wait for a worker; more are refused with 503 (default 8)")
    s.add_argument("--max-upload-mb", type=real(*UPLOAD_MB_RANGE, "MB"), default=MAX_UPLOAD_MB, metavar="MB",
                   help=f"largest image file taken, 413 above (default {MAX_UPLOAD_MB:g})")
    s.add_argument("--max-pixels", type=integer(*PIXELS_RANGE, "N"), default=MAX_PIXELS, metavar="N",
                   help=f"largest image taken in width x height, 413 above (default {MAX_PIXELS:,})")
    s.add_argument("--max-side", type=integer(*MAX_SIDE_RANGE, "PX"), default=2048, metavar="PX",
                   help="downscale larger inputs to this longest side before fitting (default 2048)")
    s.add_argument("--job-timeout", type=real(*JOB_TIMEOUT_RANGE, "S"), default=900.0, metavar="S",
                   help="stop and fail a job running longer than this (default 900 s)")
    s.add_argument("--preload", action="append", metavar="TEMPLATE", type=_preload_spec,
                   help=f"a template each worker loads before it takes jobs (repeatable; default {DEFAULT_TEMPLATE}, "
                        "the default template); any other loads on its first job")
    s.add_argument("-q", "--quiet", action="store_true", help="print the URL and errors only (no request log)")
    s.set_defaults(func=cmd_serve, _parser=s)


def _preload_spec(text: str) -> str:
    """argparse ``type=``: a template the API offers (``builtin``, ``makehuman[:KIND]``)."""
    name, sep, kind = text.strip().lower().partition(":")
    entry = TEMPLATES.get(name)
    if entry is None or entry[1] is True or (sep and kind not in BODY_TEMPLATES.get(name, ())):
        raise argparse.ArgumentTypeError(f"{text!r}: not a template the server offers "
                                         f"({', '.join(n for n, e in TEMPLATES.items() if e[1] is not True)})")
    return text.strip().lower()


def cmd_serve(args: argparse.Namespace) -> int:
    missing = [m for m in NEEDS if importlib.util.find_spec(m) is None]
    if missing:
        raise ToonfaceError(f"toonface serve needs {', '.join(missing)}: pip install 'toonface[serve]'")
    import uvicorn

    data = Path(args.data) if args.data else default_data_dir()
    check_output(data, "dir")
    settings = ServeSettings(data_dir=str(data.resolve()), workers=args.workers, queue=args.queue,
                             max_upload_bytes=int(args.max_upload_mb * 1_000_000), max_pixels=args.max_pixels,
                             max_side=args.max_side, job_timeout_s=args.job_timeout,
                             preload=tuple(args.preload) if args.preload else None)
    try:
        sock = socket.create_server((args.host, args.port), family=socket.AF_INET6 if ":" in args.host else socket.AF_INET)
    except OSError as exc:
        raise ToonfaceError(f"--host {args.host} --port {args.port}: cannot listen ({exc.strerror or exc})") from exc
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    os.environ[ENV_VAR] = settings.to_env()
    print(f"toonface serve: http://{shown}:{port}/  (API docs /docs; data {settings.data_dir}; "
          f"{settings.workers} worker(s), queue {settings.queue}; Ctrl-C stops)", flush=True)
    config = uvicorn.Config("toonface.apps.serve.app:app_from_env", factory=True, log_level="warning" if args.quiet else "info",
                            access_log=not args.quiet, timeout_graceful_shutdown=5)
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    if not server.started:
        print("toonface serve: error: the server did not start (see above)", file=sys.stderr)
        return 1
    return 0

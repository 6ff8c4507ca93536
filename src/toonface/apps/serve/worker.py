"""One pipeline process of ``toonface serve`` (``python -m toonface.apps.serve.worker``).

The server starts each worker as a child process and speaks JSON lines with it:

* tasks on the worker's stdin: ``{"id", "input", "name", "outdir", "options": {...}}``;
* events on its stdout: ``{"event": "ready", "pid", "warmup_s", "warmup_error"}``, then per task
  ``{"event": "progress", "id", "stage", "progress"}`` (0..1, as each stage starts),
  ``{"event": "done", "id", "warnings", "timings_s"}`` or
  ``{"event": "failed", "id", "error", "code"}``.  ``code`` is the HTTP status that the job's
  files answer with: 422 for a face the pipeline could not use, 415 for an input it could not
  decode, 400 for options, 500 for anything unexpected (the traceback goes to stderr).

The models (MediaPipe's landmarker and segmenter, and the templates given as ``--preload=SPEC``,
by default the default template) are loaded once, when the worker starts, before it says it is
ready; another template is loaded on its first job and kept.  The protocol has its own copy of stdout; fd 1
itself is pointed at stderr so that a native library printing cannot corrupt it.  When stdin
closes (the server is gone, however it died) the worker exits at once: nothing is left running.
SIGINT is ignored (a Ctrl-C in the terminal reaches the whole process group; the server stops
its workers itself).
"""
from __future__ import annotations

import json
import os
import queue
import signal
import sys
import threading
import time
import traceback
from dataclasses import replace
from pathlib import Path

from toonface.errors import InputNotFoundError, InvalidImageError, NoFaceError, TemplateError, ToonfaceError
from toonface.io.files import atomic_write_bytes
from toonface.io.image import load_image
from toonface.io.samples import sample_portrait
from toonface.landmarks.detect import detect_face
from toonface.pipeline import STAGES, Options, make_avatar
from toonface.templates.registry import DEFAULT_TEMPLATE, get_template

#: rough share of a job's time per stage (the rig is ~90 % of a rigged job on the sample
#: portrait); a job without a rig leaves the rig out and spreads the rest
# each stage's rough share of a job (the MakeHuman bust, the default; progress only): a stage
# missing here counts DEFAULT_STAGE_WEIGHT, so a new pipeline stage cannot stop a worker
STAGE_WEIGHTS = {"load": 0.01, "detect": 0.05, "stylize": 0.04, "template": 0.01, "coarse": 0.05,
                 "fine": 0.02, "texture": 0.15, "rig": 0.35, "eyes": 0.03, "hair": 0.07, "export": 0.22}
DEFAULT_STAGE_WEIGHT = 0.02


def stage_starts(rig: bool) -> dict[str, float]:
    """Each stage's start as a fraction of the job (0 for load; the stages in pipeline order)."""
    weights = {k: (0.0 if k == "rig" and not rig else STAGE_WEIGHTS.get(k, DEFAULT_STAGE_WEIGHT))
               for k in (*STAGES, "export")}
    total = sum(weights.values())
    starts, acc = {}, 0.0
    for name in (*STAGES, "export"):
        starts[name] = round(acc / total, 4)
        acc += weights[name]
    return starts


def error_code(exc: BaseException) -> int:
    """The HTTP status a failed job's files answer with."""
    if isinstance(exc, NoFaceError):
        return 422
    if isinstance(exc, (InvalidImageError, InputNotFoundError)):
        return 415
    if isinstance(exc, TemplateError):
        return 400
    if isinstance(exc, ToonfaceError):
        return 422
    return 500


class Worker:
    def __init__(self, out, preload: tuple[str, ...] = (DEFAULT_TEMPLATE,)):
        self.out = out
        self.preload = preload
        self.lock = threading.Lock()

    def send(self, **event) -> None:
        with self.lock:
            self.out.write(json.dumps(event) + "\n")
            self.out.flush()

    def warm_up(self) -> None:
        """Load the models once: the landmarker and segmenter (by detecting the sample's face)
        and the preloaded templates (built into the cache on first use)."""
        t0 = time.perf_counter()
        problem = None
        try:
            detect_face(sample_portrait(256))
            for spec in self.preload:
                get_template(spec)
        except Exception as exc:  # every job will say what is wrong; the server reports it too
            problem = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        self.send(event="ready", pid=os.getpid(), warmup_s=round(time.perf_counter() - t0, 3), warmup_error=problem)

    def run(self, task: dict) -> None:
        job_id, path, name = task["id"], Path(task["input"]), task.get("name") or "upload"
        opt = task["options"]
        starts = stage_starts(bool(opt.get("rig", True)))

        def progress(stage: str, index: int, total: int) -> None:
            if index or stage == "export":
                self.send(event="progress", id=job_id, stage=stage, progress=starts.get(stage, 0.0))

        try:
            options = Options(style=opt.get("style", "toon"), exaggerate=float(opt.get("exaggerate", 0.5)),
                              rig=bool(opt.get("rig", True)), keep_expression=bool(opt.get("keep_expression", False)),
                              template=opt.get("template", DEFAULT_TEMPLATE), body=opt.get("body"),
                              max_side=int(task.get("max_side", 2048)))
            t0 = time.perf_counter()
            progress("load", 1, len(STAGES))
            try:
                loaded = load_image(str(path), max_side=options.max_side)
            except ToonfaceError as exc:   # name the upload, not the server's path
                raise type(exc)(str(exc).replace(str(path), name)) from exc
            loaded = replace(loaded, source=name)
            load_s = time.perf_counter() - t0
            avatar = make_avatar(loaded, options=options, progress=progress)
            avatar.report["timings_s"]["load"] = load_s
            progress("export", 0, 0)
            t0 = time.perf_counter()
            avatar.save(task["outdir"])
            avatar.report["timings_s"]["export"] = time.perf_counter() - t0
            atomic_write_bytes(Path(task["outdir"]) / "report.json", json.dumps(avatar.report, indent=1).encode())
        except Exception as exc:
            if not isinstance(exc, ToonfaceError):
                traceback.print_exc()
                message = f"internal error ({type(exc).__name__}: {exc})"
            else:
                message = str(exc)
            self.send(event="failed", id=job_id, error=message, code=error_code(exc))
            return
        self.send(event="done", id=job_id, warnings=list(avatar.report.get("warnings", [])),
                  timings_s={k: round(v, 3) for k, v in avatar.report["timings_s"].items()})


def _read_tasks(tasks: queue.Queue) -> None:
    """Tasks from stdin into ``tasks``; the end of stdin (the server gone) ends the process."""
    for line in sys.stdin:
        line = line.strip()
        if line:
            tasks.put(json.loads(line))
    os._exit(0)


def main() -> int:
    os.environ.setdefault("GLOG_minloglevel", "2")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    preload = tuple(a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--preload=")) or (DEFAULT_TEMPLATE,)
    worker = Worker(out, preload)
    tasks: queue.Queue = queue.Queue()
    threading.Thread(target=_read_tasks, args=(tasks,), daemon=True, name="tasks").start()
    worker.warm_up()
    while True:
        worker.run(tasks.get())


if __name__ == "__main__":
    sys.exit(main())

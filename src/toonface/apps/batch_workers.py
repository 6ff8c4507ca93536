"""The workers of ``toonface batch``: what one worker does with one item, and the two engines
that run many workers, a local process pool and Ray actors.

A worker loads the models once (:func:`warm_up`: the face landmarker, the selfie segmenter, the
template and, for previews, the GL context; what ``pipeline`` caches per process) and then makes
one item at a time (:func:`run_item`: ``make_avatar`` and ``make_options.write_result``, the very
code of ``toonface make``).  The engines only move tasks and results; the driver
(``apps/batch.py``) decides what to run, writes the manifest and retries.

A *task* is a plain dict: ``id``, ``item`` (the output folder relative to OUT_DIR), ``input``
(the path), ``output`` (the folder to write), ``key``, ``attempt``.  A *result* is a plain dict:
``status`` (``done`` / ``failed``), ``error`` (``class``, ``message``, ``exit_code``) or None,
``transient`` (worth retrying in the same run: a crash, not a property of the input),
``seconds`` (per stage, ``export`` and ``total``), ``warnings``, ``worker``.
"""
from __future__ import annotations

import ctypes
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

import numpy as np

from toonface.apps.make_options import write_result
from toonface.errors import Interrupted, ToonfaceError
from toonface.io.files import atomic_output_dir, defer_signal
from toonface.io.image import load_image
from toonface.landmarks.detect import detect_faces, person_mask
from toonface.pipeline import Options, make_avatar
from toonface.render.gl import RenderUnavailable, get_context
from toonface.templates.registry import get_template, template_spec

#: a local worker asked to stop (Ctrl-C of the driver) gets this long before it is killed
STOP_GRACE_S = 10.0
#: the local Ray started without --ray-address: its object store (inputs and outputs in flight)
RAY_OBJECT_STORE_BYTES = 256 * 1024 * 1024

StartFn = Callable[[dict, str, int], None]          # (task, worker name, worker pid)
ResultFn = Callable[[dict, dict], "dict | None"]    # (task, result) -> a task to run again, or None


def options_of(settings: dict) -> tuple[Options, bool]:
    """The pipeline's Options and the preview flag from the settings dict the driver sends."""
    fields = {k: v for k, v in settings.items() if k != "preview"}
    return Options(**fields), bool(settings.get("preview", True))


def warm_up(settings: dict) -> float:
    """Load what every item needs once per worker process; returns the seconds it took.
    Errors are the usual ones (a bad model file: ModelFileError, a bad template: TemplateError)."""
    t0 = time.perf_counter()
    opt, preview = options_of(settings)
    blank = load_image(np.full((64, 64, 3), 128, np.uint8))
    detect_faces(blank, opt.landmarker_model)            # the landmarker, created and run once
    if opt.person_mask:
        person_mask(blank.pixels, opt.segmenter_model)
    get_template(template_spec(opt.template, opt.body))  # the template and its cached factorisations
    if preview:
        try:
            get_context()
        except RenderUnavailable:
            pass    # each item's report then says that preview.png was not written
    return time.perf_counter() - t0


def error_info(exc: BaseException) -> dict:
    return {"class": type(exc).__name__, "message": str(exc) or type(exc).__name__,
            "exit_code": getattr(exc, "exit_code", 1)}


def run_item(task: dict, settings: dict, worker: str, source=None, outdir: Path | None = None) -> dict:
    """Make one item: the avatar of ``source`` (default: the task's input path) written to
    ``outdir`` (default: the task's output folder) as ``make`` writes it, report.json carrying
    ``batch`` (key, item, attempt).  Never raises for a bad item: the result says what failed;
    a ToonfaceError (the input's own problem: not an image, no face) is final, anything else
    (a bug, memory) is ``transient``."""
    t0 = time.perf_counter()
    opt, preview = options_of(settings)
    result = {"status": "failed", "error": None, "transient": False, "seconds": {}, "warnings": [], "worker": worker}
    try:
        avatar = make_avatar(task["input"] if source is None else source, options=opt)
        avatar.report["input"]["source"] = task["input"]
        avatar.report["batch"] = {"key": task["key"], "item": task["item"], "attempt": task["attempt"]}
        write_result(avatar, task["output"] if outdir is None else outdir, preview=preview)
        result.update(status="done", warnings=list(avatar.report.get("warnings", [])))
        result["seconds"] = {k: round(v, 4) for k, v in avatar.report["timings_s"].items()}
    except ToonfaceError as exc:
        result["error"] = error_info(exc)
        if source is not None:   # the image came as bytes: name the input in the message
            result["error"]["message"] = result["error"]["message"].replace("<bytes>", task["input"])
    except Exception as exc:  # noqa: BLE001 - a worker must survive any one item
        result["error"] = error_info(exc)
        result["error"]["traceback"] = traceback.format_exc(limit=8)
        result["transient"] = True
    result["seconds"]["total"] = round(time.perf_counter() - t0, 4)
    return result


def worker_died(task: dict, worker: str, how: str) -> dict:
    """The result of an item whose worker died while making it (retried: a crash, not the input)."""
    return {"status": "failed", "transient": True, "seconds": {}, "warnings": [], "worker": worker,
            "error": {"class": "WorkerDied", "message": f"worker {worker} {how} while making this item",
                      "exit_code": 1}}


# --------------------------------------------------------------------------- local engine
def _die_with_parent(parent: int) -> None:
    """Have the kernel kill this worker when the driver dies (Linux PR_SET_PDEATHSIG), so a
    SIGKILLed driver leaves no worker finishing items nobody records; elsewhere a thread
    watches the parent."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0:   # 1 = PR_SET_PDEATHSIG
            if os.getppid() != parent:                         # the driver died before prctl
                os._exit(1)
            return
    except (OSError, AttributeError):
        pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _on_term(signum, frame) -> None:
    """SIGTERM (the driver stopping) unwinds the item's atomic writers, which remove their
    temporaries; inside a commit it waits until the commit is done."""
    if defer_signal(signum):
        return
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Interrupted(signum, "terminated (SIGTERM)")


def local_worker_main(conn, name: str, settings: dict, parent: int) -> None:
    """A local worker process: warm up, say ``ready``, then make each task it receives."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C goes to the driver, which stops us
    signal.signal(signal.SIGTERM, _on_term)
    _die_with_parent(parent)
    try:
        try:
            seconds = warm_up(settings)
        except Exception as exc:  # noqa: BLE001 - the driver reports it
            conn.send(("init_failed", error_info(exc)))
            return
        conn.send(("ready", os.getpid(), seconds))
        while True:
            try:
                task = conn.recv()
            except (EOFError, OSError):
                return
            if task is None:
                return
            conn.send(("result", task["id"], run_item(task, settings, name)))
    except (Interrupted, BrokenPipeError, EOFError):
        return


@dataclass
class _Slot:
    name: str
    proc: multiprocessing.process.BaseProcess
    conn: object
    ready: bool = False
    task: dict | None = None


def _signal_name(exitcode: int | None) -> str:
    if exitcode is None:
        return "stopped"
    if exitcode < 0:
        try:
            return f"died with {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"died with signal {-exitcode}"
    return f"exited with code {exitcode}"


class WorkerStartError(ToonfaceError):
    """Workers could not start: the models or the template failed to load in them, or they
    kept dying before their first item.  Carries the exit code of the underlying error."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


def run_local(tasks: list[dict], settings: dict, workers: int, on_start: StartFn, on_result: ResultFn) -> int:
    """Run ``tasks`` on ``workers`` spawned processes that load the models once each; returns
    how many worker processes were started.  One task at a time per worker, so a worker that
    dies is known to have been making its task: that task gets :func:`worker_died` (the driver
    retries it) and the slot gets a fresh worker."""
    ctx = multiprocessing.get_context("spawn")
    queue = deque(tasks)
    slots: list[_Slot | None] = [None] * max(1, min(workers, len(tasks)))
    started = 0
    early_deaths = 0

    def spawn(i: int) -> None:
        nonlocal started
        name = f"local-{i + 1}" if started < len(slots) else f"local-{i + 1}.{started // len(slots)}"
        parent_end, child_end = ctx.Pipe()
        proc = ctx.Process(target=local_worker_main, args=(child_end, name, settings, os.getpid()),
                           name=f"toonface-batch {name}", daemon=True)
        proc.start()
        child_end.close()
        slots[i] = _Slot(name, proc, parent_end)
        started += 1

    def busy() -> bool:
        return any(s is not None and s.task is not None for s in slots)

    def handle(s: _Slot, msg) -> None:
        kind = msg[0]
        if kind == "ready":
            s.ready = True
        elif kind == "init_failed":
            info = msg[1]
            raise WorkerStartError(f"worker {s.name} could not load the models: {info['class']}: {info['message']}",
                                   info.get("exit_code", 1))
        elif kind == "result" and s.task is not None:
            task, s.task = s.task, None
            again = on_result(task, msg[2])
            if again is not None:
                queue.appendleft(again)

    try:
        for i in range(len(slots)):
            spawn(i)
        while queue or busy():
            if queue:       # a slot whose worker died gets a fresh one while there is work
                for i, s in enumerate(slots):
                    if s is None:
                        spawn(i)
            for s in slots:
                if s is not None and s.ready and s.task is None and queue:
                    s.task = queue.popleft()
                    s.conn.send(s.task)
                    on_start(s.task, s.name, s.proc.pid)
            live = [s for s in slots if s is not None]
            ready = wait([s.conn for s in live] + [s.proc.sentinel for s in live], timeout=1.0)
            for i, s in enumerate(slots):
                if s is None:
                    continue
                dead = s.proc.sentinel in ready
                try:
                    while (s.conn in ready or dead) and s.conn.poll():
                        handle(s, s.conn.recv())
                        if not dead:
                            break
                except (EOFError, OSError):
                    dead = True
                if not dead:
                    continue
                s.proc.join(1.0)
                how = _signal_name(s.proc.exitcode)
                s.conn.close()
                slots[i] = None
                if s.task is not None:
                    again = on_result(s.task, worker_died(s.task, s.name, how))
                    if again is not None:
                        queue.appendleft(again)
                elif not s.ready:
                    early_deaths += 1
                    if early_deaths > 2 * len(slots):
                        raise WorkerStartError(f"workers keep dying before their first item (last: {s.name} {how})")
        return started
    finally:
        _stop_local(slots)


def _stop_local(slots: list[_Slot | None]) -> None:
    """Idle workers are told to stop; busy ones (Ctrl-C) get SIGTERM, which removes their
    temporaries; whatever still runs after :data:`STOP_GRACE_S` is killed."""
    live = [s for s in slots if s is not None]
    for s in live:
        try:
            if s.task is None and s.ready:
                s.conn.send(None)
            else:
                s.proc.terminate()
        except (OSError, ValueError):
            pass
    deadline = time.monotonic() + STOP_GRACE_S
    for s in live:
        s.proc.join(max(0.0, deadline - time.monotonic()))
        if s.proc.is_alive():
            s.proc.kill()
            s.proc.join(5.0)
        try:
            s.conn.close()
        except OSError:
            pass


# --------------------------------------------------------------------------- Ray engine
def import_ray():
    """The ``ray`` module, or ImportError saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError("the ray engine needs Ray: pip install 'toonface[ray]' "
                          f"(import ray failed: {exc})") from exc
    return ray


class RayWorker:
    """A Ray actor (``ray.remote`` is applied when the engine starts, so Ray stays optional):
    loads the models once, then makes items from their bytes and returns the files, so the
    driver writes every output and no node needs the driver's file system."""

    def __init__(self, name: str, settings: dict):
        os.environ.setdefault("GLOG_minloglevel", "2")
        self.settings = settings
        self.name = f"ray-{name}@{socket.gethostname()}"
        self.warm_s = warm_up(settings)

    def ready(self) -> tuple[str, int, float]:
        return self.name, os.getpid(), self.warm_s

    def run(self, task: dict, data: bytes) -> tuple[dict, dict[str, bytes]]:
        scratch = Path(tempfile.mkdtemp(prefix="toonface-batch-"))
        try:
            out = scratch / "out"
            result = run_item(task, self.settings, self.name, source=data, outdir=out)
            files = {p.name: p.read_bytes() for p in sorted(out.iterdir())} if result["status"] == "done" else {}
            return result, files
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def write_files(outdir: Path, files: dict[str, bytes]) -> None:
    """The driver's side of a Ray item: its files into ``outdir``, atomically (a temporary
    sibling folder renamed into place, as ``Avatar.save`` does)."""
    with atomic_output_dir(outdir) as tmp:
        for name, data in files.items():
            (tmp / Path(name).name).write_bytes(data)


def run_ray(tasks: list[dict], settings: dict, workers: int | None, address: str | None,
            on_start: StartFn, on_result: ResultFn) -> int:
    """Run ``tasks`` on Ray actors (one CPU each, models loaded once per actor); returns how
    many actors were started.  ``address``: join that cluster (``ray.init(address=...)``);
    None: start a private local Ray on 127.0.0.1 (no dashboard, a small object store, its logs
    in a temporary folder) with ``workers`` CPUs, shut down at the end.  A Ray already
    initialised in this process (the Python API) is used as it is and left running.  An actor
    that dies makes its item :func:`worker_died` and is replaced."""
    ray = import_ray()
    from ray.exceptions import GetTimeoutError, RayActorError, RayError

    own = not ray.is_initialized()
    scratch = None
    if own:
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False,
                      namespace="toonface-batch")
        if address:
            ray.init(address=address, **kwargs)
        else:
            scratch = tempfile.mkdtemp(prefix="toonface-ray-")
            ray.init(address="local", num_cpus=max(1, workers or os.cpu_count() or 1),
                     object_store_memory=RAY_OBJECT_STORE_BYTES, _temp_dir=scratch,
                     _node_ip_address="127.0.0.1", **kwargs)
    actor_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(RayWorker)
    actors: dict[int, object] = {}
    try:
        n = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        n = max(1, min(n, len(tasks)))
        queue = deque(tasks)
        names: dict[int, str] = {}
        idle: list[int] = []
        pending: dict[object, tuple[str, int, dict | None]] = {}   # ref -> (kind, slot, task)
        started = 0
        early_deaths = 0

        def spawn(i: int) -> None:
            nonlocal started
            names[i] = f"{i + 1}" if started < n else f"{i + 1}.{started // n}"
            actors[i] = actor_cls.remote(names[i], settings)
            pending[actors[i].ready.remote()] = ("ready", i, None)
            started += 1

        for i in range(n):
            spawn(i)
        dead: set[int] = set()
        while queue or any(kind == "run" for kind, _, _ in pending.values()):
            while queue and dead:   # an actor lost when there was nothing left to give it
                spawn(dead.pop())
            while idle and queue:
                i = idle.pop()
                task = queue.popleft()
                try:
                    data = Path(task["input"]).read_bytes()
                except OSError as exc:
                    idle.append(i)
                    again = on_result(task, {"status": "failed", "transient": False, "seconds": {}, "warnings": [],
                                             "worker": "driver", "error": error_info(exc)})
                    if again is not None:
                        queue.append(again)
                    continue
                pending[actors[i].run.remote(task, data)] = ("run", i, task)
                on_start(task, names[i], -1)
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                kind, i, task = pending.pop(ref)
                try:
                    value = ray.get(ref, timeout=60)
                except (RayActorError, RayError, GetTimeoutError) as exc:
                    ray.kill(actors[i], no_restart=True)
                    if kind == "ready":
                        early_deaths += 1
                        text = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
                        if early_deaths >= n:
                            raise WorkerStartError(f"Ray actors keep failing before their first item: {text}")
                    else:
                        again = on_result(task, worker_died(task, f"ray-{names[i]}", f"was lost ({type(exc).__name__})"))
                        if again is not None:
                            queue.appendleft(again)
                    if queue:
                        spawn(i)
                    else:
                        dead.add(i)
                    continue
                if kind == "ready":
                    names[i] = value[0]
                    idle.append(i)
                    continue
                result, files = value
                if result["status"] == "done":
                    try:
                        write_files(Path(task["output"]), files)
                    except ToonfaceError as exc:
                        result.update(status="failed", error=error_info(exc), transient=True)
                again = on_result(task, result)
                if again is not None:
                    queue.appendleft(again)
                idle.append(i)
        return started
    finally:
        for a in actors.values():
            try:
                ray.kill(a, no_restart=True)
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        if own:
            ray.shutdown()
            if scratch:
                shutil.rmtree(scratch, ignore_errors=True)
        sys.stdout.flush()

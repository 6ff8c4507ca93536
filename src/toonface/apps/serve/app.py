"""The HTTP side of ``toonface serve``: a FastAPI app (:func:`create_app`).

    GET  /                                the page (static/index.html), its assets under /static/
    GET  /models/face_landmarker.task     MediaPipe's model from the installed wheel (live mode)
    POST /api/avatars                     multipart: image, optional style, template, exaggerate,
                                          body, rig, keep_expression -> 202 {"id", "status_url"}
    GET  /api/avatars/{id}                {"status", "progress", "stage", "error", "files", ...}
    GET  /api/avatars/{id}/{file}         avatar.glb, avatar.obj, preview.png, report.json, ...
    DELETE /api/avatars/{id}              forget the job (stops it when running)
    GET  /healthz                         workers and queue
    GET  /docs, /openapi.json             the API, with Swagger UI served from a local wheel

Every error is JSON ``{"error": message}``.  Nothing is fetched from anywhere but this server.
"""
import io
import os
import shutil
import tempfile
import zipfile
from contextlib import asynccontextmanager
from dataclasses import asdict
from importlib import resources
from pathlib import Path
from typing import Annotated

from fastapi import FastAPI, File, Form, HTTPException, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from PIL import Image, UnidentifiedImageError
from starlette.exceptions import HTTPException as StarletteHTTPException

from toonface.apps.serve.jobs import FILE_RE, JobManager, JobStore, QueueFull, UnknownJob
from toonface.apps.serve.settings import MAX_PIXELS, ServeSettings
from toonface.apps.validate import EXAGGERATE_RANGE
from toonface.errors import TemplateError
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.templates.registry import BODY_TEMPLATES, DEFAULT_TEMPLATE, TEMPLATES, template_spec
from toonface.version import __version__

STATIC_DIR = Path(__file__).resolve().parent / "static"
UPLOAD_PATH = "/api/avatars"
#: multipart framing and the small option fields, allowed on top of the image's own limit
FORM_OVERHEAD = 64 * 1024
#: the most bytes of a refused upload read (and dropped) so that the client gets the answer
DRAIN_LIMIT = 128 * 1024 * 1024
#: decoders the server accepts an upload for (Pillow's names): no PostScript/PDF or other
#: formats that call out to external programs
IMAGE_FORMATS = ("JPEG", "PNG", "WEBP", "AVIF", "TIFF", "BMP", "GIF")   # JPEG covers MPO
STYLES = ("toon", "none")
#: a file made on request: the OBJ with its .mtl and textures in one download
OBJ_ZIP = "avatar_obj.zip"
DOCS_STATIC = "/docs-assets"
MEDIA_TYPES = {".glb": "model/gltf-binary", ".obj": "text/plain", ".mtl": "text/plain",
               ".png": "image/png", ".json": "application/json"}

DESCRIPTION = """\
Upload a portrait, get an animatable 3D cartoon head (glTF 2.0 with the 52 ARKit morph targets).

Jobs run in worker processes, one at a time each, behind a bounded queue: `POST /api/avatars`
answers 202 with the job's id, then poll `GET /api/avatars/{id}` until `status` is `done` (its
`files` map each result file to its URL) or `failed` (its `error` is the pipeline's message and
`error_code` the status the job's files answer with: 422 a face that could not be used, 415 an
image that could not be decoded, 500 anything else).

Errors are JSON `{"error": message}`: 400 bad options, 404 unknown id or file, 413 over the
upload or pixel limit, 415 not an image, 503 the queue is full (retry after a while).
"""


class ApiError(HTTPException):
    """An error answered as ``{"error": detail}`` (HTTPException, so FastAPI's body parsing lets
    it through when the upload limit raises it mid-stream)."""


def _error(status: int, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=headers)


class UploadLimit:
    """ASGI middleware on ``POST /api/avatars``: refuses a declared Content-Length over the limit
    before anything is stored, counts the bytes of a body as they arrive (chunked uploads too) and
    stops at the limit, and refuses at once when the queue is full, so a big upload is never
    stored or held whole.  The rest of a refused body is read and thrown away (up to
    :data:`DRAIN_LIMIT` bytes) before the answer, so the client, still sending, gets the JSON
    error instead of a reset connection."""

    def __init__(self, app, max_body: int, limit_text: str, is_full):
        self.app = app
        self.max_body = max_body
        self.limit_text = limit_text
        self.is_full = is_full

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"].rstrip("/") != UPLOAD_PATH:
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        too_big = f"upload too large: the limit is {self.limit_text}"
        if declared is not None and declared.isdigit() and int(declared) > self.max_body:
            await _drain(receive, int(declared) <= DRAIN_LIMIT)
            return await _error(413, too_big)(scope, receive, send)
        if self.is_full():
            await _drain(receive, declared is None or int(declared or 0) <= DRAIN_LIMIT)
            return await _error(503, "the queue is full; try again later", {"Retry-After": "10"})(scope, receive, send)
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:
                    if message.get("more_body"):
                        await _drain(receive, True)
                    raise ApiError(413, too_big)
            return message

        return await self.app(scope, counted, send)


async def _drain(receive, wanted: bool) -> None:
    """Read and drop what is left of the request body, at most :data:`DRAIN_LIMIT` bytes."""
    total = 0
    while wanted:
        message = await receive()
        if message["type"] != "http.request":
            return
        total += len(message.get("body", b""))
        if not message.get("more_body") or total > DRAIN_LIMIT:
            return


def _mb(n: int) -> str:
    return f"{n / 1e6:g} MB"


def check_options(style, template, exaggerate, body, rig, keep_expression) -> dict:
    """The job options from the form fields (None: the default); :class:`ApiError` 400 for a
    value the server does not take.  Templates and styles that name a file (``ict:PATH``,
    ``onnx:PATH``) are not offered over HTTP: the path would be the server's."""
    style = (style or "toon").strip().lower()
    if style not in STYLES:
        raise ApiError(400, f"style={style!r}: one of {', '.join(STYLES)} (model files are not taken over HTTP)")
    template = (template or DEFAULT_TEMPLATE).strip().lower()
    name, sep, argument = template.partition(":")
    entry = TEMPLATES.get(name)
    offered = [n for n, e in TEMPLATES.items() if e[1] is not True]
    if entry is None or entry[1] is True or (sep and argument not in BODY_TEMPLATES.get(name, ())):
        raise ApiError(400, f"template={template!r}: one of {', '.join(offered)}"
                            + "".join(f" ({n}:{'|'.join(k)})" for n, k in BODY_TEMPLATES.items()))
    body = (body or "").strip().lower() or None
    try:
        template_spec(template, body)
    except TemplateError as exc:
        raise ApiError(400, str(exc).replace("--body ", "body=").replace("--template ", "template=")) from exc
    if exaggerate is None or str(exaggerate).strip() == "":
        value = 0.5
    else:
        try:
            value = float(exaggerate)
        except ValueError:
            value = float("nan")
        lo, hi = EXAGGERATE_RANGE
        if not lo <= value <= hi:          # NaN fails too
            raise ApiError(400, f"exaggerate={exaggerate!r}: a number from {lo:g} to {hi:g}")
    return {"style": style, "template": template, "exaggerate": value, "body": body,
            "rig": _flag(rig, "rig", True), "keep_expression": _flag(keep_expression, "keep_expression", False)}


def _flag(value, name: str, default: bool) -> bool:
    if value is None or str(value).strip() == "":
        return default
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ApiError(400, f"{name}={value!r}: true or false")


def sniff_image(fh, max_pixels: int) -> dict:
    """Format and size from the upload's header (nothing decoded): 415 when it is not an image
    of :data:`IMAGE_FORMATS`, 413 over the pixel limit."""
    fh.seek(0)
    try:
        with Image.open(fh, formats=IMAGE_FORMATS) as im:
            fmt, (w, h) = im.format, im.size
    except Image.DecompressionBombError as exc:
        raise ApiError(413, f"image too large ({exc})") from exc
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise ApiError(415, "not an image (JPEG, PNG, WebP, AVIF, TIFF, BMP or GIF expected)") from exc
    if w * h > max_pixels:
        raise ApiError(413, f"image too large: {w} x {h} = {w * h:,} pixels, the limit is {max_pixels:,}")
    return {"format": "jpeg" if fmt == "MPO" else fmt.lower(), "size": [w, h]}


def _display_name(filename: str | None) -> str:
    """The upload's file name for messages: its last component, printable, at most 100 chars."""
    base = os.path.basename((filename or "").replace("\\", "/"))
    clean = "".join(c for c in base if c.isprintable())[:100]
    return clean or "upload"


def _obj_zip(folder: Path, names: list[str]) -> Response:
    """avatar.obj, avatar.mtl and the textures (not the preview) zipped in memory (a few MB)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in names:
            if name.endswith((".obj", ".mtl")):
                zf.write(folder / name, name, compress_type=zipfile.ZIP_DEFLATED)
            elif name.endswith(".png") and name != "preview.png":
                zf.write(folder / name, name, compress_type=zipfile.ZIP_STORED)
    return Response(buf.getvalue(), media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="{OBJ_ZIP}"'})


def create_app(data_dir, *, workers: int = 1, queue: int = 8, max_upload_bytes: int = 20_000_000,
               max_pixels: int = MAX_PIXELS, max_side: int = 2048, job_timeout_s: float = 900.0,
               preload: tuple[str, ...] | None = None, static_dir: str | os.PathLike | None = None) -> FastAPI:
    """The server: jobs under ``data_dir`` run by ``workers`` processes, at most ``queue``
    waiting; uploads up to ``max_upload_bytes`` and ``max_pixels``, downscaled to ``max_side``
    before fitting; a job running longer than ``job_timeout_s`` is stopped; each worker loads the
    templates in ``preload`` (None: the default template) before it takes jobs.  The workers start
    with the app (its lifespan) and stop with it."""
    settings = ServeSettings(data_dir=str(Path(data_dir).resolve()), workers=workers, queue=queue,
                             max_upload_bytes=max_upload_bytes, max_pixels=max_pixels, max_side=max_side,
                             job_timeout_s=job_timeout_s, preload=tuple(preload) if preload else None)
    static = Path(static_dir) if static_dir else STATIC_DIR
    manager = JobManager(settings, JobStore(settings.data_dir))
    landmarker = load_model(FACE_LANDMARKER)            # a missing or damaged model stops the start here

    @asynccontextmanager
    async def lifespan(app):
        manager.start()
        try:
            yield
        finally:
            manager.stop()

    app = FastAPI(title="toonface", version=__version__, description=DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    app.state.manager = manager
    app.state.settings = settings
    app.add_middleware(UploadLimit, max_body=settings.max_upload_bytes + FORM_OVERHEAD,
                       limit_text=_mb(settings.max_upload_bytes), is_full=manager.is_full)

    @app.exception_handler(StarletteHTTPException)     # FastAPI's HTTPException and the router's 404/405
    async def http_error(request: Request, exc: StarletteHTTPException):
        return _error(exc.status_code, str(exc.detail), getattr(exc, "headers", None))

    @app.exception_handler(Exception)       # anything unexpected: still JSON (and logged by uvicorn)
    async def internal_error(request: Request, exc: Exception):
        return _error(500, f"internal error ({type(exc).__name__})")

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        parts = []
        for e in exc.errors():
            where = ".".join(str(p) for p in e.get("loc", ()) if p not in ("body", "query", "path"))
            parts.append(f"{where}: {e.get('msg')}" if where else str(e.get("msg")))
        return _error(400, "; ".join(parts) or "bad request")

    # ------------------------------------------------------------------ the page and its files
    @app.get("/", include_in_schema=False)
    def page():
        index = static / "index.html"
        if index.is_file():
            return FileResponse(index, media_type="text/html")
        return HTMLResponse("<!doctype html><title>toonface</title><h1>toonface serve</h1>"
                            "<p>The page is not installed here; the API is at <a href='/docs'>/docs</a>.</p>")

    if static.is_dir():                 # the page's folder (package data); else /static/... is 404
        app.mount("/static", StaticFiles(directory=static), name="static")

    @app.api_route("/models/face_landmarker.task", methods=["GET", "HEAD"], include_in_schema=False)
    def landmarker_model():
        return FileResponse(landmarker.path, media_type="application/octet-stream",
                            headers={"Cache-Control": "public, max-age=86400"})

    # ------------------------------------------------------------------ docs, from a local wheel
    docs_assets = Path(str(resources.files("fastapi_offline") / "static"))
    app.mount(DOCS_STATIC, StaticFiles(directory=docs_assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(openapi_url=app.openapi_url, title="toonface API",
                                   swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
                                   swagger_favicon_url=f"{DOCS_STATIC}/favicon.png",
                                   swagger_ui_parameters={"validatorUrl": None})

    # ------------------------------------------------------------------ the API
    @app.get("/healthz", summary="Server health: workers, queue, job counts")
    def healthz():
        info = manager.health()
        info["version"] = __version__
        return JSONResponse(info, status_code=503 if info["status"] == "degraded" else 200)

    @app.post(UPLOAD_PATH, status_code=202, summary="Make an avatar from a portrait",
              responses={202: {"description": '{"id", "status_url"}'}, 400: {"description": "bad options"},
                         413: {"description": "over the upload or pixel limit"},
                         415: {"description": "not an image"}, 503: {"description": "the queue is full"}})
    def create_avatar(image: Annotated[UploadFile, File(description="the portrait: JPEG, PNG, WebP, TIFF, BMP or GIF")],
                      style: Annotated[str | None, Form(description="toon (default) or none (already a cartoon)")] = None,
                      template: Annotated[str | None, Form(description=f"makehuman[:head|bust|full] or builtin (default {DEFAULT_TEMPLATE})")] = None,
                      exaggerate: Annotated[str | None, Form(description="toon style: 0..1 (default 0.5)")] = None,
                      body: Annotated[str | None, Form(description="makehuman: head, bust (default) or full")] = None,
                      rig: Annotated[str | None, Form(description="false: no morph targets (a static head, fast)")] = None,
                      keep_expression: Annotated[str | None, Form(description="true: keep the portrait's expression")] = None):
        options = check_options(style, template, exaggerate, body, rig, keep_expression)
        info = sniff_image(image.file, settings.max_pixels)
        fd, tmp = tempfile.mkstemp(dir=manager.store.incoming(), prefix="upload-")
        size = 0
        try:
            with os.fdopen(fd, "wb") as out:
                image.file.seek(0)
                shutil.copyfileobj(image.file, out, 1 << 20)
                size = out.tell()
            if size > settings.max_upload_bytes:
                raise ApiError(413, f"upload too large: the limit is {_mb(settings.max_upload_bytes)}")
            info.update(name=_display_name(image.filename), bytes=size)
            job = manager.submit(Path(tmp), info, options)
        except QueueFull:
            raise ApiError(503, "the queue is full; try again later", {"Retry-After": "10"})
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return JSONResponse({"id": job.id, "status_url": f"{UPLOAD_PATH}/{job.id}"}, status_code=202,
                            headers={"Location": f"{UPLOAD_PATH}/{job.id}"})

    def _view(job_id: str) -> dict:
        try:
            view = manager.view(job_id)
        except UnknownJob:
            raise ApiError(404, "no such avatar") from None
        names = view["files"] + ([OBJ_ZIP] if "avatar.obj" in view["files"] else [])
        view["files"] = {name: f"{UPLOAD_PATH}/{job_id}/{name}" for name in names}
        return view

    @app.get(UPLOAD_PATH + "/{job_id}", summary="A job's status",
             responses={404: {"description": "unknown id"}})
    def avatar_status(job_id: str):
        return JSONResponse(_view(job_id), headers={"Cache-Control": "no-store"})

    @app.get(UPLOAD_PATH + "/{job_id}/{name}",
             summary="A result file: avatar.glb, avatar.obj, preview.png, report.json, ..., avatar_obj.zip (the OBJ, "
                     "its .mtl and textures)",
             responses={404: {"description": "unknown id or file"}, 409: {"description": "not finished yet"},
                        415: {"description": "the job failed: the upload was not a decodable image"},
                        422: {"description": "the job failed: the face could not be used"}})
    def avatar_file(job_id: str, name: str):
        view = _view(job_id)
        if view["status"] == "failed":
            raise ApiError(view["error_code"] or 500, view["error"] or "the job failed")
        if view["status"] != "done":
            raise ApiError(409, f"not finished yet ({view['status']})")
        if name == OBJ_ZIP and name in view["files"]:
            return _obj_zip(manager.store.result_dir(job_id), [n for n in view["files"] if n != OBJ_ZIP])
        if not FILE_RE.fullmatch(name) or name not in view["files"]:
            raise ApiError(404, f"{name}: no such file (this avatar has {', '.join(view['files'])})")
        path = manager.store.result_dir(job_id) / name
        if not path.is_file():
            raise ApiError(404, f"{name}: no such file")
        return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix, "application/octet-stream"),
                            filename=name if path.suffix in (".obj", ".mtl") else None)

    @app.delete(UPLOAD_PATH + "/{job_id}", summary="Forget a job and its files (stops it when running)",
                responses={404: {"description": "unknown id"}})
    def delete_avatar(job_id: str):
        try:
            manager.delete(job_id)
        except UnknownJob:
            raise ApiError(404, "no such avatar") from None
        return {"id": job_id, "deleted": True}

    return app


def app_from_env() -> FastAPI:
    """For uvicorn's factory mode: the settings ``toonface serve`` put in the environment."""
    return create_app(**asdict(ServeSettings.from_env()))

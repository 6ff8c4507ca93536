"""What ``toonface serve`` is told (the command line's options), in one frozen record that the
CLI hands to the app factory through the environment (uvicorn builds the app from an import
string, so the settings travel as JSON in :data:`ENV_VAR`)."""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

ENV_VAR = "TOONFACE_SERVE_SETTINGS"

#: the upload limit's default (bytes of the image file), the pixel limit's (width x height)
MAX_UPLOAD_MB = 20.0
MAX_PIXELS = 50_000_000
#: ranges of the numeric options (both ends allowed), quoted by the CLI's checks and help
WORKERS_RANGE = (1, 64)
QUEUE_RANGE = (1, 10_000)
UPLOAD_MB_RANGE = (0.001, 1024.0)
PIXELS_RANGE = (1024, 200_000_000)     # io/image.MAX_PIXELS is the decoder's own ceiling
JOB_TIMEOUT_RANGE = (1.0, 86_400.0)
#: how often a job may be started before a restart gives up on it (a job that was running each
#: time the server died is not started a third time: it may be what kills the server)
MAX_ATTEMPTS = 2


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/toonface/serve``, else ``~/.local/share/toonface/serve``."""
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "toonface" / "serve"


@dataclass(frozen=True)
class ServeSettings:
    """data_dir: jobs live in ``data_dir/<id>/``; workers: pipeline processes; queue: jobs that
    may wait for a worker (more are refused with 503); max_upload_bytes / max_pixels: the
    upload limits (413); max_side: inputs are downscaled to this longest side before fitting;
    job_timeout_s: a job running longer is stopped and failed; preload: the templates each worker
    loads before it takes jobs (None: the default template)."""

    data_dir: str
    workers: int = 1
    queue: int = 8
    max_upload_bytes: int = int(MAX_UPLOAD_MB * 1_000_000)
    max_pixels: int = MAX_PIXELS
    max_side: int = 2048
    job_timeout_s: float = 900.0
    preload: tuple[str, ...] | None = None

    def to_env(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_env(cls, environ=None) -> "ServeSettings":
        text = (environ if environ is not None else os.environ).get(ENV_VAR)
        if not text:
            raise RuntimeError(f"{ENV_VAR} is not set: start the server with `toonface serve`")
        data = json.loads(text)
        if data.get("preload") is not None:
            data["preload"] = tuple(data["preload"])
        return cls(**data)

"""Shared fixtures: paths to ../shared data, and one sample avatar built once per session."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
EVALDATA = SHARED / "evaldata"


def require(path: Path) -> Path:
    """The path, or a loud skip naming it when ../shared does not hold it."""
    if not path.exists():
        pytest.skip(f"{path} is absent (the ../shared evaluation data is not on this machine)")
    return path


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Build the template into a per-run cache so tests never depend on ~/.cache state."""
    if "TOONFACE_CACHE_DIR" not in os.environ:
        os.environ["TOONFACE_CACHE_DIR"] = str(tmp_path_factory.mktemp("toonface-cache"))
    yield


@pytest.fixture(scope="session")
def builtin_model():
    from toonface.templates.builtin.mesh import builtin_template

    return builtin_template()


@pytest.fixture(scope="session")
def sample_avatar():
    """The built-in (face-only) template's avatar of the sample portrait (the MakeHuman
    avatars are built by their own modules' fixtures, e.g. tests/test_hair.py's)."""
    import toonface

    return toonface.make_avatar(toonface.sample_portrait(512), template="builtin")


def read_xy_txt(path: Path) -> np.ndarray:
    return np.loadtxt(path, dtype=np.float64).reshape(-1, 2)


VALIDATOR_DIR = REPO / "tools" / "gltf-validator"


def validator_command() -> list[str]:
    """The Khronos glTF validator's command (tools/gltf-validator, which `make test` installs);
    a loud skip naming what is missing, a failure under CI."""
    node = shutil.which("node")
    missing = []
    if node is None:
        missing.append("`node` is not on PATH")
    if not (VALIDATOR_DIR / "node_modules" / "gltf-validator").is_dir():
        missing.append(f"{VALIDATOR_DIR / 'node_modules'} is missing (run `npm ci` in {VALIDATOR_DIR})")
    if missing:
        missing_tool("Khronos glTF validator unavailable: " + "; ".join(missing))
    return [node, str(VALIDATOR_DIR / "validate.mjs")]


def khronos_report(path, timeout: float = 300) -> dict:
    """The validator's JSON report on the glb at ``path``."""
    proc = subprocess.run(validator_command() + [str(path)], capture_output=True, text=True, timeout=timeout)
    assert proc.stdout, proc.stderr
    return json.loads(proc.stdout)


def missing_tool(reason: str) -> None:
    """A tool `make test` installs is absent: a loud skip here, a failure under CI (CI runs
    `make test`, so there it means a missing install step)."""
    if os.environ.get("CI"):
        pytest.fail(reason + " (CI is set, so this is an error, not a skip)")
    pytest.skip(reason)


def render_available() -> bool:
    """Whether an OpenGL 3.3 context (EGL) can be had for rendering."""
    from toonface.render.gl import RenderUnavailable, get_context

    try:
        get_context()
        return True
    except RenderUnavailable:
        return False


needs_gl = pytest.mark.skipif(not render_available(), reason="no OpenGL 3.3 context (EGL) for rendering")

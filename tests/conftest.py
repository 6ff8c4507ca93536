"""Shared fixtures: paths to ../shared data, and one sample avatar built once per session."""
from __future__ import annotations

import os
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
    import toonface

    return toonface.make_avatar(toonface.sample_portrait(512))


def read_xy_txt(path: Path) -> np.ndarray:
    return np.loadtxt(path, dtype=np.float64).reshape(-1, 2)

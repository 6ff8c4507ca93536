"""The toonface command line: outputs, exit codes, bad input, --quiet, --help."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from toonface.apps.cli import main
from toonface.errors import InputNotFoundError, InvalidImageError, NoFaceError, OutputError

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args):
    """Run ``python -m toonface`` in a subprocess (real exit code, real streams)."""
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    return subprocess.run([sys.executable, "-m", "toonface", *args], capture_output=True, text=True, env=env, timeout=300)


def test_help_teaches():
    r = run_cli("make", "--help")
    assert r.returncode == 0
    assert "toonface make portrait.jpg -o out/" in r.stdout and "exit codes" in r.stdout
    r = run_cli("--help")
    assert r.returncode == 0 and "make" in r.stdout


def test_make_sample_writes_outputs(tmp_path):
    out = tmp_path / "out"
    r = run_cli("make", "--sample", "--sample-size", "512", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout
    report = json.loads((out / "report.json").read_text())
    assert "export" in report["timings_s"]
    assert (out / "avatar.glb").stat().st_size > 10000
    # a second run replaces an earlier result in place
    r = run_cli("make", "--sample", "--sample-size", "512", "-o", str(out), "--quiet", "--no-preview")
    assert r.returncode == 0 and r.stdout == "" and r.stderr == ""
    assert not (out / "preview.png").exists()


@pytest.mark.parametrize("case, code", [
    ("missing", InputNotFoundError.exit_code),
    ("empty", InvalidImageError.exit_code),
    ("text", InvalidImageError.exit_code),
    ("truncated", InvalidImageError.exit_code),
    ("noface", NoFaceError.exit_code),
])
def test_bad_input_exit_codes_and_no_partial_output(tmp_path, capsys, case, code):
    path = tmp_path / f"{case}.jpg"
    if case == "empty":
        path.write_bytes(b"")
    elif case == "text":
        path.write_text("hello, I am not a picture\n")
    elif case == "truncated":
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (300, 300, 3), dtype=np.uint8)).save(path, quality=95)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case == "noface":
        Image.fromarray(np.full((300, 300, 3), 90, np.uint8)).save(path)
    out = tmp_path / "out"
    rc = main(["make", str(path), "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == code
    assert path.name in err and err.startswith("toonface: error:")
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_refuses_to_clobber_foreign_folder(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    rc = main(["make", "--sample", "--sample-size", "512", "-o", str(out), "--quiet"])
    assert rc == OutputError.exit_code
    assert "--force" in capsys.readouterr().err
    assert (out / "thesis.tex").read_text() == "precious"


def test_usage_error_is_exit_2():
    r = run_cli("make", "-o")
    assert r.returncode == 2

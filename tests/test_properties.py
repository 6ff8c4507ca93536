"""Property-based tests (hypothesis) of the readers and checks that take untrusted input: the
weights readers, the glb reader, the option validation and the pose weights.  Each must either
give a sound result or raise its own error, never anything else."""
from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hardening_helpers import tiny_avatar, write_tiny_glb  # noqa: E402
from hypothesis import (  # noqa: E402
    HealthCheck,
    given,
    settings,
    strategies as st,  # noqa: E402
)

from toonface.apps.animate import read_weights  # noqa: E402
from toonface.apps.cli import build_parser  # noqa: E402
from toonface.apps.validate import FPS_RANGE, integer, real  # noqa: E402
from toonface.avatar_import import load_glb  # noqa: E402
from toonface.errors import InputNotFoundError, InvalidAvatarError, InvalidWeightsError  # noqa: E402
from toonface.landmarks.topology import ARKIT_NAMES  # noqa: E402

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])


def _check_weights_result(result) -> None:
    names, w, fps = result
    assert w.ndim == 2 and w.shape[1] == len(names) and len(w) >= 1
    assert np.isfinite(w).all()
    arkit = [j for j, n in enumerate(names) if n in ARKIT_NAMES]
    assert ((w[:, arkit] >= 0) & (w[:, arkit] <= 1)).all()
    assert fps is None or FPS_RANGE[0] <= fps <= FPS_RANGE[1] + 1e-3


def _read(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return read_weights(path)
        except InvalidWeightsError:
            return None


NAMES = st.sampled_from(["jawOpen", "eyeBlinkLeft", "headYaw", "time", "frame", "_neutral", "jawOpn", "", "fps"])
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30), st.booleans(),
                    st.none(), st.text(max_size=5))
JSON_VALUES = st.recursive(NUMBERS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                            st.dictionaries(NAMES, inner, max_size=4)), max_leaves=20)


@FAST
@given(text=st.text(max_size=300))
def test_any_text_as_csv_or_json(tmp_path_factory, text):
    folder = tmp_path_factory.mktemp("w")
    for name in ("w.csv", "w.json"):
        p = folder / name
        p.write_text(text, encoding="utf-8", errors="surrogatepass") if "\ud800" not in text else p.write_text("x")
        result = _read(p)
        if result is not None:
            _check_weights_result(result)


@FAST
@given(data=st.one_of(JSON_VALUES, st.lists(st.dictionaries(NAMES, NUMBERS, max_size=5), max_size=6),
                      st.fixed_dictionaries({"fps": NUMBERS, "frames": st.lists(st.dictionaries(NAMES, NUMBERS,
                                                                                               max_size=4), max_size=5)})))
def test_any_json_structure(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("w") / "w.json"
    p.write_text(json.dumps(data, allow_nan=True))
    result = _read(p)
    if result is not None:
        _check_weights_result(result)


@FAST
@given(header=st.lists(NAMES, min_size=1, max_size=4),
       rows=st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                        st.sampled_from(["", "nan", "1e400", "abc", "-0", "0x1"])),
                              min_size=0, max_size=5), max_size=5))
def test_any_csv_table(tmp_path_factory, header, rows):
    p = tmp_path_factory.mktemp("w") / "w.csv"
    p.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    result = _read(p)
    if result is not None:
        _check_weights_result(result)


@pytest.fixture(scope="module")
def good_glb(tmp_path_factory) -> bytes:
    return write_tiny_glb(tmp_path_factory.mktemp("glb") / "a.glb").read_bytes()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.booleans(), st.floats(0, 1, exclude_max=True),
                                st.sampled_from(b'0123456789-,:{}[]" en')), min_size=1, max_size=6),
       cut=st.one_of(st.none(), st.floats(0, 1)))
def test_damaged_glb_is_invalid_avatar_or_loads(tmp_path_factory, good_glb, edits, cut):
    """Bytes changed in the JSON chunk (or anywhere), the file cut short: InvalidAvatarError or an avatar."""
    import struct

    data = bytearray(good_glb)
    json_len = struct.unpack_from("<I", good_glb, 12)[0]
    for in_json, where, byte in edits:
        at = 20 + int(where * json_len) if in_json else int(where * len(data))
        data[at] = byte
    if cut is not None:
        data = data[: int(cut * len(data))]
    p = tmp_path_factory.mktemp("glb") / "m.glb"
    p.write_bytes(bytes(data))
    try:
        avatar = load_glb(p)
    except (InvalidAvatarError, InputNotFoundError):
        return
    assert avatar.vertices.ndim == 2 and avatar.vertices.shape[1] == 3


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


def _with_json(glb: bytes, doc) -> bytes:
    import struct

    body = json.dumps(doc).encode()
    body += b" " * (-len(body) % 4)
    json_len = struct.unpack_from("<I", glb, 12)[0]
    rest = glb[20 + json_len:]
    return b"glTF" + struct.pack("<II", 2, 20 + len(body) + len(rest)) + struct.pack("<I", len(body)) + b"JSON" + body + rest


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(picks=st.lists(st.tuples(st.floats(0, 1, exclude_max=True),
                                st.sampled_from([None, -1, 0, 3, 10**12, -(10**12), 1.5, "x", True, [], {}, [0, 1],
                                                 {"x": 1}])), min_size=1, max_size=4))
def test_glb_with_any_field_replaced(tmp_path_factory, good_glb, picks):
    """One or more fields of the glTF JSON (counts, offsets, indices, whole objects) set to a wrong
    value or type: InvalidAvatarError or an avatar, nothing else."""
    import struct

    json_len = struct.unpack_from("<I", good_glb, 12)[0]
    doc = json.loads(good_glb[20: 20 + json_len])
    for where, value in picks:
        paths = [p for p in _paths(doc) if p]
        path = paths[int(where * len(paths))]
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        parent[path[-1]] = json.loads(json.dumps(value))  # a fresh copy: no shared lists
    p = tmp_path_factory.mktemp("glb") / "f.glb"
    p.write_bytes(_with_json(good_glb, doc))
    try:
        avatar = load_glb(p)
    except (InvalidAvatarError, InputNotFoundError):
        return
    assert avatar.vertices.ndim == 2 and avatar.vertices.shape[1] == 3


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(alphabet='{}[]":,0123456789.-eE truefalsnNI', max_size=200))
def test_glb_with_any_json_chunk(tmp_path_factory, good_glb, text):
    """The JSON chunk replaced by arbitrary bracket-and-number soup (a valid container around it)."""
    import struct

    body = text.encode()
    body += b" " * (-len(body) % 4)
    json_len = struct.unpack_from("<I", good_glb, 12)[0]
    rest = good_glb[20 + json_len:]
    out = b"glTF" + struct.pack("<II", 2, 12 + 8 + len(body) + len(rest)) + struct.pack("<I", len(body)) + b"JSON" + body + rest
    p = tmp_path_factory.mktemp("glb") / "j.glb"
    p.write_bytes(out)
    try:
        load_glb(p)
    except (InvalidAvatarError, InputNotFoundError):
        pass


@FAST
@given(text=st.one_of(st.text(max_size=12), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                      st.integers().map(str)))
def test_number_types_accept_only_finite_values_in_range(text):
    for parse, lo, hi in ((real(0.1, 1000.0, "FPS"), 0.1, 1000.0), (real(0.0, 1.0, lo_open=True), 0.0, 1.0)):
        try:
            v = parse(text)
        except argparse.ArgumentTypeError as exc:
            assert "allowed:" in str(exc)
            continue
        assert math.isfinite(v) and lo <= v <= hi
    try:
        n = integer(32, 16384)(text)
    except argparse.ArgumentTypeError as exc:
        assert "allowed: 32 <= N <= 16384" in str(exc)
    else:
        assert isinstance(n, int) and 32 <= n <= 16384


@FAST
@given(flag=st.sampled_from(["--fps", "--size", "--min-cutoff", "--beta", "--max-frames"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10**6, 10**7).map(str),
                       st.text(alphabet="0123456789.e-+naif", min_size=1, max_size=8)))
def test_animate_parser_gives_exit_2_or_a_sound_value(capsys, flag, value):
    parser = build_parser()
    try:
        args = parser.parse_args(["animate", "a.glb", "--video", "v.mp4", "-o", "o.mp4", f"{flag}={value}"])
    except SystemExit as exc:
        assert exc.code == 2
        assert f"argument {flag}" in capsys.readouterr().err
        return
    got = getattr(args, flag[2:].replace("-", "_"))
    assert math.isfinite(got)
    assert {"--fps": 0.1 <= got <= 1000, "--size": 16 <= got <= 4096, "--min-cutoff": 0 < got <= 1000,
            "--beta": 0 <= got <= 1000, "--max-frames": got >= 1}[flag]


@FAST
@given(values=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none(), st.booleans(),
                                 st.integers(-10**20, 10**20)), min_size=2, max_size=2),
       as_dict=st.booleans())
def test_pose_gives_finite_vertices_or_a_value_error(values, as_dict):
    a = tiny_avatar()
    weights = dict(zip(a.expression_names, values)) if as_dict else np.array(values, dtype=object)
    try:
        v = a.pose(weights)
    except ValueError as exc:
        assert any(n in str(exc) for n in a.expression_names) or "weights[" in str(exc)
        return
    assert np.isfinite(v).all()
    b = a.pose_batch(np.array([[float(x) for x in values]]))
    np.testing.assert_allclose(b[0], v, atol=1e-6)

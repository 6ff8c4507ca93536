"""The Avatar: a reconstructed head with its texture, eyeballs and rig, and how it is saved."""
from __future__ import annotations

import json
import math
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from toonface.io.files import atomic_output_dir
from toonface.io.gltf_write import write_glb
from toonface.io.image import encode_png
from toonface.io.obj_write import write_obj
from toonface.render.gl import RenderUnavailable, make_preview
from toonface.types import Eyeball, Hair, Pose, Skeleton, Skin, Texture


def _weight(value, label: str) -> float:
    """One expression weight as a float; ValueError naming ``label`` for a non-number or a
    non-finite number (NaN would turn every vertex into NaN)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        shown = "None" if value is None else f"{value!r} ({type(value).__name__})"
        raise ValueError(f"{label} is {shown}, not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{label} is {v}, not a finite number")
    return v


def _weights_numbers(weights, label: str) -> np.ndarray:
    """An array of weights as a real-number array (the caller's own when it already is one, no
    copy); ValueError for non-numbers (strings, None, bools, complex)."""
    arr = np.asarray(weights)
    if arr.dtype.kind == "O":
        flat = [_weight(v, f"{label}[{i}]") for i, v in enumerate(arr.reshape(-1))]
        return np.asarray(flat, np.float64).reshape(arr.shape)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{label} must hold numbers, got an array of {arr.dtype}")
    return arr


@dataclass
class Avatar:
    """A textured, animatable head in the model frame (metres, +y up, looking along +z).

    vertices : (n, 3) float, neutral face.
    faces : (f, 3) int.
    texture : per-vertex UVs and the texture image.
    eyeballs : the subject's left and right eyeballs.
    expressions : ARKit name -> (n, 3) float displacement (paper Eq. 13 basis B).
    camera : model -> camera similarity of the input image (``camera.to_camera(v)``).
    input_image : (h, w, 3) uint8, the working image the face was fitted to.
    landmarks68 : (68, 2) float, the final mesh's iBUG-68 points in input-image pixels.
    landmarks478 : (478, 2) float, the final mesh's MediaPipe points in input-image pixels.
    report : JSON-serialisable facts (timings, warnings, versions) written to report.json.
    skeleton, skin : a joint hierarchy and the mesh's skinning to it (full-avatar templates),
        or None (a face that is posed by morph targets alone).
    credits : the authors and licences of the data the avatar is made from (written into the
        glb's ``asset.copyright``); empty for the face-only templates.
    hair : the hair mesh over the scalp (issue 14; full-head templates), or None (bald, or a
        face mask); it has no morph targets and follows the head joint when skinned.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    texture: Texture
    eyeballs: tuple[Eyeball, ...]
    camera: Pose
    input_image: np.ndarray
    landmarks68: np.ndarray
    landmarks478: np.ndarray
    expressions: Mapping[str, np.ndarray] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)
    skeleton: Skeleton | None = None
    skin: Skin | None = None
    credits: tuple[str, ...] = ()
    hair: Hair | None = None

    def save(self, outdir: str | os.PathLike, *, preview: bool = True, overwrite: bool = True) -> Path:
        """Write avatar.glb, avatar.obj (+ .mtl, texture PNG), preview.png and report.json.

        Everything is written into a temporary sibling directory first and renamed into place,
        so ``outdir`` is either the complete result or untouched.
        """

        outdir = Path(outdir)
        with atomic_output_dir(outdir, overwrite) as tmp:
            write_glb(self, tmp / "avatar.glb")
            write_obj(self, tmp / "avatar.obj")
            report = dict(self.report)
            if preview:
                try:
                    (tmp / "preview.png").write_bytes(encode_png(make_preview(self)))
                except RenderUnavailable as exc:
                    report.setdefault("warnings", []).append(f"preview.png not written: {exc}")
            report["landmarks68"] = np.round(self.landmarks68, 3).tolist()
            report["landmarks478"] = np.round(self.landmarks478, 3).tolist()
            report["files"] = sorted(p.name for p in tmp.iterdir()) + ["report.json"]
            (tmp / "report.json").write_text(json.dumps(report, indent=1))
            self.report = report
        return outdir

    # -- animation (paper Eq. 13) ----------------------------------------------------------
    @property
    def expression_names(self) -> list[str]:
        return list(self.expressions)

    def _basis(self) -> np.ndarray:
        """(k, n*3) float32 dense expression basis (for batches), built once per expressions dict."""
        return self._rig_cache()["dense"]

    def _rig_cache(self) -> dict:
        """Per expressions dict: the rest shape and the dense basis, row-major for batches and
        transposed (vertex-major) for single poses, where a matrix-vector product over it is the
        fastest form on this CPU (measured against per-shape sparse updates)."""
        key = id(self.expressions), len(self.expressions), id(self.vertices)
        cached = self.__dict__.get("_rig")
        if cached is None or cached["key"] != key:
            names = self.expression_names
            dense = np.stack([np.asarray(self.expressions[n], np.float32).reshape(-1) for n in names]) \
                if names else np.zeros((0, self.vertices.size), np.float32)
            cached = {"key": key, "dense": dense, "dense_t": np.ascontiguousarray(dense.T),
                      "rest": self.vertices.astype(np.float32).reshape(-1)}
            self.__dict__["_rig"] = cached
        return cached

    def weights_array(self, weights: Mapping[str, float] | np.ndarray | None) -> np.ndarray:
        """Weights by ARKit name (unknown names are a KeyError) or as an array in
        ``expression_names`` order -> (k,) float32 clamped to [0, 1].  A weight that is not a
        finite number (NaN, infinity, None, a string) is a ValueError naming its expression."""
        names = self.expression_names
        if weights is None:
            return np.zeros(len(names), np.float32)
        if isinstance(weights, Mapping):
            index = {n: i for i, n in enumerate(names)}
            beta = np.zeros(len(names), np.float64)
            for name, w in weights.items():
                if name not in index:
                    raise KeyError(f"unknown expression name {name!r} (known: {', '.join(names[:5])}, ...)")
                # plain finite floats and ints (nearly every call) skip the full check and its label
                plain = (type(w) is float or type(w) is int) and math.isfinite(w)
                beta[index[name]] = w if plain else _weight(w, f"weight {name!r}")
        else:
            beta = _weights_numbers(weights, "weights").reshape(-1)
            if beta.shape[0] != len(names):
                raise ValueError(f"expected {len(names)} weights, got {beta.shape[0]}")
            if not np.isfinite(beta).all():
                bad = np.flatnonzero(~np.isfinite(beta))
                j = int(bad[0])
                raise ValueError(f"weights[{j}] ({names[j]!r}) is {beta[j]}, not a finite number "
                                 f"({bad.size} such value(s))")
        return np.clip(beta, 0.0, 1.0).astype(np.float32)

    def pose(self, weights: Mapping[str, float] | np.ndarray | None = None) -> np.ndarray:
        """(n, 3) float32 face vertices for expression weights: paper Eq. 13,
        ``S = S0 + B beta`` with ``beta`` clamped to [0, 1].

        weights : ARKit name -> weight, or an array in ``expression_names`` order.
        """
        rig = self._rig_cache()
        beta = self.weights_array(weights)
        if not rig["dense"].shape[0]:
            return rig["rest"].reshape(-1, 3).copy()
        return (rig["rest"] + rig["dense_t"] @ beta).reshape(-1, 3)

    def pose_batch(self, weights: np.ndarray) -> np.ndarray:
        """(m, k) weight rows -> (m, n, 3) float32 vertices (one matrix product for all rows)."""
        rig = self._rig_cache()
        names = self.expression_names
        w = _weights_numbers(weights, "weights")
        if w.ndim != 2 or w.shape[1] != len(names):
            raise ValueError(f"expected (m, {len(names)}) weights, got shape {w.shape}")
        if not np.isfinite(w).all():
            bad = np.argwhere(~np.isfinite(w))
            r, j = (int(x) for x in bad[0])
            raise ValueError(f"weights[{r}, {j}] (row {r}, {names[j]!r}) is {w[r, j]}, not a finite number "
                             f"({len(bad)} such value(s))")
        beta = np.clip(w, 0.0, 1.0).astype(np.float32)
        return (rig["rest"] + beta @ rig["dense"]).reshape(len(beta), -1, 3)

    def pose_eyes(self, weights: Mapping[str, float] | np.ndarray | None = None) -> list[np.ndarray]:
        """Each eyeball's (m, 3) vertices for the same weights (its eyeLook* morph targets)."""
        beta = dict(zip(self.expression_names, self.weights_array(weights)))
        out = []
        for eye in self.eyeballs:
            v = np.asarray(eye.vertices, np.float64).copy()
            for name, disp in eye.expressions.items():
                w = float(beta.get(name, 0.0))
                if w:
                    v += w * disp
            out.append(v)
        return out

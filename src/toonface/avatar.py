"""The Avatar: a reconstructed head with its texture, eyeballs and rig, and how it is saved."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import OutputError
from .types import Eyeball, Pose, Texture


def _apply_umask(folder: Path) -> None:
    """mkdtemp makes 0700 folders and 0600 files; give them the user's usual permissions."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(folder, 0o777 & ~umask)
    for p in folder.iterdir():
        os.chmod(p, 0o666 & ~umask)


@dataclass
class Avatar:
    """A textured, animatable head in the model frame (metres, +y up, looking along +z).

    vertices : (n, 3) float, neutral face.
    faces : (f, 3) int.
    texture : per-vertex UVs and the texture image.
    eyeballs : the subject's left and right eyeballs.
    expressions : ARKit name -> (n, 3) float displacement (paper Eq. 13 basis B).
    pose : model -> camera similarity of the input image.
    input_image : (h, w, 3) uint8, the working image the face was fitted to.
    landmarks68 : (68, 2) float, the final mesh's iBUG-68 points in input-image pixels.
    landmarks478 : (478, 2) float, the final mesh's MediaPipe points in input-image pixels.
    report : JSON-serialisable facts (timings, warnings, versions) written to report.json.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    texture: Texture
    eyeballs: tuple[Eyeball, ...]
    pose: Pose
    input_image: np.ndarray
    landmarks68: np.ndarray
    landmarks478: np.ndarray
    expressions: Mapping[str, np.ndarray] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)

    def save(self, outdir: str | os.PathLike, *, preview: bool = True, overwrite: bool = True) -> Path:
        """Write avatar.glb, avatar.obj (+ .mtl, texture PNG), preview.png and report.json.

        Everything is written into a temporary sibling directory first and renamed into place,
        so ``outdir`` is either the complete result or untouched.
        """
        from .export_gltf import write_glb
        from .export_obj import write_obj

        outdir = Path(outdir)
        parent = outdir.parent if str(outdir.parent) else Path(".")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.tmp-", dir=parent))
        except OSError as exc:
            raise OutputError(f"{outdir}: cannot create the output directory ({exc.strerror or exc})") from exc
        try:
            write_glb(self, tmp / "avatar.glb")
            write_obj(self, tmp / "avatar.obj")
            report = dict(self.report)
            if preview:
                from .render import RenderUnavailable, make_preview

                try:
                    img = make_preview(self)
                    from PIL import Image

                    Image.fromarray(img).save(tmp / "preview.png")
                except RenderUnavailable as exc:
                    report.setdefault("warnings", []).append(f"preview.png not written: {exc}")
            report["landmarks68"] = np.round(self.landmarks68, 3).tolist()
            report["landmarks478"] = np.round(self.landmarks478, 3).tolist()
            report["files"] = sorted(p.name for p in tmp.iterdir()) + ["report.json"]
            (tmp / "report.json").write_text(json.dumps(report, indent=1))
            self.report = report
            _apply_umask(tmp)
            if outdir.exists():
                if not overwrite:
                    raise OutputError(f"{outdir}: already exists (pass overwrite=True / --force)")
                old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old-", dir=parent))
                os.replace(outdir, old / "x")
                os.replace(tmp, outdir)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, outdir)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise OutputError(f"{outdir}: cannot write ({exc.strerror or exc})") from exc
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return outdir

    # -- animation -----------------------------------------------------------------
    @property
    def expression_names(self) -> list[str]:
        return list(self.expressions)

    def pose_vertices(self, weights: Mapping[str, float] | np.ndarray | None = None) -> np.ndarray:
        """Vertices for expression weights (paper Eq. 13: S = S0 + B beta), weights clamped to [0, 1].

        weights : ARKit name -> weight, or an array in ``expression_names`` order.
        """
        if weights is None or not self.expressions:
            return self.vertices.copy()
        names = self.expression_names
        if isinstance(weights, Mapping):
            unknown = set(weights) - set(names)
            if unknown:
                raise KeyError(f"unknown expression names: {sorted(unknown)}")
            beta = np.array([weights.get(n, 0.0) for n in names], dtype=np.float64)
        else:
            beta = np.asarray(weights, dtype=np.float64).reshape(-1)
            if beta.shape[0] != len(names):
                raise ValueError(f"expected {len(names)} weights, got {beta.shape[0]}")
        beta = np.clip(beta, 0.0, 1.0)
        basis = np.stack([self.expressions[n] for n in names])  # (k, n, 3)
        return self.vertices + np.tensordot(beta, basis, axes=1)

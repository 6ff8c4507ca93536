"""The tongue of the built-in head, appended to the face mesh after rigging (so export,
rendering and posing need nothing new).

It is made from the mouth cavity itself (template_builtin's ``mouth_bag``): its underside is
the cavity's floor drawn a little towards each ring's centre, its top a flatter copy of that
floor.  Every tongue vertex is a fixed linear combination of cavity vertices and every shape
moves it by the same combination of the cavity's displacements, so the tongue lies inside the
cavity in the rest face and follows it through every shape and mix of shapes (as long as the
cavity's rings stay convex).  tongueOut then slides it forward past the lips, the tip most.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toonface.templates.builtin.expressions import loop_arc
from toonface.types import FaceModel

TONGUE_RGB = (196, 92, 100)
FLOOR_INSET = 0.8       # underside: this share of the way from a ring's centre to its floor
TOP_FLATTEN = 0.5       # top: the underside's depth below the ring's centre, times this
N_ROWS = 7              # tongue rows, interpolated between the cavity's rings
TIP_RING = 0.8          # where the tip sits, in rings from the nearest the lips (0) to the deepest (2)
ROOT_RING = 1.7         # and the root (short of the tip of the cavity, whose fan is steep)
COLUMN_STEP = 2         # every how many floor vertices a tongue column is taken
SIDE_MARGIN = 0.15      # share of the floor arc left free at each lip corner (the slit is thin)
OUT_LENGTH = 0.60       # tongueOut: how far the tip moves forward (x mouth width)


@dataclass(frozen=True)
class Tongue:
    """vertices (m, 3) model frame, faces (g, 3) local indices, and each shape's (m, 3)
    displacement by ARKit name."""

    vertices: np.ndarray
    faces: np.ndarray
    expressions: dict[str, np.ndarray]


def _floor_grid(model: FaceModel) -> tuple[np.ndarray, np.ndarray]:
    """(rings (R, k) cavity vertex ids, columns (A,) positions along a ring of the lower arc,
    corner to corner under the lower lip)."""

    loop = list(model.parts["mouth_opening"])
    bag = np.asarray(model.parts["mouth_bag"])
    k = len(loop)
    rings = bag[: (len(bag) // k) * k].reshape(-1, k)
    arc = np.array([loop.index(v) for v in loop_arc(loop, 78, 308, 14)])
    margin = int(round(SIDE_MARGIN * (len(arc) - 1)))
    arc = arc[margin:len(arc) - margin]
    cols = arc[::COLUMN_STEP]
    if cols[-1] != arc[-1]:
        cols = np.append(cols, arc[-1])
    return rings, cols


def tongue_points(model: FaceModel, v: np.ndarray, grid: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The tongue's vertices for face vertices ``v`` (n, 3): linear in ``v`` (no constant),
    so applied to a displacement it gives the tongue's displacement.  Order: underside rows
    (root to tip) x columns, then the top's inner columns in the same rows.  ``grid``:
    ``_floor_grid(model)``, when the caller has it."""
    rings, cols = _floor_grid(model) if grid is None else grid
    centre = v[rings].mean(axis=1, keepdims=True)                     # (R, 1, 3)
    under = v[rings[:, cols]].copy()                                  # (R, A, 3)
    # drawn towards the ring's centre across the mouth, never in depth: the rings curve back
    # with the lip corners, and a pull in depth there would take the tongue out of the cavity
    under[..., :2] = centre[..., :2] + FLOOR_INSET * (under[..., :2] - centre[..., :2])
    # rows at fractional ring positions, from TIP_RING to ROOT_RING
    at = np.linspace(TIP_RING, ROOT_RING, N_ROWS)[::-1]
    i = np.minimum(at.astype(int), len(under) - 2)
    f = (at - i)[:, None, None]
    under = under[i] * (1 - f) + under[i + 1] * f                      # root first
    cy = (centre[i, 0, 1] * (1 - f[:, 0, 0]) + centre[i + 1, 0, 1] * f[:, 0, 0])
    top = under[:, 1:-1].copy()
    top[..., 1] = cy[:, None] + TOP_FLATTEN * (top[..., 1] - cy[:, None])
    return np.concatenate([under.reshape(-1, 3), top.reshape(-1, 3)])


def tongue_faces(model: FaceModel, grid: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Triangles of the closed tongue surface over ``tongue_points``' layout (outward winding
    is fixed by the caller from the signed volume)."""
    rings, cols = _floor_grid(model) if grid is None else grid
    n_rows, n_cols = N_ROWS, len(cols)
    under = np.arange(n_rows * n_cols).reshape(n_rows, n_cols)
    top = np.empty_like(under)
    top[:, [0, -1]] = under[:, [0, -1]]                 # the corners are shared
    top[:, 1:-1] = n_rows * n_cols + np.arange(n_rows * (n_cols - 2)).reshape(n_rows, n_cols - 2)
    faces = []

    def grid(g, flip):
        a, b, c, d = g[:-1, :-1], g[1:, :-1], g[1:, 1:], g[:-1, 1:]
        quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
        tris = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
        return tris[:, ::-1] if flip else tris

    faces.append(grid(under, False))
    faces.append(grid(top, True))
    for row, flip in ((0, True), (n_rows - 1, False)):         # root and tip caps
        strip = np.stack([under[row], top[row]])
        tris = grid(strip, flip)
        faces.append(tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])])
    return np.vstack(faces)


def build_tongue(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray]) -> Tongue:
    """The tongue for a rest face (n, 3) and its (n, 3) expression displacements."""
    grid = _floor_grid(model)
    verts = tongue_points(model, rest, grid)
    faces = tongue_faces(model, grid)
    p = verts[faces]
    if np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() < 0:
        faces = faces[:, ::-1].copy()
    width = float(np.ptp(rest[model.parts["mouth_opening"], 0]))
    z = verts[:, 2]
    t = (z - z.min()) / max(np.ptp(z), 1e-12)                    # 0 at the root, 1 at the tip
    shapes = {}
    for name, disp in expressions.items():
        d = tongue_points(model, disp, grid)
        if name == "tongueOut":
            d = d + np.column_stack([np.zeros(len(verts)), -0.05 * width * t,
                                     OUT_LENGTH * width * (0.35 + 0.65 * t)])
        shapes[name] = d
    return Tongue(verts, faces, shapes)


def append_tongue(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, expressions: dict[str, np.ndarray],
                  tongue: Tongue, tongue_uv: np.ndarray):
    """The face mesh with the tongue appended as a separate piece: vertices, faces, uv and
    expressions, all extended (the tongue's uv all point at its colour patch)."""
    n = len(vertices)
    out_v = np.vstack([vertices, tongue.vertices])
    out_f = np.vstack([faces, tongue.faces + n])
    out_uv = np.vstack([uv, np.tile(tongue_uv, (len(tongue.vertices), 1))])
    out_e = {k: np.vstack([d, tongue.expressions.get(k, np.zeros_like(tongue.vertices))]) for k, d in expressions.items()}
    return out_v, out_f, out_uv, out_e


def paint_tongue(tex: np.ndarray, patch: int = 16) -> np.ndarray:
    """Paint the tongue colour into the texture's bottom-right corner; returns its (2,) uv."""
    h, w = tex.shape[:2]
    tex[h - patch:, w - patch:] = TONGUE_RGB
    return np.array([(w - patch / 2) / w, (h - patch / 2) / h])

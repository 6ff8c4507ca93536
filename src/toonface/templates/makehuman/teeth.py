"""The MakeHuman rig's ``seat_teeth`` step: the teeth and the tongue sized to the fitted head, so
that no pose passes them through the skin; and its ``retreat_teeth`` step: a row of teeth moved
back within a shape alone that still pushes it into the lip.

The teeth, the gums and the tongue are rigid parts: the fine fit places them by one similarity
of the lips and the mouth's socket about them (fit/fine_head.py), and the face units move each
row as a whole (the lower teeth and the tongue with the jaw).  On a head whose jaw the fit made
narrower or shorter than MakeHuman's (a caricature's pointed chin), teeth of MakeHuman's size
reach the skin once the jaw moves: on caricature 20 the lower molars came out through the jaw's
sides with jawOpen (96 crossings), jawForward (51) and jawRight (48), and MakeHuman's own face
units cross on its mean head too (jawOpen with a smile 72, mouthRollUpper 52).

The step is a designed clearance: the rigid parts are scaled about their common centre by the
largest factor of :data:`SCALES` whose poses (contacts.py's ``pose_list``, tongueOut left out:
:data:`TONGUE_THROUGH_LIPS`) keep them off the visible skin; where none does, the one that
leaves the fewest crossings, if fewer than before.  Each row keeps its motion in every shape: the shape's best rigid motion of the
row (``rigid_motion``) is applied to the scaled row, plus what of the shape's motion of the row
was not rigid, scaled alike, so a factor of 1 changes nothing.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from toonface.geom.intersections import crossings_between, unique_edges
from toonface.templates.makehuman.lips import visible_faces
from toonface.types import FaceModel

ROWS = ("teeth_upper", "teeth_lower", "gums_tongue")   # the rigid parts, each moving as a whole
SCALES = (1.0, 0.95, 0.9, 0.85, 0.8, 0.75)              # the factors tried, largest first
REGION_M = 0.03          # visible skin within this of the rigid parts (at rest) is searched
# tongueOut's tongue comes out through lips MakeHuman's unit leaves shut: tongue.py's part_lips,
# run after this step, opens them and sizes the tongue alone where it must (sizing the teeth for
# it shrank them on faces whose other poses kept them whole)
TONGUE_THROUGH_LIPS = ("tongueOut",)
RETREATS_M = (0.0005, 0.001, 0.0015, 0.002, 0.003)   # back offsets retreat_teeth tries, smallest first


def rigid_motion(rest: np.ndarray, posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R (3, 3) and translation t (3,) best mapping the points ``rest`` (k, 3) onto
    ``posed`` (least squares, Kabsch): ``posed ~ rest @ R.T + t``."""
    ca, cb = rest.mean(axis=0), posed.mean(axis=0)
    u, _, vt = np.linalg.svd((rest - ca).T @ (posed - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cb - r @ ca


def scaled_rows(rest: np.ndarray, expressions: dict[str, np.ndarray], rows: list[np.ndarray],
                centre: np.ndarray, scale: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``rest`` with the rows (vertex ids) scaled by ``scale`` about ``centre``, and each shape's
    displacement of a row remade for it: its rigid motion of the row applied to the scaled row,
    plus its non-rigid rest scaled alike."""
    rest = np.array(rest, dtype=np.float64)
    out = dict(expressions)
    new_rows = [centre + scale * (rest[ids] - centre) for ids in rows]
    for name, disp in expressions.items():
        disp = np.asarray(disp, dtype=np.float64)
        changed = None
        for ids, new in zip(rows, new_rows):
            d = disp[ids]
            if not np.any(d):
                continue
            r, t = rigid_motion(rest[ids], rest[ids] + d)
            rigid = rest[ids] @ r.T + t - rest[ids]
            if changed is None:
                changed = disp.copy()
            changed[ids] = new @ r.T + t - new + scale * (d - rigid)
        if changed is not None:
            out[name] = changed.astype(np.asarray(expressions[name]).dtype)
    for ids, new in zip(rows, new_rows):
        rest[ids] = new
    return rest, out


class RigidSearch:
    """The rigid parts' rows (vertex ids with their welded representatives: a seam's copies move
    alike) and the search of their triangles against the visible skin within :data:`REGION_M`
    of them at ``rest`` (``geom.intersections.crossings_between``), built once per head.
    ``parts``: the rows searched (default :data:`ROWS`); ``around``: where they are when the
    skin about them is chosen (default ``rest``; the skin's own positions are ``rest``'s)."""

    def __init__(self, model: FaceModel, rest: np.ndarray, parts: tuple[str, ...] = ROWS,
                 around: np.ndarray | None = None):
        weld = model.weld if model.weld is not None else np.arange(len(model.vertices))
        self.names = [p for p in parts if p in model.parts]
        self.rows = [np.unique(np.concatenate([model.parts[p], weld[model.parts[p]]])) for p in self.names]
        self.rigid = np.zeros(len(rest), bool)
        if self.rows:
            self.rigid[np.concatenate(self.rows)] = True
        hard = weld[model.faces]
        self.hard = hard[self.rigid[hard].all(axis=1)]
        skin = visible_faces(model)
        if self.rows:
            at = rest if around is None else around
            lo, hi = at[self.rigid].min(axis=0) - REGION_M, at[self.rigid].max(axis=0) + REGION_M
            near = ((rest >= lo) & (rest <= hi)).all(axis=1) & ~self.rigid
            skin = skin[near[skin].all(axis=1)]
        self.skin = skin
        self.hard_edges, self.skin_edges = unique_edges(self.hard), unique_edges(skin)

    def crossings(self, posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rigid parts' crossings with the visible skin on ``posed``: ((k, 2) edges, (k, 3)
        triangles) vertex rows."""
        return crossings_between(posed, self.hard_edges, self.hard, self.skin_edges, self.skin)

    def count(self, rest: np.ndarray, shapes: dict[str, np.ndarray], mix: dict[str, float]) -> int:
        """How many crossings the pose ``mix`` (ARKit name -> weight) has on ``rest``."""
        posed = rest + sum(w * np.asarray(shapes[n], np.float64) for n, w in mix.items())
        return len(self.crossings(posed)[0])


def seat_teeth(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray], poses
               ) -> tuple[np.ndarray, dict[str, np.ndarray], dict | None]:
    """The rig's ``seat_teeth`` step (module docstring): ``rest`` (n, 3, welded) and the shapes
    with the rigid parts scaled so that ``poses`` ((label, ARKit name -> weight) pairs) keep them
    off the visible skin.  The record (None when the factor is 1): the factor, the rigid parts'
    crossings with the visible skin summed over the poses before and after, and the poses that
    crossed before."""
    rest = np.asarray(rest, dtype=np.float64)
    search = RigidSearch(model, rest)
    rows = search.rows
    if not rows:
        return rest, expressions, None
    poses = [(label, mix) for label, mix in poses if not set(mix) & set(TONGUE_THROUGH_LIPS)]
    centre = rest[search.rigid].mean(axis=0)

    with ThreadPoolExecutor(max_workers=2) as pool:       # the search lets go of the GIL
        def counts(v: np.ndarray, shapes: dict[str, np.ndarray], which) -> list[int]:
            """Each pose of ``which``'s crossings on ``v``, two poses at a time."""
            return list(pool.map(lambda mix: search.count(v, shapes, mix), [mix for _, mix in which]))

        before = dict(zip([label for label, _ in poses], counts(rest, expressions, poses)))
        crossing = [(label, mix) for label, mix in poses if before[label]]
        if not crossing:
            return rest, expressions, None
        best_before = sum(before.values())
        best = (best_before, 1.0, rest, expressions)
        for scale in SCALES[1:]:
            v, shapes = scaled_rows(rest, expressions, rows, centre, scale)
            left = sum(counts(v, shapes, crossing))
            if left == 0:      # the poses that crossed are clear: every pose is checked
                left = sum(counts(v, shapes, poses))
            if left < best[0]:
                best = (left, scale, v, shapes)
            if left == 0:
                break
        left, scale, v, shapes = best
        if scale == 1.0:
            return rest, expressions, None
        if left:               # no factor cleared them: the best one, counted over every pose
            left = sum(counts(v, shapes, poses))
            if left >= best_before:
                return rest, expressions, None
    return v, shapes, {"step": "seat_teeth", "scale": scale, "crossings_before": best_before,
                       "crossings_after": left, "poses_crossing": {k: n for k, n in before.items() if n}}


def retreat_teeth(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray], poses
                  ) -> tuple[dict[str, np.ndarray], dict | None]:
    """The rig's ``retreat_teeth`` step: a shape alone (a pose of ``poses`` with one shape at
    weight 1, tongueOut aside) that still passes a row of teeth through the visible skin after
    ``seat_teeth`` moves that row back (-z) within the shape by the smallest of
    :data:`RETREATS_M` that clears it.  mouthRollUpper rolls the upper lip's inside onto the
    upper incisors' edge on a few narrow mouths (5 of the 66 evaluation faces, 8-26 crossings);
    sizing every tooth down for it would shrink them in every pose, and the rolled lip hides the
    row it moves.  The record (None where nothing moved): per shape the rows moved, the offset
    in mm and the crossings before and after."""
    rest = np.asarray(rest, dtype=np.float64)
    search = RigidSearch(model, rest)
    if not search.rows:
        return expressions, None
    out, moved = dict(expressions), {}
    singles = [name for _, mix in poses if len(mix) == 1 for name, w in mix.items()
               if w == 1.0 and name not in TONGUE_THROUGH_LIPS and name in expressions]
    for name in dict.fromkeys(singles):
        shape = np.asarray(expressions[name], np.float64)
        edges, tris = search.crossings(rest + shape)
        if not len(edges):
            continue
        involved = np.unique(np.concatenate([edges.ravel(), tris.ravel()]))
        rows = [(p, ids) for p, ids in zip(search.names, search.rows) if np.isin(involved, ids).any()]
        best = (len(edges), None, shape)
        for offset in RETREATS_M:
            disp = shape.copy()
            for _, ids in rows:
                disp[ids, 2] -= offset
            left = len(search.crossings(rest + disp)[0])
            if left < best[0]:
                best = (left, offset, disp)
            if left == 0:
                break
        left, offset, disp = best
        if offset is None:
            continue
        out[name] = disp.astype(np.asarray(expressions[name]).dtype)
        moved[name] = {"rows": [p for p, _ in rows], "back_mm": round(offset * 1e3, 2),
                       "crossings_before": int(len(edges)), "crossings_after": int(left)}
    return (out, {"step": "retreat_teeth", "shapes": moved}) if moved else (expressions, None)

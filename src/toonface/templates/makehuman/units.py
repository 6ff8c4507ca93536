"""MakeHuman's 52 sculpted ARKit face units moved onto a head of the template's topology: the ICT
rig's deformation transfer (templates/ict/rig.py ``rig_ict``) with the MakeHuman constraints in
its solve: the lids' contact in the blinks (``lid_contact``, hm08's eye rims) and the lips'
contact in every mouth shape (``lip_pairs``: lips.py's ``ring_pairs``, the 23 facing pairs of
hm08's lip contact ring; MediaPipe's nine inner-lip pairs left mouthLeft / Right, cheekPuff
and mouthShrugLower passing through between them), then their
motion settled in space at the eyes' and the mouth's corners (contacts.py's ``settle_shapes``) and
where a common mix still passes through itself (``settle_mixes``), the teeth and tongue sized to
the head where a pose passes them through the skin (teeth.py's ``seat_teeth``), a row of teeth
moved back within a shape alone that still pushes it through the lip (``retreat_teeth``), and
tongueOut given the lips' parting its tongue needs (tongue.py's ``part_lips``).
Used by the fitted avatars' rig (template.py) and by the neutral avatar (neutral.py) on the
mean head."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from toonface.templates.builtin.rig import RigResult
from toonface.templates.ict.rig import rig_ict
from toonface.templates.makehuman.contacts import pose_list, settle_mixes, settle_shapes
from toonface.templates.makehuman.lips import lip_arcs, ring_pairs
from toonface.templates.makehuman.teeth import retreat_teeth, seat_teeth
from toonface.templates.makehuman.tongue import part_lips
from toonface.types import FaceModel


def transfer_units(model: FaceModel, rest: np.ndarray) -> RigResult:
    """The 52 face units on ``rest`` (n, 3, the rest head as it stays: no expression removed)."""
    pairs = ring_pairs(model)
    if pairs is None:
        arcs = lip_arcs(model)
        pairs = None if arcs is None else arcs[:2]
    rigged = rig_ict(model, rest, {}, keep_expression=True, lid_contact=True, lip_pairs=pairs)
    expressions, settled = settle_shapes(model, rigged.neutral, dict(rigged.expressions))
    expressions, mixed = settle_mixes(model, rigged.neutral, expressions)
    poses = [(label, mix) for label, mix, _ in pose_list(expressions)]
    neutral, expressions, seated = seat_teeth(model, rigged.neutral, expressions, poses)
    expressions, retreated = retreat_teeth(model, neutral, expressions, poses)
    neutral, expressions, parted = part_lips(model, neutral, expressions)
    steps = tuple(step for step in (settled, mixed, seated, retreated, parted) if step)
    return replace(rigged, neutral=neutral, expressions=expressions,
                   corrections=tuple(rigged.corrections) + steps)

"""MakeHuman's 52 sculpted ARKit face units moved onto a head of the template's topology: the ICT
rig's deformation transfer (templates/ict/rig.py ``rig_ict``) with the MakeHuman constraints in
its solve: the lids' contact in the blinks (``lid_contact``, hm08's eye rims) and the lips'
contact in every mouth shape (``lip_pairs``, the inner lip contours of lips.py).  Used by the
fitted avatars' rig (template.py) and by the neutral avatar (neutral.py) on the mean head."""
from __future__ import annotations

import numpy as np

from toonface.templates.builtin.rig import RigResult
from toonface.templates.ict.rig import rig_ict
from toonface.templates.makehuman.lips import lip_arcs
from toonface.types import FaceModel


def transfer_units(model: FaceModel, rest: np.ndarray) -> RigResult:
    """The 52 face units on ``rest`` (n, 3, the rest head as it stays: no expression removed)."""
    arcs = lip_arcs(model)
    return rig_ict(model, rest, {}, keep_expression=True, lid_contact=True,
                   lip_pairs=None if arcs is None else arcs[:2])

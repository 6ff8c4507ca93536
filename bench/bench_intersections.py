"""Self-intersections of the avatar surface, at rest and in the common combinations.

    PYTHONPATH=src python bench/bench_intersections.py

Counts (edge, triangle) crossings found by ``toonface.intersections.self_intersections`` on
the sample portrait's avatar and on a few ../shared/evaldata faces when present, split into
the visible surface and the mouth cavity behind the lips.  Not a timed benchmark: a record of
where the fitted surface still passes through itself.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EVAL = REPO.parent / "shared" / "evaldata"
COMBOS = {
    "rest": {},
    "blink+jawOpen+smile": {"eyeBlinkLeft": 1, "eyeBlinkRight": 1, "jawOpen": 1, "mouthSmileLeft": 1, "mouthSmileRight": 1},
    "pucker+browInnerUp": {"mouthPucker": 1, "browInnerUp": 1},
}


def main() -> None:
    import toonface
    from toonface.intersections import self_intersections

    model = toonface.pipeline.get_template("builtin")
    cavity = np.zeros(1, bool)
    inputs = [("sample (toon)", toonface.sample_portrait(512), "toon"), ("sample (photo)", toonface.sample_portrait(512), "none")]
    for rel in ("real_300w_helen_test/296814969_3.jpg", "caricature_wu2018/Caricature_w_landmark/3.jpg",
                "caricature_wu2018/Caricature_w_landmark/12.jpg"):
        if (EVAL / rel).exists():
            inputs.append((rel, EVAL / rel, "none"))
    print(f"{'input':<48} {'pose':<22} {'surface':>8} {'cavity':>7}")
    for label, src, style in inputs:
        a = toonface.make_avatar(src, style=style)
        cavity = np.zeros(len(a.vertices), bool)
        cavity[model.parts["mouth_bag"]] = True
        cavity[len(model.vertices):] = True        # the tongue lives in the cavity too
        edges = np.unique(np.sort(np.vstack([a.faces[:, [0, 1]], a.faces[:, [1, 2]], a.faces[:, [2, 0]]]), axis=1), axis=0)
        for name, w in COMBOS.items():
            hits = self_intersections(a.pose(w), a.faces)
            inner = cavity[edges[hits[:, 0]]].any(axis=1) | cavity[a.faces[hits[:, 1]]].any(axis=1)
            print(f"{label:<48} {name:<22} {int((~inner).sum()):>8} {int(inner.sum()):>7}")


if __name__ == "__main__":
    main()

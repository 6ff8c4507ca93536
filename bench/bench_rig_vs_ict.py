"""How our authored ARKit shapes move compared with ICT-FaceKit's sculpted ones.

    PYTHONPATH=src python bench/bench_rig_vs_ict.py [ICT_PATH]

Both neutrals are put in one frame by a similarity on MediaPipe's 468 points (ICT's are its
registered surface points, `FaceModel.landmarks478`), then for every ARKit name both templates
have, the displacement of those 468 points is compared: the cosine of the two displacement
fields (1 = same directions everywhere, 0 = unrelated) and the ratio of their magnitudes
(ours / ICT's).  ICT data is MIT-licensed and read from ../shared; nothing of it is stored.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ICT = REPO.parent / "shared" / "ict-facekit"


def compare(ict_path: Path) -> list[tuple[str, float, float, float]]:
    from toonface.geom.align import estimate_similarity_weighted
    from toonface.templates.builtin.mesh import builtin_template
    from toonface.templates.builtin.rig import template_expressions
    from toonface.templates.ict.mesh import load_ict_template

    ours = builtin_template()
    shapes = template_expressions(ours)
    ict = load_ict_template(ict_path)
    pts = ict.landmarks478
    ict_rest = pts.evaluate(ict.vertices, ict.faces)[:468]
    align = estimate_similarity_weighted(ict_rest, ours.vertices[:468])
    rows = []
    for name, d_ours in shapes.items():
        if name not in ict.expressions:
            continue
        moved = pts.evaluate(ict.vertices + ict.expressions[name], ict.faces)[:468]
        d_ict = align.scale * (moved - ict_rest) @ align.rotation.T
        a, b = d_ours[:468].ravel(), d_ict.ravel()
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na == 0 or nb == 0:
            rows.append((name, float("nan"), na / nb if nb else float("nan"), nb))
            continue
        rows.append((name, float(a @ b / (na * nb)), float(na / nb), float(np.abs(d_ict).max())))
    return rows


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else DEFAULT_ICT
    if not (path / "FaceXModel").is_dir():
        print(f"ICT-FaceKit not found at {path}: nothing to compare")
        return 0
    rows = compare(path)
    print(f"{'shape':<22} {'cosine':>7} {'ours/ICT':>9} {'ICT max mm':>10}")
    for name, cos, ratio, peak in rows:
        print(f"{name:<22} {cos:7.2f} {ratio:9.2f} {peak * 1000:10.1f}")
    cos = np.array([r[1] for r in rows if np.isfinite(r[1])])
    print(f"{len(rows)} shapes compared; cosine median {np.median(cos):.2f}, mean {cos.mean():.2f}, "
          f"{(cos < 0.5).sum()} below 0.5")
    return 0


if __name__ == "__main__":
    sys.exit(main())

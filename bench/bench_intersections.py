"""Self-intersections of the avatar surface, at rest and in the common combinations.

    PYTHONPATH=src python bench/bench_intersections.py          # sample + 3 evaldata faces
    PYTHONPATH=src python bench/bench_intersections.py --all    # every evaldata portrait

Counts (edge, triangle) crossings found by ``toonface.geom.intersections.self_intersections`` on
the sample portrait's avatar and on ../shared/evaldata faces when present, split into the
visible surface and the mouth cavity + tongue behind the lips.  With ``--all`` it prints one
line per portrait and a summary per pose: how many avatars are free of crossings, the median
and the worst count.  Not a timed benchmark: a record of where the surface passes through itself.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EVAL = REPO.parent / "shared" / "evaldata"
COMBOS = {
    "rest": {},
    "blink+jawOpen+smile": {"eyeBlinkLeft": 1, "eyeBlinkRight": 1, "jawOpen": 1, "mouthSmileLeft": 1, "mouthSmileRight": 1},
    "pucker+browInnerUp": {"mouthPucker": 1, "browInnerUp": 1},
    "smile": {"mouthSmileLeft": 1, "mouthSmileRight": 1},
    "jawOpen": {"jawOpen": 1},
}
QUICK = ("real_300w_helen_test/296814969_3.jpg", "caricature_wu2018/Caricature_w_landmark/3.jpg",
         "caricature_wu2018/Caricature_w_landmark/12.jpg")


def portraits(all_: bool) -> list[tuple[str, object, str]]:
    import toonface

    out = [("sample (toon)", toonface.sample_portrait(512), "toon"), ("sample (photo)", toonface.sample_portrait(512), "none")]
    if all_ and EVAL.is_dir():
        files = sorted(p for p in EVAL.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")
                       and "video" not in p.parts[-3] and "scan3d" not in str(p))
        out += [(str(p.relative_to(EVAL)), p, "none") for p in files]
    else:
        out += [(rel, EVAL / rel, "none") for rel in QUICK if (EVAL / rel).exists()]
    return out


def count(avatar, model, poses) -> dict[str, tuple[int, int, int]]:
    """pose name -> (surface crossings, cavity/tongue crossings, folded visible triangles)."""
    from toonface.geom.intersections import _edges, self_intersections
    from toonface.templates.builtin.rig import flipped_triangles

    cavity = np.zeros(len(avatar.vertices), bool)
    cavity[model.parts["mouth_bag"]] = True
    cavity[len(model.vertices):] = True        # the tongue lives in the cavity too
    edges = _edges(np.asarray(avatar.faces))
    out = {}
    for name, w in poses.items():
        posed = avatar.pose(w)
        hits = self_intersections(posed, avatar.faces)
        inner = cavity[edges[hits[:, 0]]].any(axis=1) | cavity[avatar.faces[hits[:, 1]]].any(axis=1)
        folds = flipped_triangles(avatar.vertices, posed, avatar.faces)
        folds = folds[~cavity[avatar.faces[folds]].any(axis=1)]
        out[name] = (int((~inner).sum()), int(inner.sum()), len(folds))
    return out


def main() -> None:
    import toonface
    from toonface.errors import ToonfaceError
    from toonface.templates.builtin.mesh import builtin_template

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="every evaldata portrait (a few minutes)")
    args = ap.parse_args()
    model = builtin_template()
    rows = []
    print(f"{'input':<58} " + " ".join(f"{n:>20}" for n in COMBOS))
    for label, src, style in portraits(args.all):
        try:
            a = toonface.make_avatar(src, style=style)
        except ToonfaceError as exc:
            print(f"{label:<58} skipped: {exc.__class__.__name__}")
            continue
        c = count(a, model, COMBOS)
        rows.append(c)
        print(f"{label:<58} " + " ".join(f"{f'{s} / {k} / {f}':>20}" for s, k, f in c.values()), flush=True)
    if args.all and rows:
        print(f"\nsummary over {len(rows)} avatars (surface / cavity+tongue crossings, folded triangles):")
        for name in COMBOS:
            s, k, f = (np.array([r[name][i] for r in rows]) for i in range(3))
            print(f"  {name:<22} clean surface {int((s == 0).sum())}/{len(rows)}, median {np.median(s):.0f}, max {s.max()};"
                  f"  clean cavity {int((k == 0).sum())}/{len(rows)}, median {np.median(k):.0f}, max {k.max()};"
                  f"  no folds {int((f == 0).sum())}/{len(rows)}, median {np.median(f):.0f}, max {f.max()}")


if __name__ == "__main__":
    main()

"""Self-intersections of the avatar surface, at rest and in the common combinations.

    PYTHONPATH=src python bench/bench_intersections.py          # sample + 3 evaldata faces
    PYTHONPATH=src python bench/bench_intersections.py --all    # every evaldata portrait
    PYTHONPATH=src python bench/bench_intersections.py --template makehuman   # the MakeHuman bust
    PYTHONPATH=src python bench/bench_intersections.py --all --shapes         # also every shape alone
                                                        # and the teeth or tongue through the skin

Counts (edge, triangle) crossings found by ``toonface.geom.intersections.self_intersections`` on
the sample portrait's avatar and on ../shared/evaldata faces when present, split into the
visible surface and the interior behind the lips and lids (builtin: the mouth cavity and the
tongue; makehuman: the mouth and eye cavities, teeth, gums, tongue and the lashes rooted in the lids).  ``--template
makehuman`` also prints MakeHuman's own mean bust (no photo, ``pipeline.neutral_avatar``) for reference.  With ``--all`` it prints one
line per portrait and a summary per pose: how many avatars are free of crossings, the median
and the worst count.  With ``--shapes``, per portrait also the rigid mouth parts (makehuman: the
teeth, the gums and tongue; builtin: the tongue) passing through the visible surface, in the
poses, every shape alone and the blink mixes: they count as interior above, but the tongue
through the lower lip shows.  Not a timed benchmark: a record of where the surface passes
through itself.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from toonface.templates.makehuman.contacts import RIGID_PARTS as MAKEHUMAN_RIGID
from toonface.templates.makehuman.lips import INTERIOR_PARTS as MAKEHUMAN_INTERIOR

REPO = Path(__file__).resolve().parents[1]
EVAL = REPO.parent / "shared" / "evaldata"
COMBOS = {
    "rest": {},
    "blink+jawOpen+smile": {"eyeBlinkLeft": 1, "eyeBlinkRight": 1, "jawOpen": 1, "mouthSmileLeft": 1, "mouthSmileRight": 1},
    "pucker+browInnerUp": {"mouthPucker": 1, "browInnerUp": 1},
    "smile": {"mouthSmileLeft": 1, "mouthSmileRight": 1},
    "jawOpen": {"jawOpen": 1},
}
# the shut blink with each shape that narrows the eye further (a linear rig adds their lid
# motion to the shut lids), printed with --shapes
BLINK_MIXES = {f"blink+{name}": {"eyeBlinkLeft": 1, "eyeBlinkRight": 1, f"{name}Left": 1, f"{name}Right": 1}
               for name in ("eyeSquint", "eyeLookDown", "cheekSquint", "browDown")}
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


# the parts behind the lips and lids (not seen from outside) per template; MakeHuman's eyelashes
# count here too: their roots are modelled inside the lids, so every lash crosses its lid
INTERIOR_PARTS = {"builtin": ("mouth_bag",), "makehuman": MAKEHUMAN_INTERIOR}


def interior(template: str, model, n: int) -> np.ndarray:
    """(n,) bool: the avatar's vertices behind the lips and lids (the builtin's tongue, past
    the model's own vertices, lives in the cavity too)."""
    mask = np.zeros(n, bool)
    for part in INTERIOR_PARTS[template]:
        mask[model.parts[part]] = True
    mask[len(model.vertices):] = True
    return mask


# the parts that move as wholes (the teeth, the tongue): their crossings with the visible surface
# are printed apart with --shapes (the tongue through the lips shows; they count as interior too)
RIGID_PARTS = {"builtin": (), "makehuman": MAKEHUMAN_RIGID}


def rigid(template: str, model, n: int) -> np.ndarray:
    """(n,) bool: the avatar's rigid mouth parts (the builtin's tongue lies past the model's own
    vertices)."""
    mask = np.zeros(n, bool)
    for part in RIGID_PARTS[template]:
        mask[model.parts[part]] = True
    if template == "builtin":
        mask[len(model.vertices):] = True
    return mask


def count(avatar, cavity: np.ndarray, poses, hard: np.ndarray | None = None) -> dict[str, tuple[int, ...]]:
    """pose name -> (surface crossings, interior crossings, folded visible triangles), and with
    ``hard`` (n,) bool (the rigid parts) a fourth: the crossings of those with the visible
    surface."""
    from toonface.geom.intersections import self_intersections, unique_edges
    from toonface.templates.builtin.rig import flipped_triangles

    edges = unique_edges(np.asarray(avatar.faces))
    out = {}
    for name, w in poses.items():
        posed = avatar.pose(w)
        hits = self_intersections(posed, avatar.faces)
        e, t = edges[hits[:, 0]], avatar.faces[hits[:, 1]]
        inner = cavity[e].any(axis=1) | cavity[t].any(axis=1)
        folds = flipped_triangles(avatar.vertices, posed, avatar.faces)
        folds = folds[~cavity[avatar.faces[folds]].any(axis=1)]
        row = (int((~inner).sum()), int(inner.sum()), len(folds))
        if hard is not None:
            seen = ~cavity           # the rigid parts are interior too
            through = (hard[e].any(axis=1) & seen[t].all(axis=1)) | (hard[t].any(axis=1) & seen[e].all(axis=1))
            row += (int(through.sum()),)
        out[name] = row
    return out


def main() -> None:
    import toonface
    from toonface.errors import ToonfaceError
    from toonface.pipeline import neutral_avatar
    from toonface.templates.registry import get_template

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="every evaldata portrait (a few minutes)")
    ap.add_argument("--template", choices=tuple(INTERIOR_PARTS), default="builtin")
    ap.add_argument("--shapes", action="store_true",
                    help="also every morph target alone and the blink mixes: per input the shapes whose surface "
                         "crosses, and per shape on how many inputs")
    args = ap.parse_args()
    model = get_template(args.template).model
    rows, shape_rows, rigid_rows = [], [], []
    print(f"{args.template}: surface / interior crossings / folded visible triangles")
    print(f"{'input':<58} " + " ".join(f"{n:>20}" for n in COMBOS))
    if args.template == "makehuman":
        n = neutral_avatar("bust")
        c = count(n, interior(args.template, model, len(n.vertices)), COMBOS)
        print(f"{'MakeHuman mean bust, no photo':<58} " + " ".join(f"{f'{s} / {k} / {f}':>20}" for s, k, f in c.values()))
    for label, src, style in portraits(args.all):
        try:
            a = toonface.make_avatar(src, style=style, template=args.template)
        except ToonfaceError as exc:
            print(f"{label:<58} skipped: {exc.__class__.__name__}")
            continue
        c = count(a, interior(args.template, model, len(a.vertices)), COMBOS)
        rows.append(c)
        print(f"{label:<58} " + " ".join(f"{f'{s} / {k} / {f}':>20}" for s, k, f in c.values()), flush=True)
        if args.shapes:
            alone = count(a, interior(args.template, model, len(a.vertices)),
                          {**{k: v for k, v in COMBOS.items() if v}, **{n: {n: 1} for n in a.expressions}, **BLINK_MIXES},
                          rigid(args.template, model, len(a.vertices)))
            crossing = {n: v[0] for n, v in alone.items() if v[0] and n not in COMBOS}
            through = {n: v[3] for n, v in alone.items() if v[3]}
            shape_rows.append(crossing)
            rigid_rows.append(through)
            print(f"{'':<58} crossing alone / blink mixes: {crossing or 'none'}", flush=True)
            print(f"{'':<58} teeth or tongue through the skin: {through or 'none'}", flush=True)
    if args.all and rows:
        print(f"\nsummary over {len(rows)} avatars (surface / interior crossings, folded triangles):")
        for name in COMBOS:
            s, k, f = (np.array([r[name][i] for r in rows]) for i in range(3))
            print(f"  {name:<22} clean surface {int((s == 0).sum())}/{len(rows)}, median {np.median(s):.0f}, max {s.max()};"
                  f"  clean interior {int((k == 0).sum())}/{len(rows)}, median {np.median(k):.0f}, max {k.max()};"
                  f"  no folds {int((f == 0).sum())}/{len(rows)}, median {np.median(f):.0f}, max {f.max()}")
    if shape_rows:
        names = sorted({n for r in shape_rows for n in r})
        print(f"\nshapes alone and blink mixes with surface crossings, over {len(shape_rows)} avatars "
              "(inputs crossing, worst count):")
        for n in names:
            counts = [r[n] for r in shape_rows if n in r]
            print(f"  {n:<22} {len(counts)}/{len(shape_rows)}, worst {max(counts)}")
        names = sorted({n for r in rigid_rows for n in r}, key=lambda n: -sum(n in r for r in rigid_rows))
        print(f"\nteeth or tongue through the visible surface, over {len(rigid_rows)} avatars (inputs, worst count):")
        for n in names:
            counts = [r[n] for r in rigid_rows if n in r]
            print(f"  {n:<22} {len(counts)}/{len(rigid_rows)}, worst {max(counts)}")


if __name__ == "__main__":
    main()

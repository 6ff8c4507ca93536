"""The self-intersection finder used to check expression combinations."""
import numpy as np

from toonface.geom.intersections import self_intersections


def test_two_crossing_triangles_are_found_and_apart_ones_are_not():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],            # flat triangle in z = 0
                  [0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.2, 0.3, 0.5]], float)  # pierces it
    f = np.array([[0, 1, 2], [3, 4, 5]])
    hits = self_intersections(v, f)
    assert len(hits) >= 1 and set(hits[:, 1]) <= {0, 1}
    apart = v.copy()
    apart[3:, 0] += 3.0
    assert len(self_intersections(apart, f)) == 0


def test_a_closed_sphere_does_not_intersect_itself_and_a_dented_one_does():
    from toonface.fit.eyes import uv_sphere

    pos, faces, _, _ = uv_sphere(12, 16)
    # weld the seam duplicates so neighbouring triangles share vertices
    _, idx, inv = np.unique(np.round(pos, 9), axis=0, return_index=True, return_inverse=True)
    v = pos[idx]
    f = inv.ravel()[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    assert len(self_intersections(v, f)) == 0
    pushed = v.copy()
    front = v[:, 2] > 0.8
    pushed[front, 2] -= 1.9          # push the front cap through the back of the sphere
    assert len(self_intersections(pushed, f)) > 0


def _sheet(n, z, offset):
    ys, xs = np.mgrid[0:n, 0:n].astype(float) / (n - 1)
    v = np.column_stack([xs.ravel(), ys.ravel(), np.full(n * n, z)])
    idx = np.arange(n * n).reshape(n, n) + offset
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])


def test_untangle_pulls_a_dent_back_through_the_other_sheet_and_keeps_the_rest():
    from toonface.geom.intersections import untangle

    top, f_top = _sheet(11, 0.1, 0)
    top[:, :2] += (0.033, 0.027)          # off the bottom grid, so crossings are not on its edges
    bottom, f_bottom = _sheet(11, 0.0, len(top))
    v = np.vstack([top, bottom])
    f = np.vstack([f_top, f_bottom])
    assert len(self_intersections(v, f)) == 0
    dented = v.copy()
    dented[60, 2] = -0.08                 # one top vertex pushed through the bottom sheet
    assert len(self_intersections(dented, f)) > 0
    movable = np.zeros(len(v), bool)
    movable[:len(top)] = True             # only the top sheet may move
    out, left = untangle(dented, f, movable, rounds=30)
    assert left == 0 and len(self_intersections(out, f)) == 0
    assert np.array_equal(out[~movable], dented[~movable])


def test_patch_from_template_puts_the_clean_surface_back_where_it_crosses_only():
    from toonface.geom.intersections import patch_from_template
    from toonface.geom.laplacian import uniform_laplacian

    top, f_top = _sheet(11, 0.1, 0)
    top[:, :2] += (0.033, 0.027)
    bottom, f_bottom = _sheet(11, 0.0, len(top))
    template = np.vstack([top, bottom])
    f = np.vstack([f_top, f_bottom])
    # the mesh to repair: the template moved up and stretched a little (a smooth change it
    # must keep), with one top vertex pushed down through the bottom sheet
    fitted = template * (1.0, 1.0, 1.2) + (0.0, 0.0, 0.05)
    fitted[60, 2] = -0.08
    assert len(self_intersections(fitted, f)) > 0
    lap = uniform_laplacian(len(template), f)
    out, left = patch_from_template(fitted, f, template, (lap.T @ lap).tocsr())
    assert left == 0 and len(self_intersections(out, f)) == 0
    # far from the dent nothing moved; at the dent the top sheet is back above the bottom one
    far = np.linalg.norm(template[:, :2] - template[60, :2], axis=1) > 0.5
    assert np.allclose(out[far], fitted[far])
    assert out[60, 2] > 0.05


def test_untangle_rows_hand_the_crossings_left_to_the_template_patch():
    """untangle_rows leaves the crossings it could not smooth apart as vertex rows: they are
    the rows the finder gives for the result, and patch_from_template given them repairs the
    mesh exactly as when it searches for itself."""
    from toonface.geom.intersections import patch_from_template, unique_edges, untangle_rows
    from toonface.geom.laplacian import uniform_laplacian

    top, f_top = _sheet(11, 0.1, 0)
    top[:, :2] += (0.033, 0.027)
    bottom, f_bottom = _sheet(11, 0.0, len(top))
    template = np.vstack([top, bottom])
    f = np.vstack([f_top, f_bottom])
    dented = template.copy()
    dented[[48, 49, 50, 59, 60, 61, 70, 71, 72], 2] = -0.3   # a patch of the top sheet deep through the bottom
    movable = np.zeros(len(template), bool)
    movable[:len(top)] = True
    out, rows = untangle_rows(dented, f, movable, rounds=1)
    hits = self_intersections(out, f)
    edges = unique_edges(f)
    found = np.concatenate([edges[hits[:, 0]], f[hits[:, 1]]], axis=1)
    assert len(rows) > 0
    assert {tuple(r) for r in rows} == {tuple(r) for r in found}
    lap = (lambda m: (m.T @ m).tocsr())(uniform_laplacian(len(template), f))
    searched = patch_from_template(out, f, template, lap)
    handed = patch_from_template(out, f, template, lap, crossings=rows)
    assert searched[1] == handed[1] == 0
    assert np.array_equal(searched[0], handed[0])


def test_crossings_between_counts_two_sets_and_not_within_either():
    """Two sheets, each folded through itself once, the second also through the first: only the
    crossings between them count (the same as the whole mesh's minus each sheet's own)."""
    from toonface.geom.intersections import crossings_between, unique_edges

    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 1, 6)), -1).reshape(-1, 2)
    quads = np.array([[i * 6 + j, i * 6 + j + 1, (i + 1) * 6 + j] for i in range(5) for j in range(5)]
                     + [[i * 6 + j + 1, (i + 1) * 6 + j + 1, (i + 1) * 6 + j] for i in range(5) for j in range(5)])
    a = np.column_stack([grid, 0.01 * rng.standard_normal(36)])
    b = a[:, [0, 2, 1]] + [0, 0.5, 0]          # upright, through the middle of the first
    v = np.concatenate([a, b])
    fa, fb = quads, quads + 36
    edges, tris = crossings_between(v, unique_edges(fa), fa, unique_edges(fb), fb)
    n = len(edges)
    # each pair is one edge of one sheet through a triangle of the other
    assert len(tris) == n and all((e < 36).all() != (t < 36).all() for e, t in zip(edges, tris))
    whole = len(self_intersections(v, np.concatenate([fa, fb])))
    own = len(self_intersections(v, fa)) + len(self_intersections(v, fb))
    assert n > 0 and n == whole - own
    apart = v.copy()
    apart[36:, 0] += 3.0
    assert len(crossings_between(apart, unique_edges(fa), fa, unique_edges(fb), fb)[0]) == 0

"""The self-intersection finder (geom/intersections.self_intersections: a spatial grid, box
culling, Moller-Trumbore) against a brute-force oracle: every edge against every triangle it
does not touch, by signed volumes (a different formulation of the same test), no culling."""
import numpy as np
import pytest

from toonface.geom.crossing_search import (
    crossing_pairs,
    crossing_pairs_dense,
    grid_order,
    masked_box,
    pose_motion,
    segment_lengths,
)
from toonface.geom.intersections import self_intersections, unique_edges


def orient(a, b, c, d) -> np.ndarray:
    """Six times the signed volume of each tetrahedron abcd ((k, 3) arrays)."""
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)


def oracle(vertices: np.ndarray, faces: np.ndarray) -> set[tuple[int, int]]:
    """Every (edge, triangle) pair, no culling: segment pq passes through the inside of
    triangle abc when p and q lie strictly on both sides of its plane and the line pq lies
    strictly inside all three of its edges (the three volumes pq-ab, pq-bc, pq-ca share a sign)."""
    edges = np.unique(np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    ei, ti = (g.ravel() for g in np.meshgrid(np.arange(len(edges)), np.arange(len(faces)), indexing="ij"))
    i, j, tri = edges[ei, 0], edges[ei, 1], faces[ti]
    apart = (tri != i[:, None]).all(axis=1) & (tri != j[:, None]).all(axis=1)
    p, q = vertices[i], vertices[j]
    a, b, c = vertices[tri[:, 0]], vertices[tri[:, 1]], vertices[tri[:, 2]]
    sides = orient(a, b, c, p) * orient(a, b, c, q) < 0
    e1, e2, e3 = orient(p, q, a, b), orient(p, q, b, c), orient(p, q, c, a)
    inside = ((e1 > 0) & (e2 > 0) & (e3 > 0)) | ((e1 < 0) & (e2 < 0) & (e3 < 0))
    hit = apart & sides & inside
    return set(zip(ei[hit].tolist(), ti[hit].tolist()))


def grid_faces(n: int) -> np.ndarray:
    ids = np.arange(n * n).reshape(n, n)
    a, b, c, d = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel(), ids[1:, :-1].ravel(), ids[1:, 1:].ravel()
    return np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def crumpled_sheet(rng, noise: float, n: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid's vertices thrown about in 3D by ``noise``, and its triangles (int64)."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    verts = np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)]) + rng.normal(0, noise, (n * n, 3))
    return verts, grid_faces(n).astype(np.int64)


@pytest.mark.parametrize("seed", range(6))
def test_finder_matches_brute_force_on_crumpled_sheets(seed):
    """A 7 x 7 grid's vertices thrown about in 3D: dozens of crossings, each found, none extra."""
    verts, faces = crumpled_sheet(np.random.default_rng(seed), 0.35)
    expected = oracle(verts, faces)
    got = {tuple(map(int, r)) for r in self_intersections(verts, faces)}
    assert len(expected) > 10            # the case is not trivial
    assert got == expected


@pytest.mark.parametrize("seed", range(4))
def test_finder_matches_brute_force_on_two_interpenetrating_sheets(seed):
    """Two gently waved sheets, the second tilted through the first: crossings along one line,
    far fewer candidates than pairs (the grid's culling is what is tested here)."""
    rng = np.random.default_rng(100 + seed)
    n = 9
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    sheet = np.column_stack([u.ravel(), v.ravel(), 0.05 * rng.normal(size=n * n)])
    tilt = np.column_stack([u.ravel(), 0.5 + 0.1 * rng.normal(size=n * n), v.ravel() - 0.5])
    verts = np.vstack([sheet, tilt + rng.normal(0, 0.01, tilt.shape)])
    faces = np.vstack([grid_faces(n), grid_faces(n) + n * n])
    expected = oracle(verts, faces)
    got = {tuple(map(int, r)) for r in self_intersections(verts, faces)}
    assert len(expected) > 5
    assert got == expected


@pytest.mark.parametrize("seed", range(4))
def test_dense_grid_matches_the_oracle_at_any_cell_width(seed):
    """The compiled search's dense grid (crossing_search) finds exactly the oracle's pairs at
    cell widths where every triangle spans many cells or a few, over the whole box or its
    search window, and at a width so small that the grid would pass DENSE_CELLS (the cells are
    then widened)."""
    rng = np.random.default_rng(200 + seed)
    verts, faces = crumpled_sheet(rng, 0.35)
    edges = unique_edges(faces)
    expected = oracle(verts, faces)
    box = verts.min(axis=0), verts.max(axis=0)
    everyone = np.zeros(0, bool)
    searches = (lambda s: crossing_pairs_dense(verts, edges, faces, s, *box, everyone),
                lambda s: crossing_pairs(verts, edges, faces, s, everyone))
    for search in searches:
        for size in (0.05, 0.3) if search is searches[0] else (1e-5, 0.05, 0.3):
            keys = np.unique(search(size))
            assert {(int(k // len(faces)), int(k % len(faces))) for k in keys} == expected
    # a few edges against every triangle (the untangling rounds' search): the grid covers only
    # the window where they can meet, and finds each of those edges' crossings
    some = edges[rng.choice(len(edges), 12, replace=False)]
    keys = np.unique(crossing_pairs(verts, some, faces, 0.05, everyone))
    rows = {tuple(map(int, e)) for e in some}
    want = {(r, t) for r, t in expected if tuple(map(int, edges[r])) in rows}
    got = {(tuple(map(int, some[k // len(faces)])), int(k % len(faces))) for k in keys}
    assert got == {(tuple(map(int, edges[r])), t) for r, t in want}
    assert len(expected) > 10


@pytest.mark.parametrize("seed", range(4))
def test_search_of_what_moved_finds_every_crossing_that_involves_it(seed):
    """With ``moving`` (a pose of a rest surface), the search finds exactly the oracle's
    crossings whose edge or triangle has a moving vertex, at any cell width and in the
    untangling rounds' search (``untangle_start``, ``untangle``): on a rest that crosses itself
    too, the pairs among still vertices are left out, and on a clean rest that means nothing
    is missed."""
    from toonface.geom.intersections import crossing_vertices, untangle_start

    rng = np.random.default_rng(300 + seed)
    rest, faces = crumpled_sheet(rng, 0.4)
    n = 7
    edges = unique_edges(faces)
    moving = rng.random(n * n) < 0.3
    posed = rest + np.where(moving[:, None], rng.normal(0, 0.3, rest.shape), 0.0)
    expected = {(e, t) for e, t in oracle(posed, faces)
                if moving[edges[e]].any() or moving[faces[t]].any()}
    assert len(oracle(posed, faces)) > len(expected) > 5       # still pairs cross, and are left out
    for size in (0.05, 0.3):
        keys = np.unique(crossing_pairs(posed, edges, faces, size, moving))
        assert {(int(k // len(faces)), int(k % len(faces))) for k in keys} == expected
    count, ids = crossing_vertices(posed, faces, moving)
    assert count == len(expected)
    assert set(ids.tolist()) == {int(x) for e, t in expected for x in (*edges[e], *faces[t])}
    rows = untangle_start(posed, faces, np.ones(n * n, bool), moving)[3]
    assert {tuple(map(int, r)) for r in rows} == {(*edges[e], *faces[t]) for e, t in expected}


def test_crossing_vertices_names_the_oracles_crossings():
    """intersections.crossing_vertices: the oracle's crossing count and exactly the vertices of
    the edges and triangles in them (a crumpled sheet); none on a flat one."""
    from toonface.geom.intersections import crossing_vertices

    verts, faces = crumpled_sheet(np.random.default_rng(7), 0.35)
    edges = unique_edges(faces)
    expected = oracle(verts, faces)
    count, ids = crossing_vertices(verts, faces)
    assert count == len(expected) > 10
    assert set(ids.tolist()) == {int(x) for e, t in expected for x in (*edges[e], *faces[t])}
    flat, _ = crumpled_sheet(np.random.default_rng(7), 0.0)
    count, ids = crossing_vertices(flat, faces)
    assert count == 0 and len(ids) == 0


@pytest.mark.parametrize("seed", range(3))
def test_a_search_split_in_two_halves_matches_the_oracle(seed, monkeypatch):
    """A large search started while no other runs is split over two threads (intersections'
    SPLIT_EDGES): the halves' pairs together are the oracle's, and a second search running at
    the same time is left whole and finds the same."""
    import threading

    from toonface.geom import intersections

    verts, faces = crumpled_sheet(np.random.default_rng(20 + seed), 0.35)
    expected = oracle(verts, faces)
    monkeypatch.setattr(intersections, "SEARCH_THREADS", 2)
    monkeypatch.setattr(intersections, "SPLIT_EDGES", 10)       # every search here is "large"
    calls = []
    real = intersections.crossing_pairs
    monkeypatch.setattr(intersections, "crossing_pairs", lambda v, e, *a: calls.append(len(e)) or real(v, e, *a))
    got = {tuple(map(int, r)) for r in self_intersections(verts, faces)}
    assert len(calls) == 2 and sum(calls) == len(unique_edges(faces))     # two halves, every edge once
    assert got == expected and len(expected) > 10
    results = []
    threads = [threading.Thread(target=lambda: results.append(
        {tuple(map(int, r)) for r in self_intersections(verts, faces)})) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [expected] * 4


def test_grid_order_is_a_stable_permutation_by_cell():
    """crossing_search.grid_order (the order the search walks edges and triangles in) lists
    every row once, cell by cell in x, y, z order, rows of one cell in their own order."""
    rng = np.random.default_rng(11)
    verts, faces = crumpled_sheet(rng, 0.3, n=9)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    size = 0.2
    order = grid_order(verts, faces, size, lo, hi)
    assert sorted(order.tolist()) == list(range(len(faces)))
    cells = np.floor((verts[faces].mean(axis=1) - lo) / size).astype(int)
    dims = np.floor((hi - lo) / size).astype(int) + 1
    cells = np.minimum(np.maximum(cells, 0), dims - 1)
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    assert np.array_equal(order, np.argsort(key, kind="stable"))


def test_search_helpers_match_numpy():
    """The compiled helpers behind the search give numpy's numbers: segment lengths,
    a masked bounding box (an empty mask gives lo > hi), and a pose's far and moved vertices."""
    rng = np.random.default_rng(12)
    v = rng.normal(size=(200, 3))
    a, b = rng.integers(0, 200, 300), rng.integers(0, 200, 300)
    assert np.array_equal(segment_lengths(v, a, b), np.linalg.norm(v[a] - v[b], axis=1))
    mask = rng.random(200) < 0.3
    lo, hi = masked_box(v, mask)
    assert np.array_equal(lo, v[mask].min(axis=0)) and np.array_equal(hi, v[mask].max(axis=0))
    lo, hi = masked_box(v, np.zeros(200, bool))
    assert (lo > hi).all()
    posed = v.copy()
    posed[:50] += rng.normal(0, 1e-4, (50, 3))
    posed[50:60, 1] += 1e-9
    far, moved = pose_motion(posed, v, 5e-5)
    assert np.array_equal(far, np.linalg.norm(posed - v, axis=1) > 5e-5)
    assert np.array_equal(moved, np.any(posed != v, axis=1)) and moved[50:60].all() and not moved[60:].any()

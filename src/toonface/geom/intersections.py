"""Self-intersection of a triangle mesh: which edges pass through which triangles.

Two triangles that do not share a vertex intersect (in the generic, non-coplanar case) exactly
when an edge of one crosses the other, so testing every edge against the nearby triangles
finds every crossing.  The search (geom/crossing_search.py, compiled with numba) walks a uniform
grid of cells one and a half median edges wide (a box touches every cell it overlaps); the
segment test is Moller-Trumbore.
"""
from __future__ import annotations

import os
import threading

import numpy as np
import scipy.sparse as sp

from toonface.geom.crossing_search import crossing_pairs, masked_box, rows_in_box, segment_lengths
from toonface.geom.laplacian import adjacency, cached_adjacency, solve_with_fixed
from toonface.geom.memo import IdentityCache
from toonface.geom.threads import CORES, worker_pool


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(m, 2) unique sorted vertex pairs of the triangles, in lexicographic order."""
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    n = int(max(a.max(), b.max())) + 1
    key = np.sort(np.minimum(a, b) * n + np.maximum(a, b))
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]     # sorted, so repeats are adjacent
    return np.column_stack([key // n, key % n])


NO_MASK = np.zeros(0, np.bool_)
SIZE_SAMPLE = 8        # the grid's cell width from every 8th edge's length
SEARCH_THREADS = CORES
# a search of more edges than this, started while no other search runs, is split in two halves
# searched side by side (the compiled search lets go of the GIL); searches already running side
# by side (the rig's shapes two at a time) are left whole
SPLIT_EDGES = 4000
_RUNNING = [0]         # searches in progress in this process
_LOCK = threading.Lock()


def _forget_running() -> None:
    """A forked child has none of the parent's threads, so none of its searches is running."""
    global _LOCK
    _LOCK = threading.Lock()
    _RUNNING[0] = 0


os.register_at_fork(after_in_child=_forget_running)


_EDGES = IdentityCache(8)      # unique edges of the last few triangle arrays searched
_ADJACENCY = IdentityCache(4)  # the smoothing adjacency of the last few triangle arrays (read only)


def edges_of(faces: np.ndarray) -> np.ndarray:
    """``unique_edges(faces)``, remembered for the last few triangle arrays (by identity: the
    rig searches the same arrays of a template's triangles pose after pose; they are never
    written in place).  Read-only."""
    def build():
        edges = unique_edges(faces)
        edges.setflags(write=False)
        return edges
    return _EDGES.get([faces], build)


def _pairs(v: np.ndarray, edges: np.ndarray, f: np.ndarray, size: float, mask: np.ndarray) -> np.ndarray:
    """``crossing_pairs`` keys of ``edges`` against ``f``: in two halves side by side (one in
    geom.threads' pool, one in this thread) when the search is large and no other search is
    running, else whole.  The same keys either way (each edge's pairs are found by its own walk
    of the grid)."""
    with _LOCK:
        alone = _RUNNING[0] == 0
        _RUNNING[0] += 1
    try:
        if not alone or SEARCH_THREADS < 2 or len(edges) <= SPLIT_EDGES:
            return crossing_pairs(v, edges, f, size, mask)
        half = len(edges) // 2
        second = worker_pool().submit(crossing_pairs, v, np.ascontiguousarray(edges[half:]), f, size, mask)
        first = crossing_pairs(v, np.ascontiguousarray(edges[:half]), f, size, mask)
        return np.concatenate([first, second.result() + half * len(f)])
    finally:
        with _LOCK:
            _RUNNING[0] -= 1


def _crossings(v: np.ndarray, edges: np.ndarray, f: np.ndarray, moving: np.ndarray | None = None) -> np.ndarray:
    """(k, 2) (edge row, face row) crossings among ``edges`` (m, 2) and triangles ``f``, sorted.
    ``moving`` (n,) bool: only pairs where the edge or the triangle has a moving vertex (the
    others are known not to cross)."""
    if len(edges) == 0 or len(f) == 0:
        return np.zeros((0, 2), np.int64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    # cells one and a half typical edges wide: few triangles per cell; long edges span more.  The
    # pairs found do not depend on the width, so the typical edge is taken from every
    # SIZE_SAMPLE-th one
    some = edges[::SIZE_SAMPLE]
    lengths = segment_lengths(v, np.ascontiguousarray(some[:, 0]), np.ascontiguousarray(some[:, 1]))
    size = max(1.5 * float(np.median(lengths)), 1e-9)
    mask = NO_MASK if moving is None else np.ascontiguousarray(moving, np.bool_)
    key = np.unique(_pairs(v, np.ascontiguousarray(edges, np.int64), np.ascontiguousarray(f, np.int64), size, mask))
    return np.column_stack([key // len(f), key % len(f)])


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k, 2) array of (edge index, triangle index) where a mesh edge passes through a
    triangle it does not touch.  Edges are the unique sorted vertex pairs of ``faces``, in the
    order ``np.unique`` gives them."""
    f = np.asarray(faces, dtype=np.int64)
    return _crossings(np.asarray(vertices, dtype=np.float64), unique_edges(f), f)


def crossings_between(vertices: np.ndarray, edges_a: np.ndarray, faces_a: np.ndarray,
                      edges_b: np.ndarray, faces_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The crossings between two sets of a mesh's triangles, the crossings within either set
    left out: edges of ``faces_a`` (``edges_a``, :func:`unique_edges` of them) through triangles
    of ``faces_b``, then edges of ``faces_b`` through triangles of ``faces_a``, as vertex rows:
    ((k, 2) edges, (k, 3) triangles)."""
    v = np.asarray(vertices, dtype=np.float64)
    fa, fb = np.asarray(faces_a, np.int64), np.asarray(faces_b, np.int64)
    ab, ba = _crossings(v, edges_a, fb), _crossings(v, edges_b, fa)
    return (np.concatenate([edges_a[ab[:, 0]], edges_b[ba[:, 0]]]).reshape(-1, 2),
            np.concatenate([fb[ab[:, 1]], fa[ba[:, 1]]]).reshape(-1, 3))


def crossing_vertices(vertices: np.ndarray, faces: np.ndarray,
                      moving: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """The number of (edge, triangle) crossings among ``faces`` (:func:`self_intersections`)
    and the sorted vertex ids of the edges and triangles involved; with ``moving`` (n,) bool,
    only the crossings that involve a moving vertex (see ``untangle_start``)."""
    f = np.asarray(faces, dtype=np.int64)
    edges = unique_edges(f)
    hits = _crossings(np.asarray(vertices, dtype=np.float64), edges, f, moving)
    if len(hits) == 0:
        return 0, np.zeros(0, np.int64)
    return len(hits), np.unique(np.concatenate([edges[hits[:, 0]].ravel(), f[hits[:, 1]].ravel()]))


def smoothing_neighbours(n_vertices: int, faces: np.ndarray,
                         behind: np.ndarray | None = None) -> tuple[sp.csr_matrix, np.ndarray]:
    """The (n, n) 0/1 adjacency ``untangle`` smooths with, and each vertex's degree in it (at
    least 1): the triangles' vertex adjacency; with ``behind`` (n,) bool, a vertex outside it
    keeps only its neighbours outside it (see ``untangle``)."""
    adj = _ADJACENCY.get([faces], lambda: adjacency(n_vertices, np.asarray(faces, dtype=np.int64)), extra=n_vertices)
    if behind is not None:
        # a vertex in front is smoothed among its neighbours in front only
        coo = adj.tocoo()
        keep = behind[coo.row] | ~behind[coo.col]
        adj = sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=adj.shape)
    return adj, np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)


def untangle_start(vertices: np.ndarray, faces: np.ndarray, movable: np.ndarray,
                   moving: np.ndarray | None = None) -> tuple:
    """``untangle``'s first search: every triangle near the ``movable`` vertices (within four
    median edges of their box; movable or not, since a movable surface can cross a fixed one),
    their edges, that padding, and the crossings among them as (h, 5) vertex rows (edge,
    triangle).  ``moving`` (n,) bool: the vertices that are not where they were in a surface
    known to cross nowhere among ``faces`` (a pose of a clean rest face: the vertices the pose
    moves, and those of any crossing the rest has); only crossings involving them are searched
    for, since the others cannot cross."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    edge_len = float(np.median(segment_lengths(v, np.ascontiguousarray(f[:, 0]), np.ascontiguousarray(f[:, 1]))))
    pad = 4.0 * edge_len
    if len(f) and movable[f].all():
        local = f               # every vertex movable: every triangle lies in their box
    else:
        rows = faces_near(v, f, movable, pad)
        local = f if len(rows) == len(f) else f[rows]
    local_edges = edges_of(local)
    hits = _crossings(v, local_edges, local, moving)
    return local, local_edges, pad, np.concatenate([local_edges[hits[:, 0]], local[hits[:, 1]]], axis=1)


def untangle(vertices: np.ndarray, faces: np.ndarray, movable: np.ndarray, rounds: int = 12,
             step: float = 0.8, hidden: np.ndarray | None = None,
             behind: np.ndarray | None = None, patience: int | None = None,
             neighbours: tuple[sp.csr_matrix, np.ndarray] | None = None,
             start: tuple | None = None) -> tuple[np.ndarray, int]:
    """:func:`untangle_rows`, with the number of crossings left instead of their rows."""
    out, rows = untangle_rows(vertices, faces, movable, rounds, step, hidden, behind, patience, neighbours, start)
    return out, len(rows)


def untangle_rows(vertices: np.ndarray, faces: np.ndarray, movable: np.ndarray, rounds: int = 12,
                  step: float = 0.8, hidden: np.ndarray | None = None,
                  behind: np.ndarray | None = None, patience: int | None = None,
                  neighbours: tuple[sp.csr_matrix, np.ndarray] | None = None,
                  start: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth a mesh where it passes through itself: the vertices of every crossing edge and
    triangle (those ``movable``, (n,) bool) move ``step`` of the way to their neighbours' mean,
    round after round, until nothing crosses.  The triangles near the movable vertices are
    searched (movable or not); after each round only the edges and triangles that moved are
    searched again, against what lies near them (``_crossings_after_move``).
    ``hidden`` (n,) bool: where a crossing involves a hidden vertex (the mouth cavity), only its
    hidden vertices move, so the visible surface keeps its shape and the hidden one gives way.
    ``behind`` (n,) bool: a vertex outside it moves towards its neighbours outside it only (the
    lips are never pulled into the cavity behind them).  ``patience``: stop once the number of
    crossings has not reached a new low for that many rounds.  ``neighbours``: what
    ``smoothing_neighbours(len(vertices), faces, behind)`` returns, when the caller has it
    already (several calls on the same triangles share it); ``start``: what
    ``untangle_start(vertices, faces, movable)`` returns, likewise (calls from the same
    positions share the first search).
    Returns the vertices and the crossings left among the triangles searched, as (h, 5)
    vertex rows (edge, triangle)."""
    v = np.asarray(vertices, dtype=np.float64).copy()
    f = np.asarray(faces, dtype=np.int64)
    if not movable.any():
        return v, np.zeros((0, 5), np.int64)
    local, local_edges, pad, pair = start if start is not None else untangle_start(v, f, movable)
    adj, deg = neighbours if neighbours is not None else smoothing_neighbours(len(v), f, behind)
    fewest, since = len(pair), 0
    for _ in range(rounds):
        if len(pair) == 0:
            break
        if len(pair) < fewest:
            fewest, since = len(pair), 0
        elif patience is not None and since >= patience:
            break
        since += 1
        if hidden is None:
            involved = np.unique(pair)
        else:
            inner = hidden[pair].any(axis=1)
            hid_rows = pair[inner]
            involved = np.unique(np.concatenate([pair[~inner].ravel(), hid_rows[hidden[hid_rows]]]))
        involved = involved[movable[involved]]
        if len(involved) == 0:
            break
        mean = (adj[involved] @ v) / deg[involved, None]
        v[involved] += step * (mean - v[involved])
        pair = _crossings_after_move(v, local, local_edges, pair, involved, pad)
    return v, pair


def _crossings_after_move(v: np.ndarray, faces: np.ndarray, edges: np.ndarray, before: np.ndarray,
                          moved_ids: np.ndarray, pad: float) -> np.ndarray:
    """The crossings among ``faces`` (and their ``edges``) once the vertices ``moved_ids`` have
    moved, as (h, 5) vertex rows (edge, triangle): those of ``before`` that touch nothing that
    moved (unchanged), and every crossing of a moved edge or triangle, searched among the
    triangles and edges within ``pad`` of the moved vertices."""
    moved = np.zeros(len(v), bool)
    moved[moved_ids] = True
    kept = before[~moved[before].any(axis=1)]
    lo, hi = v[moved_ids].min(axis=0) - pad, v[moved_ids].max(axis=0) + pad
    near_f, near_e = rows_in_box(v, faces, lo, hi), rows_in_box(v, edges, lo, hi)
    f_near, e_near = faces[near_f], edges[near_e]
    h = _crossings(v, e_near, f_near, moved)
    rows = np.concatenate([kept, np.concatenate([e_near[h[:, 0]], f_near[h[:, 1]]], axis=1)], axis=0)
    return np.unique(rows, axis=0) if len(rows) else rows.reshape(0, 5)


def patch_from_template(vertices: np.ndarray, faces: np.ndarray, template: np.ndarray, bilaplacian,
                        rounds: int = 4, rings: int = 3, free: np.ndarray | None = None,
                        crossings: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Replace the parts of a mesh that pass through themselves by the template's own surface
    there, bent to fit what surrounds them.

    Where ``vertices`` cross (self_intersections), the crossing vertices and ``rings`` rings
    around them take the template's positions plus the smoothest displacement field (the
    bi-Laplacian ``bilaplacian``, (n, n), minimised) that meets the mesh's displacement from the
    template outside that region.  The template (same topology, same frame) is free of
    crossings, so its local shape undoes folds that neighbour-averaging cannot (a fitted lip
    corner folded over the other lip).  The region grows by two rings each round that still
    finds crossings; the result is the round with the fewest crossings (the input itself when
    no round had fewer).  ``free`` (n,) bool: vertices always solved for, never held (hidden
    parts not in ``faces`` that hang off the region).  Returns the vertices and the crossings
    left.  ``crossings``: the crossings of ``vertices`` among ``faces`` as (h, 5) vertex rows
    (what ``untangle_rows`` leaves), when the caller has them: the first search is skipped."""

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    t = np.asarray(template, dtype=np.float64)
    edges = unique_edges(f)
    if crossings is None:
        hits = _crossings(v, edges, f)
        rows = np.concatenate([edges[hits[:, 0]], f[hits[:, 1]]], axis=1)
    else:
        rows = np.asarray(crossings, np.int64).reshape(-1, 5)
    if len(rows) == 0:
        return v, 0
    adj = cached_adjacency(len(v), f)
    region = np.zeros(len(v), bool)
    if free is not None:
        region |= free
    held = ~region.copy()                # what the crossing search is about (not the free parts)
    pad = 4.0 * float(np.median(np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)))
    best, best_hits = v, len(rows)
    for r in range(rounds):
        region[rows.ravel()] = True
        for _ in range(rings + 2 * r):
            region |= (adj @ region.astype(float)) > 0
        fixed = np.flatnonzero(~region)
        disp = solve_with_fixed(bilaplacian, fixed, (v - t)[fixed])
        v = t + disp
        # only the region moved: search the triangles near it
        f_cur = f[faces_near(v, f, region & held, pad)]
        e_cur = unique_edges(f_cur)
        hits = _crossings(v, e_cur, f_cur)
        rows = np.concatenate([e_cur[hits[:, 0]], f_cur[hits[:, 1]]], axis=1)
        if len(rows) < best_hits:
            best, best_hits = v, len(rows)
        if len(rows) == 0:
            break
    return best, best_hits


def faces_near(vertices: np.ndarray, faces: np.ndarray, moved: np.ndarray, pad: float) -> np.ndarray:
    """Row indices of the triangles that could meet what ``moved`` ((n,) bool) covers: those
    inside the moved vertices' bounding box grown by ``pad`` (a moving surface can pass
    through a still one, so still triangles near the motion count too)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    lo, hi = masked_box(v, np.ascontiguousarray(moved, np.bool_))
    if not lo[0] <= hi[0]:
        return np.zeros(0, np.int64)          # nothing moved
    return np.flatnonzero(rows_in_box(v, np.ascontiguousarray(faces, np.int64), lo - pad, hi + pad))

"""The edge-through-triangle search behind :mod:`toonface.geom.intersections`, compiled with
numba (one pass over a uniform grid of the triangles' boxes; no candidate list is built, which
was most of the vectorised search's time and memory).

The segment test is Moller-Trumbore with the same arithmetic and margins as before, so the
crossings found are the same pairs (tests/test_intersections_oracle.py checks them against a
brute-force signed-volume oracle).  Compiled on first use and cached by numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit

MARGIN = 1e-9      # barycentric and segment-parameter margin: touching is not crossing
EPS = 1e-12        # |det| below this: the segment is parallel to the triangle


@njit(cache=True, nogil=True)
def cell_key(x, y, z):
    """One int64 per grid cell (x, y, z)."""
    return (x * 1_000_003 + y) * 1_000_033 + z


@njit(cache=True, nogil=True)
def segment_hits(p0, p1, a, b, c):
    """Segment p0-p1 crosses triangle abc strictly inside (Moller-Trumbore)."""
    d0, d1, d2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    e10, e11, e12 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    e20, e21, e22 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    h0 = d1 * e22 - d2 * e21
    h1 = d2 * e20 - d0 * e22
    h2 = d0 * e21 - d1 * e20
    det = e10 * h0 + e11 * h1 + e12 * h2
    if not abs(det) > EPS:
        return False
    inv = 1.0 / det
    s0, s1, s2 = p0[0] - a[0], p0[1] - a[1], p0[2] - a[2]
    u = inv * (s0 * h0 + s1 * h1 + s2 * h2)
    q0 = s1 * e12 - s2 * e11
    q1 = s2 * e10 - s0 * e12
    q2 = s0 * e11 - s1 * e10
    v = inv * (d0 * q0 + d1 * q1 + d2 * q2)
    t = inv * (e20 * q0 + e21 * q1 + e22 * q2)
    return u > MARGIN and v > MARGIN and u + v < 1 - MARGIN and t > MARGIN and t < 1 - MARGIN


DENSE_CELLS = 4_000_000   # the most cells a search grid has (wider cells past it)


@njit(cache=True, nogil=True)
def search_window(v, edges, f):
    """(lo, hi) (3,) the box where an edge of ``edges`` and a triangle of ``f`` can meet: the
    intersection of the edges' and the triangles' bounding boxes (lo > hi on some axis: none)."""
    lo = np.empty(3)
    hi = np.empty(3)
    for ax in range(3):
        elo, ehi, tlo, thi = np.inf, -np.inf, np.inf, -np.inf
        for e in range(edges.shape[0]):
            for k in range(2):
                x = v[edges[e, k], ax]
                elo = min(elo, x)
                ehi = max(ehi, x)
        for t in range(f.shape[0]):
            for k in range(3):
                x = v[f[t, k], ax]
                tlo = min(tlo, x)
                thi = max(thi, x)
        lo[ax] = max(elo, tlo)
        hi[ax] = min(ehi, thi)
    return lo, hi


@njit(cache=True, nogil=True)
def crossing_pairs(v, edges, f, size, moving):
    """(k,) int64 keys ``e * len(f) + t``, unsorted and each once, of every edge ``e`` of
    ``edges`` (m, 2) that passes strictly through a triangle ``t`` of ``f`` (t, 3) it does not
    touch; ``v`` (n, 3) float64 positions, ``size`` the grid's cell width.  ``moving`` (n,)
    bool, or empty for all: only pairs where the edge or the triangle has a moving vertex are
    tested (the caller knows the rest crosses nowhere else).  A pair is tested
    in the first grid cell both boxes touch, so it is tested once.  The grid covers only the
    box where edges and triangles can meet (``search_window``: a few moved edges against many
    triangles grid only the triangles near them), as a dense array of cells
    (``crossing_pairs_dense``); where that box would need more than ``DENSE_CELLS`` cells of
    ``size``, the cells are made wider (the pairs found do not depend on the width)."""
    lo, hi = search_window(v, edges, f)
    cells = 1.0
    for ax in range(3):
        if lo[ax] > hi[ax]:
            return np.empty(0, np.int64)
        cells *= np.floor((hi[ax] - lo[ax]) / size) + 1.0
    while cells > DENSE_CELLS:
        size *= 1.5
        cells = 1.0
        for ax in range(3):
            cells *= np.floor((hi[ax] - lo[ax]) / size) + 1.0
    # walked in the grid's order, neighbouring edges and triangles share cells and cache lines
    # (15-20 % faster on the rig's searches than the meshes' own order); the keys are the
    # callers' rows
    order_e = grid_order(v, edges, size, lo, hi)
    order_t = grid_order(v, f, size, lo, hi)
    keys = crossing_pairs_dense(v, edges[order_e], f[order_t], size, lo, hi, moving)
    nt = f.shape[0]
    for k in range(keys.shape[0]):
        keys[k] = order_e[keys[k] // nt] * nt + order_t[keys[k] % nt]
    return keys


@njit(cache=True, nogil=True)
def grid_order(v, rows, size, lo, hi):
    """(r,) the rows of ``rows`` (edges or triangles, vertex ids) in the order of the grid cell
    (``size`` wide over ``lo``..``hi``, clamped) of their centroid, x then y then z: a counting
    sort, stable."""
    dims = np.empty(3, np.int64)
    for ax in range(3):
        dims[ax] = np.int64(np.floor((hi[ax] - lo[ax]) / size)) + 1
    ncell = dims[0] * dims[1] * dims[2]
    key = np.empty(rows.shape[0], np.int64)
    count = np.zeros(ncell + 1, np.int64)
    for r in range(rows.shape[0]):
        k = 0
        for ax in range(3):
            mid = 0.0
            for j in range(rows.shape[1]):
                mid += v[rows[r, j], ax]
            c = np.int64(np.floor((mid / rows.shape[1] - lo[ax]) / size))
            k = k * dims[ax] + min(dims[ax] - 1, max(np.int64(0), c))
        key[r] = k
        count[k + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    order = np.empty(rows.shape[0], np.int64)
    for r in range(rows.shape[0]):
        order[count[key[r]]] = r
        count[key[r]] += 1
    return order


@njit(cache=True, nogil=True)
def crossing_pairs_dense(v, edges, f, size, lo, hi, moving):
    """``crossing_pairs`` on a dense grid over the box ``lo``..``hi`` (``search_window``, or
    any box holding every place an edge and a triangle can meet): the triangles listed per
    cell by a counting sort (cell ``c``'s are ``owners[start[c]:start[c + 1]]``), no sorting or
    lookup.  Triangles and edges outside the box are skipped; cell indices are clamped to it,
    which leaves the first cell two overlapping boxes share where it was (it lies in the box).
    Each cell lists its moving triangles first (``owners[start[c]:split[c]]``), so a still
    edge walks those only."""
    ne, nt = edges.shape[0], f.shape[0]
    every = moving.shape[0] == 0
    dims = np.empty(3, np.int64)
    for ax in range(3):
        dims[ax] = np.int64(np.floor((hi[ax] - lo[ax]) / size)) + 1
    ncell = dims[0] * dims[1] * dims[2]
    tlo = np.empty((nt, 3), np.int64)
    thi = np.empty((nt, 3), np.int64)
    tmin = np.empty((nt, 3))
    tmax = np.empty((nt, 3))
    inside = np.empty(nt, np.bool_)
    start = np.zeros(ncell + 1, np.int64)
    for t in range(nt):
        inside[t] = True
        for ax in range(3):
            a, b, c = v[f[t, 0], ax], v[f[t, 1], ax], v[f[t, 2], ax]
            low = min(a, min(b, c))
            high = max(a, max(b, c))
            tmin[t, ax] = low
            tmax[t, ax] = high
            if low > hi[ax] or high < lo[ax]:
                inside[t] = False
            tlo[t, ax] = max(np.int64(0), np.int64(np.floor((low - lo[ax]) / size)))
            thi[t, ax] = min(dims[ax] - 1, np.int64(np.floor((high - lo[ax]) / size)))
        if not inside[t]:
            continue
        for x in range(tlo[t, 0], thi[t, 0] + 1):
            for y in range(tlo[t, 1], thi[t, 1] + 1):
                for z in range(tlo[t, 2], thi[t, 2] + 1):
                    start[(x * dims[1] + y) * dims[2] + z + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    owners = np.empty(start[ncell], np.int64)
    fill = start[:ncell].copy()
    tmoves = np.empty(nt, np.bool_)
    for t in range(nt):
        tmoves[t] = every or moving[f[t, 0]] or moving[f[t, 1]] or moving[f[t, 2]]
    split = fill
    for moved_pass in (True, False):
        for t in range(nt):
            if not inside[t] or tmoves[t] != moved_pass:
                continue
            for x in range(tlo[t, 0], thi[t, 0] + 1):
                for y in range(tlo[t, 1], thi[t, 1] + 1):
                    for z in range(tlo[t, 2], thi[t, 2] + 1):
                        c = (x * dims[1] + y) * dims[2] + z
                        owners[fill[c]] = t
                        fill[c] += 1
        if moved_pass:
            split = fill.copy()
    out = np.empty(64, np.int64)
    count = 0
    elo = np.empty(3, np.int64)
    ehi = np.empty(3, np.int64)
    emin = np.empty(3)
    emax = np.empty(3)
    for e in range(ne):
        i, j = edges[e, 0], edges[e, 1]
        outside = False
        for ax in range(3):
            emin[ax] = min(v[i, ax], v[j, ax])
            emax[ax] = max(v[i, ax], v[j, ax])
            if emin[ax] > hi[ax] or emax[ax] < lo[ax]:
                outside = True
            elo[ax] = max(np.int64(0), np.int64(np.floor((emin[ax] - lo[ax]) / size)))
            ehi[ax] = min(dims[ax] - 1, np.int64(np.floor((emax[ax] - lo[ax]) / size)))
        if outside:
            continue
        emoves = every or moving[i] or moving[j]
        for x in range(elo[0], ehi[0] + 1):
            for y in range(elo[1], ehi[1] + 1):
                for z in range(elo[2], ehi[2] + 1):
                    c = (x * dims[1] + y) * dims[2] + z
                    for s in range(start[c], start[c + 1] if emoves else split[c]):
                        t = owners[s]
                        # each pair once: in the first cell both boxes share
                        if x != max(elo[0], tlo[t, 0]) or y != max(elo[1], tlo[t, 1]) or z != max(elo[2], tlo[t, 2]):
                            continue
                        a, b, cc = f[t, 0], f[t, 1], f[t, 2]
                        if a == i or a == j or b == i or b == j or cc == i or cc == j:
                            continue
                        if (emin[0] > tmax[t, 0] or emax[0] < tmin[t, 0] or emin[1] > tmax[t, 1]
                                or emax[1] < tmin[t, 1] or emin[2] > tmax[t, 2] or emax[2] < tmin[t, 2]):
                            continue
                        if segment_hits(v[i], v[j], v[a], v[b], v[cc]):
                            if count == out.shape[0]:
                                bigger = np.empty(2 * count, np.int64)
                                bigger[:count] = out
                                out = bigger
                            out[count] = e * nt + t
                            count += 1
    return out[:count]


@njit(cache=True, nogil=True)
def rows_in_box(v, rows, lo, hi):
    """(len(rows),) bool: the rows of ``rows`` (r, k) vertex indices (triangles, edges) whose
    vertices' bounding box meets the box ``lo``..``hi`` (3,) (closed: touching counts).  The
    same comparisons as ``np.all((v[rows].min(1) <= hi) & (v[rows].max(1) >= lo), axis=1)``,
    without the (r, k, 3) gather."""
    r, k = rows.shape[0], rows.shape[1]
    out = np.empty(r, np.bool_)
    for i in range(r):
        inside = True
        for ax in range(3):
            first = v[rows[i, 0], ax]
            low, high = first, first
            for j in range(1, k):
                x = v[rows[i, j], ax]
                low = min(low, x)
                high = max(high, x)
            if not (low <= hi[ax] and high >= lo[ax]):
                inside = False
                break
        out[i] = inside
    return out


@njit(cache=True, nogil=True)
def segment_lengths(v, a, b):
    """(k,) lengths of the segments from ``v[a]`` to ``v[b]`` ((k,) vertex ids each): the same
    arithmetic as ``np.linalg.norm(v[a] - v[b], axis=1)``, without the (k, 3) gathers."""
    out = np.empty(a.shape[0])
    for k in range(a.shape[0]):
        dx = v[a[k], 0] - v[b[k], 0]
        dy = v[a[k], 1] - v[b[k], 1]
        dz = v[a[k], 2] - v[b[k], 2]
        out[k] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@njit(cache=True, nogil=True)
def masked_box(v, mask):
    """(lo, hi) (3,) the bounding box of the vertices ``mask`` (n,) bool marks (lo > hi where
    it marks none): ``v[mask].min(axis=0)``, ``.max(axis=0)`` without the copy."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(v.shape[0]):
        if mask[i]:
            for ax in range(3):
                lo[ax] = min(lo[ax], v[i, ax])
                hi[ax] = max(hi[ax], v[i, ax])
    return lo, hi


@njit(cache=True, nogil=True)
def pose_motion(posed, rest, threshold):
    """(n,) bool twice: the vertices ``posed`` moves off ``rest`` farther than ``threshold``
    (the distance as ``np.linalg.norm`` computes it), and those it moves at all."""
    n = posed.shape[0]
    far = np.empty(n, np.bool_)
    any_ = np.empty(n, np.bool_)
    for i in range(n):
        dx = posed[i, 0] - rest[i, 0]
        dy = posed[i, 1] - rest[i, 1]
        dz = posed[i, 2] - rest[i, 2]
        far[i] = np.sqrt(dx * dx + dy * dy + dz * dz) > threshold
        any_[i] = posed[i, 0] != rest[i, 0] or posed[i, 1] != rest[i, 1] or posed[i, 2] != rest[i, 2]
    return far, any_

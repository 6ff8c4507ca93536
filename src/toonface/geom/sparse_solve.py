"""Solves of a factored sparse system for many right-hand sides at once.

Every factorisation in the geometry (deformation transfer, the bi-Laplacian fills, the spatial
fields) is a SciPy ``SuperLU`` object, factored once and solved for many columns: a transfer's
52 shapes times 3 coordinates, a lip fill's shapes.  ``SuperLU.solve`` lets go of the GIL, so
the columns are split over the machine's cores in threads (geom/threads.py's pool; on the 2-core machine a transfer's
132 columns solved in two halves took 26 ms against 61 ms in one call).  BLAS stays at one
thread meanwhile: SuperLU's triangular solves ran 4-10x slower with two OpenBLAS threads on a
2-core machine that had other work.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import ThreadpoolController

from toonface.geom.threads import CORES, worker_pool

SOLVE_THREADS = CORES
COLUMNS_PER_THREAD = 6     # fewer columns than this per thread are solved in one call


@lru_cache(maxsize=1)
def _blas() -> ThreadpoolController:
    """Found once: threadpool_limits looks the libraries up per call (0.7 ms)."""
    return ThreadpoolController()


def factor_spd(matrix: sp.spmatrix):
    """SuperLU factorisation of a sparse symmetric positive definite matrix: a symmetric
    ordering (minimum degree on A^T + A) and no pivoting, which keeps the symmetric structure
    (on the rigs' bi-Laplacian fills 2-3x faster than SuperLU's default COLAMD ordering with
    partial pivoting, and a quarter to a half less fill)."""
    return spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True})


def solve_columns(lu, rhs: np.ndarray) -> np.ndarray:
    """``lu.solve(rhs)`` for a factorisation ``lu`` (SciPy ``SuperLU``) and ``rhs`` (n,) or
    (n, k): the columns split into :data:`SOLVE_THREADS` blocks solved side by side when there
    are enough of them, one BLAS thread each, into one column-major result.  Same values as one
    call (each column's solve is independent of the others)."""
    b = np.asarray(rhs, dtype=np.float64)
    with _blas().limit(limits=1, user_api="blas"):
        if b.ndim == 1 or SOLVE_THREADS < 2 or b.shape[1] < SOLVE_THREADS * COLUMNS_PER_THREAD:
            return np.asarray(lu.solve(np.asfortranarray(b)))
        bounds = np.linspace(0, b.shape[1], SOLVE_THREADS + 1).astype(int)
        out = np.empty(b.shape, order="F")

        def solve_block(k: int) -> None:
            # each thread writes its own columns of the one (column-major) result
            lo, hi = bounds[k], bounds[k + 1]
            out[:, lo:hi] = lu.solve(np.asfortranarray(b[:, lo:hi]))

        list(worker_pool().map(solve_block, range(SOLVE_THREADS)))
    return out

"""Solves of a factored sparse system for many right-hand sides at once.

Every factorisation in the geometry (deformation transfer, the bi-Laplacian fills, the spatial
fields) is a SciPy ``SuperLU`` object, factored once and solved for many columns: a transfer's
52 shapes times 3 coordinates, a lip fill's shapes.  ``SuperLU.solve`` lets go of the GIL, so
the columns are split over the machine's cores in threads (on the 2-core machine a transfer's
132 columns solved in two halves took 26 ms against 61 ms in one call).  BLAS stays at one
thread meanwhile: SuperLU's triangular solves ran 4-10x slower with two OpenBLAS threads on a
2-core machine that had other work.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import ThreadpoolController

SOLVE_THREADS = max(1, min(2, os.cpu_count() or 1))
COLUMNS_PER_THREAD = 6     # fewer columns than this per thread are solved in one call

_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_BLAS: ThreadpoolController | None = None    # found once: threadpool_limits looks the libraries up per call (0.7 ms)


def _forget_pool() -> None:
    """A forked child has none of the parent's threads: it starts its own pool when it needs one."""
    global _POOL, _POOL_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_pool)


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=SOLVE_THREADS, thread_name_prefix="toonface-solve")
        return _POOL


def _blas() -> ThreadpoolController:
    global _BLAS
    with _POOL_LOCK:
        if _BLAS is None:
            _BLAS = ThreadpoolController()
        return _BLAS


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
    are enough of them, one BLAS thread each.  Same result as one call (each column's solve is
    independent of the others)."""
    b = np.asarray(rhs, dtype=np.float64)
    with _blas().limit(limits=1, user_api="blas"):
        if b.ndim == 1 or SOLVE_THREADS < 2 or b.shape[1] < SOLVE_THREADS * COLUMNS_PER_THREAD:
            return np.asarray(lu.solve(np.asfortranarray(b)))
        blocks = np.array_split(np.arange(b.shape[1]), SOLVE_THREADS)
        parts = list(_pool().map(lambda cols: lu.solve(np.asfortranarray(b[:, cols])), blocks))
    return np.hstack(parts)

"""geom/sparse_solve.py: the SPD factorisation and the many-column solve split over threads."""
import os
import signal
import sys
import time

import numpy as np
import pytest
import scipy.sparse as sp

from toonface.geom.sparse_solve import COLUMNS_PER_THREAD, SOLVE_THREADS, factor_spd, solve_columns


def _system(n: int = 300) -> sp.csc_matrix:
    """A 2D grid Laplacian plus identity: sparse, symmetric positive definite."""
    side = int(np.sqrt(n))
    lap1 = sp.diags([np.full(side, 2.0), np.full(side - 1, -1.0), np.full(side - 1, -1.0)], [0, 1, -1])
    eye = sp.identity(side)
    return (sp.kron(lap1, eye) + sp.kron(eye, lap1) + sp.identity(side * side)).tocsc()


@pytest.mark.parametrize("columns", [1, 3, 2 * SOLVE_THREADS * COLUMNS_PER_THREAD + 5])
def test_solve_columns_solves_every_column(columns):
    """Each column of the answer solves its own right-hand side, as one SuperLU call would,
    however the columns are split over the threads (a single column, a few, many)."""
    a = _system()
    b = np.random.default_rng(columns).normal(size=(a.shape[0], columns))
    lu = factor_spd(a)
    x = solve_columns(lu, b)
    assert x.shape == b.shape
    assert np.abs(a @ x - b).max() < 1e-10
    assert np.allclose(x, lu.solve(np.asfortranarray(b)), atol=1e-12)
    assert np.allclose(solve_columns(lu, b[:, 0]), x[:, 0], atol=1e-12)       # a 1-D right-hand side


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "darwin", reason="needs fork")
def test_solve_columns_in_a_forked_child():
    """A child forked after the parent's pool started makes its own (the parent's threads are
    not in the child: submitting to the inherited pool would hang)."""
    a = _system()
    b = np.random.default_rng(1).normal(size=(a.shape[0], 4 * SOLVE_THREADS * COLUMNS_PER_THREAD))
    lu = factor_spd(a)
    x = solve_columns(lu, b)
    pid = os.fork()
    if pid == 0:
        ok = np.allclose(solve_columns(lu, b), x)
        os._exit(0 if ok else 1)
    for _ in range(300):                   # 30 s at most: a hung child is killed, and fails
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child's solve hung")
    assert os.waitstatus_to_exitcode(status) == 0

"""geom.deformation_transfer.transfer_with_handles: Eq. 16 with fixed vertices and equality rows."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toonface.geom.deformation_transfer import transfer_with_handles


def grid(n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel()) * np.cos(2 * y.ravel())])
    ids = np.arange(n * n).reshape(n, n)
    a, b, c, d = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel(), ids[1:, :-1].ravel(), ids[1:, 1:].ravel()
    return v, np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def test_reproduces_the_source_on_its_own_neutral():
    v, f = grid()
    disp = np.column_stack([np.zeros(len(v)), np.zeros(len(v)), 0.2 * v[:, 0] * v[:, 1]])
    border = np.flatnonzero((v[:, 0] == 0) | (v[:, 0] == 1) | (v[:, 1] == 0) | (v[:, 1] == 1))
    out = transfer_with_handles(v, (v + disp)[None], v, f, border, disp[border][None])[0]
    assert np.allclose(out, disp, atol=1e-6)


def test_equality_rows_hold_exactly_and_rotate_with_the_target():
    v, f = grid()
    bump = np.exp(-20 * ((v[:, 0] - 0.5) ** 2 + (v[:, 1] - 0.5) ** 2))
    source = v + np.column_stack([np.zeros(len(v)), 0.05 * bump, 0.1 * bump])
    border = np.flatnonzero((v[:, 0] == 0) | (v[:, 1] == 0))
    centre, other = 40, 22
    rows = sp.csr_matrix(([1.0, -1.0], ([0, 0], [centre, other])), shape=(1, len(v)))
    want = np.array([[[0.0, 0.3, 0.02]]])
    out = transfer_with_handles(v, source[None], v, f, border, np.zeros((1, len(border), 3)), rows, want)[0]
    posed = v + out
    assert np.allclose(posed[centre] - posed[other], want[0, 0], atol=1e-9)
    assert np.allclose(out[border], 0.0)
    # the same on a turned, scaled target: the answer turns and scales with it
    angle = 0.7
    r = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    target = 2.0 * v @ r.T
    turned = transfer_with_handles(v, source[None], target, f, border, np.zeros((1, len(border), 3)), rows,
                                   2.0 * want @ r.T)[0]
    assert np.allclose(turned, 2.0 * out @ r.T, atol=1e-7)


def test_equality_rows_meet_their_values_exactly_all_or_a_subset():
    """geom/deformation_transfer.EqualityRows: after the correction, C x = d holds (for all
    rows or an active subset), and x moves least in S's norm (the constrained minimiser)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from toonface.geom.deformation_transfer import EqualityRows

    rng = np.random.default_rng(3)
    n = 40
    a = sp.random(80, n, density=0.2, random_state=4) + sp.identity(80, format="csr")[:, :n]
    s = (a.T @ a + 1e-3 * sp.identity(n)).tocsc()
    b = rng.normal(size=n)
    x = spla.splu(s).solve(b)
    c = sp.random(5, n, density=0.3, random_state=5).tocsr()
    d = rng.normal(size=5)
    rows = EqualityRows(spla.splu(s), c)
    fixed = x - rows.correction(c @ x - d)
    assert np.allclose(c @ fixed, d)
    # the KKT solution of min x'Sx/2 - b'x subject to Cx = d
    kkt = sp.bmat([[s, c.T], [c, None]]).tocsc()
    assert np.allclose(fixed, spla.spsolve(kkt, np.r_[b, d])[:n])
    act = np.array([True, False, True, False, False])
    part = x - rows.correction((c @ x - d)[act], act)
    assert np.allclose((c @ part)[act], d[act])

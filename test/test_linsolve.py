"""linsolve.SpdFactor on both backends (MKL PARDISO when installed, the SuperLU fallback):
one pattern refactorised, several right-hand sides, not-positive-definite matrices refused
(the shell's Newton relies on it) and a valid factor after a refusal."""

import numpy as np
import pytest
import scipy.sparse as sp

from mannequin.physics import linsolve

BACKENDS = ["superlu"] + (["pardiso"] if linsolve.HAVE_PARDISO else [])


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    monkeypatch.setattr(linsolve, "USE_PARDISO", request.param == "pardiso")
    return request.param


def _grid_laplacian(n=12, shift=0.5):
    """SPD 2-D grid Laplacian + shift I (n^2 unknowns)."""
    t = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    return (sp.kron(t, sp.identity(n)) + sp.kron(sp.identity(n), t) + shift * sp.identity(n * n)).tocsc()


def test_refactorise_and_solve(backend):
    a = _grid_laplacian()
    low = linsolve.lower_pattern(a)
    f = linsolve.SpdFactor(low)
    assert f.backend == backend
    b = np.random.default_rng(0).standard_normal((a.shape[0], 3))
    for scale in (1.0, 4.0):
        f.factorize(scale * low.data)
        x = f.solve(b)
        assert x.shape == b.shape
        assert np.abs(scale * a @ x - b).max() < 1e-12 * np.abs(b).max() * 10
        assert np.allclose(f.solve(b[:, 1]), x[:, 1], rtol=0, atol=1e-13)


def test_not_positive_definite_is_refused_and_recovered(backend):
    a = _grid_laplacian()
    low = linsolve.lower_pattern(a)
    f = linsolve.SpdFactor(low)
    b = np.ones(a.shape[0])
    # barely indefinite (one eigenvalue below zero: the smallest is 0.5 + 2 (2 - 2 cos(pi/13)))
    lam_min = 0.5 + 4 * (1 - np.cos(np.pi / 13))
    shifted = linsolve.lower_pattern(a - (lam_min + 1e-3) * sp.identity(a.shape[0]))
    assert shifted.nnz == low.nnz
    with pytest.raises(linsolve.NotPositiveDefinite):
        f.factorize(shifted.data)
    with pytest.raises(RuntimeError, match="factorize"):
        f.solve(b)
    f.factorize(low.data)  # the same handle works again after a refusal
    assert np.abs(a @ f.solve(b) - b).max() < 1e-12
    with pytest.raises(linsolve.NotPositiveDefinite):
        f.factorize(-low.data)
    # singular (semidefinite): a zero row and column with the diagonal entry stored
    sing = a.tolil()
    sing[0, :] = 0.0
    sing[:, 0] = 0.0
    sing = linsolve.lower_pattern(sp.csc_matrix(sing))
    data = np.zeros(low.nnz)
    pos = {
        (r, c): k
        for c in range(low.shape[1])
        for k, r in zip(range(low.indptr[c], low.indptr[c + 1]), low.indices[low.indptr[c] : low.indptr[c + 1]])
    }
    sc = sing.tocoo()
    for r, c, v in zip(sc.row, sc.col, sc.data):
        data[pos[(r, c)]] = v
    with pytest.raises(linsolve.NotPositiveDefinite):
        f.factorize(data)


def test_pattern_without_a_diagonal_entry_is_never_positive_definite(backend):
    a = sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 2.0]]))
    low = linsolve.lower_pattern(a)
    low.eliminate_zeros()
    f = linsolve.SpdFactor(low)
    with pytest.raises(linsolve.NotPositiveDefinite):
        f.factorize(low.data)


def test_solve_heavy_systems_take_superlu(backend):
    # supernodal=False (the Laplacian's): the backend with the cheaper solves on small systems
    a = _grid_laplacian(6)
    assert linsolve.SpdFactor.of(a, supernodal=False).backend == "superlu"


def test_solve_spd_and_of(backend):
    a = _grid_laplacian(6)
    b = np.arange(a.shape[0], dtype=float)
    assert np.abs(a @ linsolve.solve_spd(a, b) - b).max() < 1e-10
    with pytest.raises(linsolve.NotPositiveDefinite):
        linsolve.SpdFactor.of(-a)
    with pytest.raises(ValueError, match="square"):
        linsolve.SpdFactor(sp.csc_matrix((3, 4)))


def test_many_handles_are_released():
    # every PARDISO handle frees its memory when collected; many in a row must not fail
    a = _grid_laplacian(8)
    for _ in range(50):
        linsolve.SpdFactor.of(a).solve(np.ones(a.shape[0]))


def test_bench_measure_small_system():
    from bench import bench_linsolve as bl

    a = _grid_laplacian(10)
    rows = bl.measure(
        "grid", a, np.ones(a.shape[0]), exact=a - 2.0 * sp.identity(a.shape[0]), reps=1, only=["linsolve"]
    )
    assert {r["backend"].split(":")[0] for r in rows} == {"linsolve"}
    for r in rows:
        if r["available"]:
            assert r["residual"] < 1e-12 and r["detects_indefinite"] is True
            assert r["exact_hessian_says"] == "not positive definite"

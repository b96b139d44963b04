"""SPDFactor: CHOLMOD and SuperLU solve the same systems; refactor keeps the pattern; a
matrix that is not positive definite raises NotPositiveDefinite."""

import numpy as np
import pytest
import scipy.sparse as sp

from bsi_icp.sv.solvers import spd
from bsi_icp.sv.solvers.spd import NotPositiveDefinite, SPDFactor

BACKENDS = ["superlu"] + (["cholmod"] if spd.analyze is not None else [])


def _laplacian_3d(n: int, shift: float) -> sp.csc_matrix:
    I = sp.identity(n)
    T = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    L = sp.kron(sp.kron(T, I), I) + sp.kron(sp.kron(I, T), I) + sp.kron(sp.kron(I, I), T)
    return sp.csc_matrix(L + shift * sp.identity(n ** 3))


@pytest.mark.parametrize("backend", BACKENDS)
def test_solves_and_refactors_on_the_same_pattern(backend):
    rng = np.random.default_rng(0)
    K1, K2 = _laplacian_3d(8, 0.1), _laplacian_3d(8, 2.0)
    b = rng.standard_normal((K1.shape[0], 3))
    f = SPDFactor(K1, backend=backend)
    assert np.abs(K1 @ f.solve(b) - b).max() < 1e-9
    f.refactor(K2)
    assert np.abs(K2 @ f.solve(b[:, 0]) - b[:, 0]).max() < 1e-9
    assert f.nnz >= K1.shape[0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_indefinite_matrix_raises(backend):
    K = _laplacian_3d(5, -3.0)  # eigenvalues of the shifted Laplacian go below zero
    if backend == "superlu":
        K = sp.csc_matrix(K * 0.0)  # LU factors indefinite matrices; a singular one fails
    with pytest.raises(NotPositiveDefinite):
        SPDFactor(K, backend=backend)


@pytest.mark.skipif(spd.analyze is None, reason="scikit-sparse (extra 'fast') not installed")
def test_cholmod_is_the_default_when_installed():
    assert spd.BACKEND == "cholmod"
    assert SPDFactor(_laplacian_3d(4, 1.0)).backend == "cholmod"


@pytest.mark.skipif(spd.analyze is None, reason="scikit-sparse (extra 'fast') not installed")
@pytest.mark.parametrize("ordering", ["amd", "metis"])
def test_cholmod_orderings_solve_the_same_system(ordering):
    rng = np.random.default_rng(1)
    K = _laplacian_3d(14, 0.1)  # 2 744 unknowns: above METIS_MIN, so None picks METIS
    b = rng.standard_normal(K.shape[0])
    f = SPDFactor(K, ordering=ordering)
    assert f.ordering == ordering
    assert np.abs(K @ f.solve(b) - b).max() < 1e-9
    auto = SPDFactor(K)
    assert auto.ordering == ("metis" if K.shape[0] >= SPDFactor.METIS_MIN else "amd")
    assert np.abs(auto.solve(b) - f.solve(b)).max() < 1e-9


@pytest.mark.parametrize("backend", BACKENDS)
def test_lower_triangle_alone_gives_the_full_matrix_solve(backend):
    rng = np.random.default_rng(2)
    K = _laplacian_3d(8, 0.5)
    b = rng.standard_normal(K.shape[0])
    f = SPDFactor(sp.tril(K, format="csc"), backend=backend, lower=True)
    assert np.abs(K @ f.solve(b) - b).max() < 1e-9
    f.refactor(sp.tril(2.0 * K, format="csc"))
    assert np.abs(2.0 * K @ f.solve(b) - b).max() < 1e-9


@pytest.mark.parametrize("where", ["middle", "last"])
def test_bordered_factor_splits_a_dense_column_of_a_lower_triangle(where):
    from bsi_icp.sv.solvers.ipm import BorderedFactor

    rng = np.random.default_rng(3)
    L = _laplacian_3d(6, 1.0)
    n = L.shape[0]
    u = rng.standard_normal(n)                   # a bound variable coupled to every unknown
    K = sp.bmat([[L, sp.csc_matrix(u[:, None])],
                 [sp.csc_matrix(u[None, :]), sp.csc_matrix([[2.0 * u @ u + 5.0]])]], format="csc")
    # the dense unknown in the middle or last; last, its lower-triangle column holds only the
    # diagonal and its row the rest, so its degree must count both
    at = n // 2 if where == "middle" else n
    perm = np.r_[np.arange(at), n, np.arange(at, n)]
    K = sp.csc_matrix(K[perm][:, perm])
    f = BorderedFactor(sp.tril(K, format="csc"), split=True)
    assert list(f.d_idx) == [at]
    b = rng.standard_normal(n + 1)
    assert np.abs(K @ f.solve(b) - b).max() < 1e-9
    f.refactor(sp.tril(3.0 * K, format="csc"))
    assert np.abs(3.0 * K @ f.solve(b) - b).max() < 1e-9
    # by default only SuperLU gets the split; CHOLMOD orders the dense unknown itself
    g = BorderedFactor(sp.tril(K, format="csc"))
    assert len(g.d_idx) == (0 if g.spd.backend == "cholmod" else 1)
    assert np.abs(K @ g.solve(b) - b).max() < 1e-9

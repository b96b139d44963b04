"""SPDFactor: PARDISO, CHOLMOD and SuperLU solve the same systems; refactor keeps the pattern; a
matrix that is not positive definite raises NotPositiveDefinite."""

import numpy as np
import pytest
import scipy.sparse as sp

from bsi_icp.errors import ConfigError
from bsi_icp.sv.solvers import pardiso, spd
from bsi_icp.sv.solvers.spd import NotPositiveDefinite, SPDFactor

BACKENDS = (["superlu"] + (["cholmod"] if spd.analyze is not None else [])
            + (["pardiso"] if pardiso.library() is not None else []))


def _laplacian_grid(nx: int, ny: int, nz: int, shift: float) -> sp.csc_matrix:
    """The 7-point Laplacian of an nx × ny × nz grid plus ``shift`` I."""
    T = [sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1]) for n in (nx, ny, nz)]
    I = [sp.identity(n) for n in (nx, ny, nz)]
    L = sp.kron(sp.kron(T[0], I[1]), I[2]) + sp.kron(sp.kron(I[0], T[1]), I[2]) + sp.kron(sp.kron(I[0], I[1]), T[2])
    return sp.csc_matrix(L + shift * sp.identity(nx * ny * nz))


def _laplacian_3d(n: int, shift: float) -> sp.csc_matrix:
    return _laplacian_grid(n, n, n, shift)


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


def test_default_backend_is_the_fastest_installed_and_can_be_chosen(monkeypatch):
    spd.default_backend.cache_clear()
    monkeypatch.delenv("BSI_ICP_SPD", raising=False)
    try:
        want = ("pardiso" if pardiso.library() is not None else
                "cholmod" if spd.analyze is not None else "superlu")
        assert spd.default_backend() == want
        assert SPDFactor(_laplacian_3d(4, 1.0)).backend == want
        spd.default_backend.cache_clear()
        monkeypatch.setenv("BSI_ICP_SPD", "superlu")
        assert SPDFactor(_laplacian_3d(4, 1.0)).backend == "superlu"
        spd.default_backend.cache_clear()
        monkeypatch.setenv("BSI_ICP_SPD", "umfpack")
        with pytest.raises(ConfigError, match="BSI_ICP_SPD"):
            spd.default_backend()
    finally:
        spd.default_backend.cache_clear()


@pytest.mark.parametrize("backend", [b for b in BACKENDS if b != "superlu"])
def test_a_diagonal_left_out_of_the_pattern_is_not_positive_definite(backend):
    # PARDISO needs every diagonal entry stored: an absent one is an explicit zero (a zero
    # pivot), not an input error
    K = _laplacian_3d(4, 1.0).tolil()
    K[5, 5] = 0.0
    K = sp.csc_matrix(K)
    K.eliminate_zeros()
    assert K[5, 5] == 0 and K.nnz == _laplacian_3d(4, 1.0).nnz - 1
    with pytest.raises(NotPositiveDefinite):
        SPDFactor(K, backend=backend)


@pytest.mark.skipif(pardiso.library() is None, reason="MKL (extra 'mkl') not installed")
def test_pardiso_refuses_another_pattern():
    f = SPDFactor(_laplacian_3d(4, 1.0), backend="pardiso")
    with pytest.raises(ValueError, match="pattern"):
        f.refactor(_laplacian_3d(5, 1.0))


@pytest.mark.skipif(pardiso.library() is None, reason="MKL (extra 'mkl') not installed")
def test_pardiso_orders_small_matrices_by_amd_and_large_ones_by_the_least_fill(monkeypatch):
    rng = np.random.default_rng(5)
    cube = _laplacian_grid(12, 12, 12, 0.1)   # 1 728 unknowns: nested dissection fills less
    bar = _laplacian_grid(3, 3, 200, 0.1)     # 1 800 unknowns along a thin bar: AMD fills less
    monkeypatch.setattr(SPDFactor, "PARDISO_METIS_MIN", 2000)
    small = SPDFactor(cube, backend="pardiso")
    monkeypatch.setattr(SPDFactor, "PARDISO_METIS_MIN", 1000)
    large, thin = SPDFactor(cube, backend="pardiso"), SPDFactor(bar, backend="pardiso")
    chosen = SPDFactor(cube, backend="pardiso", ordering="amd")
    assert (small.ordering, large.ordering, thin.ordering, chosen.ordering) == ("amd", "metis", "amd", "amd")
    assert (small._chol.iparm[1], large._chol.iparm[1], thin._chol.iparm[1]) == (0, 3, 0)
    for K in (cube, bar):   # the kept factor has the fewer nonzeros of the two orderings
        L = sp.tril(K, format="csc")
        fills = [pardiso.PardisoFactor(L, ordering=o).nnz for o in ("metis", "amd")]
        kept = large if K is cube else thin
        assert fills[0] != fills[1] and kept.nnz == min(fills)
    for f, K in ((small, cube), (large, cube), (thin, bar), (chosen, cube)):
        b = rng.standard_normal(K.shape[0])
        assert np.abs(K @ f.solve(b) - b).max() < 1e-9
    with pytest.raises(ValueError, match="ordering"):
        pardiso.PardisoFactor(sp.tril(cube, format="csc"), ordering="nested")


@pytest.mark.skipif(pardiso.library() is None, reason="MKL (extra 'mkl') not installed")
def test_pardiso_single_precision_solves_to_its_own_precision_and_reports_flops():
    rng = np.random.default_rng(4)
    K = _laplacian_3d(10, 0.05)
    L = sp.tril(K, format="csc")
    b = rng.standard_normal(K.shape[0])
    single = pardiso.PardisoFactor(L, single=True, report_flops=True).refactor(L)
    double = pardiso.PardisoFactor(L).refactor(L)
    assert single.dtype == np.float32 and double.dtype == np.float64
    y32, y64 = single.solve(b), double.solve(b)
    assert y32.dtype == np.float64
    rel = lambda y: np.linalg.norm(K @ y - b) / np.linalg.norm(b)   # noqa: E731
    assert rel(y64) < 1e-13 < 1e-9 < rel(y32) < 1e-4   # float32's rounding, not float64's
    assert rel(y32 + single.solve(b - K @ y32)) < 1e-9  # one refinement step in double
    assert single.nnz == double.nnz                      # the same ordering
    assert single.gflops is not None and single.gflops > 0 and double.gflops is None


@pytest.mark.skipif(spd.analyze is None, reason="scikit-sparse (extra 'fast') not installed")
@pytest.mark.parametrize("ordering", ["amd", "metis"])
def test_cholmod_orderings_solve_the_same_system(ordering):
    rng = np.random.default_rng(1)
    K = _laplacian_3d(14, 0.1)  # 2 744 unknowns: above METIS_MIN, so None picks METIS
    b = rng.standard_normal(K.shape[0])
    f = SPDFactor(K, backend="cholmod", ordering=ordering)
    assert f.ordering == ordering
    assert np.abs(K @ f.solve(b) - b).max() < 1e-9
    auto = SPDFactor(K, backend="cholmod")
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
    from bsi_icp.sv.solvers.ipm_newton import BorderedFactor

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
    # by default only SuperLU gets the split; CHOLMOD and PARDISO order the dense unknown themselves
    g = BorderedFactor(sp.tril(K, format="csc"))
    assert len(g.d_idx) == (1 if g.spd.backend == "superlu" else 0)
    assert np.abs(K @ g.solve(b) - b).max() < 1e-9

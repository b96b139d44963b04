"""The structured interior point (``ipm``) agrees with clarabel on the full step problem."""

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from bsi_icp.errors import SolverError
from bsi_icp.sv.solvers import WarmStart, get_solver
from bsi_icp.sv.solvers.ipm import IPMSolver
from bsi_icp.sv.solvers.ipm_scaling import nt_scaling
from bsi_icp.sv.spaces import Space

from step_cases import CASES, instance


@pytest.mark.parametrize("energy,space,hard", CASES, ids=[f"{e}-{s.name}-{'hard' if h else 'soft'}" for e, s, h in CASES])
def test_ipm_matches_clarabel(energy, space, hard):
    p = instance(energy, space, hard)
    ref = get_solver("clarabel").solve(p)
    res = get_solver("ipm").solve(p)
    assert res.objective == pytest.approx(ref.objective, rel=1e-5, abs=1e-8)
    r = p.residuals(res.x)
    assert max(r["eq"], r["ineq"], r["upper"], r["lower"]) <= 1e-9
    if p.lower is not None:
        assert r["min_det"] > 0


def test_ipm_warm_start_from_a_solution_is_as_good():
    p = instance("aaap", Space("bsi", 1.2))
    first = get_solver("ipm").solve(p)
    again = get_solver("ipm").solve(p, warm=first.warm)
    assert again.objective == pytest.approx(first.objective, rel=1e-7, abs=1e-10)


def test_scipy_blas_runs_one_thread_inside_a_solve_and_is_restored_after(monkeypatch):
    """BLAS threads beside the compiled kernels' only contend for the cores: each solve runs
    scipy's OpenBLAS at one thread, through a controller kept between solves."""
    from threadpoolctl import threadpool_info

    def blas_threads():
        return {d["filepath"]: d["num_threads"] for d in threadpool_info() if d["prefix"] == "libscipy_openblas"}

    before = blas_threads()
    if not before:
        pytest.skip("no scipy OpenBLAS loaded")
    seen = []
    inner = IPMSolver._solve

    def spy(self, problem, warm):
        seen.append(blas_threads())
        return inner(self, problem, warm)

    monkeypatch.setattr(IPMSolver, "_solve", spy)
    p = instance("aaap", Space("bsi", 1.2))
    for _ in range(2):   # the second solve through the kept controller
        get_solver("ipm").solve(p)
    assert len(seen) == 2 and all(set(s.values()) == {1} for s in seen)
    assert blas_threads() == before


def test_round_robin_orders_every_pair_once_in_disjoint_rounds():
    import itertools

    from bsi_icp.sv.solvers.ipm_kernels import round_robin

    for p in range(1, 9):
        r = round_robin(p)
        assert r.shape[1] == p // 2
        assert sorted(map(tuple, r.reshape(-1, 2))) == sorted(itertools.combinations(range(p), 2))
        for rnd in r:  # the rotations of one round act on disjoint rows and columns
            assert len(set(rnd.ravel().tolist())) == rnd.size


def test_nt_scaling_identities():
    rng = np.random.default_rng(3)
    for p in (3, 4, 6):   # 3 and 6 compiled with p constant, 4 through the general path
        A, B = rng.standard_normal((2, 50, p, p))
        S = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(p)
        Y = B @ B.transpose(0, 2, 1) + 0.1 * np.eye(p)
        sc = nt_scaling(S, Y)
        Rinv, lam, G = sc.Rinv, sc.lam, sc.G
        R = np.linalg.inv(Rinv)
        np.testing.assert_allclose(np.einsum("kji,kjl,klm->kim", R, Y, R), np.eye(p) * lam[:, None, :], atol=1e-8)
        np.testing.assert_allclose(Rinv @ S @ Rinv.transpose(0, 2, 1), np.eye(p) * lam[:, None, :], atol=1e-8)
        # W_nt = R Rᵀ maps the dual to the primal: W Y W = S
        W = np.linalg.inv(G)
        np.testing.assert_allclose(W @ Y @ W, S, rtol=1e-7, atol=1e-8)


def test_general_equalities_are_refused_and_active_falls_back():
    p = instance("aaap", Space("bi", 1.4))
    row = sp.csr_matrix(np.r_[1.0, 1.0, np.zeros(p.N - 2)][None, :])
    x = get_solver("clarabel").solve(p).x
    q = dataclasses.replace(p, Aeq=sp.vstack([p.Aeq, row]).tocsr(), beq=np.r_[p.beq, x[0] + x[1]])
    with pytest.raises(SolverError, match="equality"):
        IPMSolver().solve(q)
    solver = get_solver("active")
    res = solver.solve(q)
    assert res.certified and res.info.fallbacks >= 1


def _dense_group(upper: bool):
    from bsi_icp.sv import sets
    from bsi_icp.sv.solvers.ipm_blocks import LMIGroup
    from bsi_icp.sv.polar import closest_rotation

    rng = np.random.default_rng(5)
    k, N = 40, 30
    Z = sp.random(k * 10, N, density=0.15, random_state=6, format="csr")
    z0 = rng.standard_normal(k * 10)
    if upper:
        C, shared = sets.upper_lmi_coefficients(3), True
    else:
        C, shared = sets.lower_lmi_coefficients(closest_rotation(rng.standard_normal((k, 3, 3)))), False
    return LMIGroup(C, shared, Z, z0), Z, z0.reshape(k, 10), C, shared, rng


@pytest.mark.parametrize("upper", [True, False])
def test_group_matrices_and_adjoint_match_the_dense_definition(upper):
    g, Z, z0, C, shared, rng = _dense_group(upper)
    x = rng.standard_normal(Z.shape[1])
    z = (Z @ x).reshape(g.k, 10)
    Cb = np.broadcast_to(C, (g.k,) + C.shape) if shared else C
    ref = np.einsum("kija,ka->kij", Cb, z + z0)
    np.testing.assert_allclose(g.M(x), ref, atol=1e-12)
    np.testing.assert_allclose(g.M(x, affine=False), np.einsum("kija,ka->kij", Cb, z), atol=1e-12)
    U = rng.standard_normal((g.k, g.p, g.p))
    adj = Z.T @ np.einsum("kija,kij->ka", Cb, U).ravel()
    np.testing.assert_allclose(g.adjoint(U), adj, atol=1e-12)


def _dense_schur(upper: bool):
    """A group, SPD G_i and the dense Σ_i Z_iᵀ H_i Z_i, (H_i)_ab = tr(C_a G_i C_b G_i)."""
    g, Z, z0, C, shared, rng = _dense_group(upper)
    A = rng.standard_normal((g.k, g.p, g.p))
    G = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(g.p)
    Cb = np.broadcast_to(C, (g.k,) + C.shape) if shared else C
    H = np.einsum("kija,kjl,klmb,kmi->kab", Cb, G, Cb, G)
    Zd = Z.toarray().reshape(g.k, 10, -1)
    return g, G, np.einsum("kan,kab,kbm->nm", Zd, H, Zd)


@pytest.mark.parametrize("upper", [True, False])
def test_local_schur_assembles_the_dense_reduced_matrix(upper):
    """Σ_i (scatter of the block's local matrix) = Zᵀ diag(H_i) Z, (H_i)_ab = tr(C_a G_i C_b G_i)."""
    g, G, ref = _dense_schur(upper)
    loc = g.local_schur(G)
    assert loc.shape == (g.k, g.nl * (g.nl + 1) // 2)   # packed lower triangles
    c, e = np.tril_indices(g.nl)
    out = np.zeros_like(ref)
    for i in range(g.k):  # test-side scatter of each pair once, both ways; padded columns carry zeros
        a, b = g.cols[i][c], g.cols[i][e]
        np.add.at(out, (a, b), loc[i])
        off = a != b
        np.add.at(out, (b[off], a[off]), loc[i][off])
    np.testing.assert_allclose(out, ref, atol=1e-10 * np.abs(ref).max())


def test_assembled_lower_triangle_matches_the_dense_reduced_matrix():
    """NewtonAssembler's lower triangle of K = P + Σ_groups Σ_i Z_iᵀ H_i Z_i (+ reg I) is that of the
    dense sum, for an upper and a lower group over the same unknowns."""
    from bsi_icp.sv.solvers.ipm_newton import NewtonAssembler

    groups, Hs = [], []
    for upper in (True, False):
        g, G, ref = _dense_schur(upper)
        Hs.append((ref, g.local_schur(G)))
        groups.append(g)
    N = groups[0].N
    P = sp.random(N, N, density=0.1, random_state=8)
    P = sp.csr_matrix(P + P.T)
    asm = NewtonAssembler(P, groups, None, N)
    K = asm.matrix([loc for _, loc in Hs], None, 1e-3)
    ref = P.toarray() + sum(h for h, _ in Hs) + 1e-3 * np.eye(N)
    np.testing.assert_allclose(K.toarray(), np.tril(ref), atol=1e-10 * np.abs(ref).max())


def test_step_length_is_a_safe_bound_of_the_exact_one():
    from bsi_icp.sv.solvers.ipm_scaling import max_step

    rng = np.random.default_rng(7)
    for p in (3, 4, 6):
        lam = rng.uniform(0.1, 2.0, (2000, p))   # several chunks of the kernel's running step
        D = rng.standard_normal((2000, p, p))
        D = D + D.transpose(0, 2, 1)
        s = 1.0 / np.sqrt(lam)
        E = s[:, :, None] * D * s[:, None, :]
        emin = np.linalg.eigvalsh(E)[:, 0].min()
        exact = min(1.0, -1.0 / emin) if emin < 0 else 1.0
        a = max_step(lam, D)
        assert a <= exact * (1 + 1e-12) and a >= exact * (1 - 2e-4)
        # a smaller cap is returned as is when no block limits it
        assert max_step(lam, D, 0.5 * a) == 0.5 * a
        # every block stays PSD at the returned step
        assert np.linalg.eigvalsh(np.eye(p) + a * E)[:, 0].min() >= -1e-12


def test_opt_tol_bounds_the_objective_relative_to_f():
    # the gap bounds f(x) − f*: stopping at opt_tol relative to |f| leaves f within that of f*
    p = instance("aaap", Space("bsi", 1.2))
    ref = get_solver("clarabel").solve(p)
    loose = IPMSolver(opt_tol=1e-3).solve(p)
    tight = IPMSolver(opt_tol=0.0).solve(p)
    assert loose.iterations < tight.iterations
    assert 0.0 <= (loose.objective - ref.objective) / abs(ref.objective) <= 1e-3 + 1e-6
    assert tight.objective == pytest.approx(ref.objective, rel=1e-6)
    assert loose.certified and tight.certified


def test_block_positions_point_at_each_pair_of_unknowns():
    """Every packed entry (c, e) of a block's local triangle points at (cols[c], cols[e]) in the
    lower CSC pattern, −1 above the diagonal; padded columns (a block's first repeated) too."""
    from bsi_icp.sv.solvers.ipm_newton import NewtonAssembler

    g, _, _ = _dense_schur(False)
    assert (g.cols[:, -1:] == g.cols[:, :1]).any()   # some blocks are padded
    P = sp.identity(g.N, format="csr")
    asm = NewtonAssembler(P, [g], None, g.N)
    pos = asm.g_pos[0].reshape(g.k, -1)
    c, e = np.tril_indices(g.nl)
    rows, cols = g.cols[:, c], g.cols[:, e]
    above = rows < cols
    assert np.array_equal(pos < 0, above)
    p = pos[~above]
    assert np.array_equal(asm.indices[p], rows[~above])
    col_of = np.repeat(np.arange(g.N), np.diff(asm.indptr))
    assert np.array_equal(col_of[p], cols[~above])


@pytest.mark.parametrize("p", [3, 4, 6])
def test_predictor_direction_blocks_match_the_full_ones(p):
    """Without ``full`` the kernel returns the same scaled directions and no ΔS, ΔY."""
    from bsi_icp.sv.solvers import ipm_kernels as kern

    rng = np.random.default_rng(11)
    Rinv, X, r, Mdd = rng.standard_normal((4, 300, p, p))
    X = X + X.transpose(0, 2, 1)
    dS, dY, st, zt = kern.direction_blocks(Rinv, X, r, Mdd, True)
    dS0, dY0, st0, zt0 = kern.direction_blocks(Rinv, X, r, Mdd, False)
    assert dS0.shape[0] == dY0.shape[0] == 0
    np.testing.assert_array_equal(st0, st)
    np.testing.assert_array_equal(zt0, zt)
    # the full kernel's definitions: ΔS = sym(Mdd − r), s̃ = sym(Rinv ΔS Rinvᵀ), z̃ = X − s̃,
    # ΔY = sym(Rinvᵀ z̃ Rinv)
    sym = lambda A: 0.5 * (A + A.transpose(0, 2, 1))  # noqa: E731
    np.testing.assert_allclose(dS, sym(Mdd - r), atol=1e-12)
    np.testing.assert_allclose(st, sym(Rinv @ dS @ Rinv.transpose(0, 2, 1)), atol=1e-11)
    np.testing.assert_allclose(zt, X - st, atol=1e-12)
    np.testing.assert_allclose(dY, sym(Rinv.transpose(0, 2, 1) @ zt @ Rinv), atol=1e-11)


@pytest.mark.parametrize("energy,space,hard", CASES, ids=[f"{e}-{s.name}-{'hard' if h else 'soft'}" for e, s, h in CASES])
def test_ipm_with_centrality_correctors_matches_clarabel(energy, space, hard):
    """Correctors forced on (``corr_fill`` 0; these cages are below the default's fill): the same
    minimizer, certified."""
    p = instance(energy, space, hard)
    ref = get_solver("clarabel").solve(p)
    res = IPMSolver(corr_fill=0.0).solve(p)
    assert res.objective == pytest.approx(ref.objective, rel=1e-5, abs=1e-8)
    assert res.certified


def test_centrality_correctors_are_taken_and_save_iterations():
    p = instance("aaap", Space("bsi", 1.2))
    plain = IPMSolver(correctors=0, aff_quantile=0.0).solve(p)
    corr = IPMSolver(corr_fill=0.0).solve(p)
    assert plain.info.correctors == 0 and corr.info.correctors > 0
    assert corr.iterations < plain.iterations
    # below the default fill (this cage's factor is nearly dense but tiny) none are tried
    assert IPMSolver().solve(p).info.correctors == 0


@pytest.mark.parametrize("p", [3, 4, 6])
def test_block_steps_are_each_blocks_exact_step(p):
    from bsi_icp.sv.solvers import ipm_kernels as kern
    from bsi_icp.sv.solvers.ipm_scaling import pairs

    rng = np.random.default_rng(3)
    lam = rng.uniform(0.1, 2.0, (500, p))
    D = rng.standard_normal((500, p, p))
    D[:50] *= 1e-3                           # blocks the whole step keeps inside
    s = 1.0 / np.sqrt(lam)
    E = s[:, :, None] * (0.5 * (D + D.transpose(0, 2, 1))) * s[:, None, :]
    emin = np.linalg.eigvalsh(E)[:, 0]
    exact = np.where(emin < 0, np.minimum(1.0, -1.0 / np.minimum(emin, -1e-300)), 1.0)
    got = kern.block_steps(lam, np.ascontiguousarray(D), pairs(p))
    np.testing.assert_allclose(got, exact, rtol=1e-10)
    assert (got[:50] == 1.0).all() and (got < 1.0).any()


@pytest.mark.parametrize("p", [3, 6])
def test_centrality_correction_moves_the_trial_products_into_the_band(p):
    """V = sym((Λ + a s̃)(Λ + a z̃)) = Q diag(v) Qᵀ: the correction is Q diag(c) Qᵀ with
    c = lo − v below lo, max(hi − v, −hi) above hi, 0 between."""
    from bsi_icp.sv.solvers import ipm_kernels as kern
    from bsi_icp.sv.solvers.ipm_scaling import pairs

    rng = np.random.default_rng(5)
    k, a, lo, hi = 400, 0.8, 0.1, 10.0
    lam = rng.uniform(0.2, 2.0, (k, p))
    st = 0.5 * rng.standard_normal((k, p, p))
    zt = 0.5 * rng.standard_normal((k, p, p))
    st, zt = st + st.transpose(0, 2, 1), zt + zt.transpose(0, 2, 1)
    st[:100] *= 1e-3
    zt[:100] *= 1e-3
    lam[:100] = 1.0                           # V ≈ I: inside the band, no correction
    S = np.eye(p) * lam[:, None, :] + a * st
    Z = np.eye(p) * lam[:, None, :] + a * zt
    V = 0.5 * (S @ Z + Z @ S)
    v, Q = np.linalg.eigh(V)
    c = np.where(v < lo, lo - v, np.where(v > hi, np.maximum(hi - v, -hi), 0.0))
    ref = np.einsum("kab,kb,kcb->kac", Q, c, Q)
    got = kern.centrality_correction(lam, st, zt, a, lo, hi, pairs(p))
    np.testing.assert_allclose(got, ref, atol=1e-10)
    assert np.abs(got[:100]).max() == 0.0 and np.abs(got[100:]).max() > 0.0


def _relaxation_without_tightest(p, full_x, drop):
    """``p`` on the bounds within 5e-2 of their limit at its minimizer, less the ``drop``
    tightest upper and lower ones (the relaxation's minimizer then violates them)."""
    from bsi_icp.sv.solvers.active import block_slack, restrict

    sl = np.stack(block_slack(p, full_x))
    keep = sl < 5e-2
    for r in range(2):
        near = np.flatnonzero(keep[r])
        keep[r, near[np.argsort(sl[r, near])[:drop]]] = False
    return dataclasses.replace(p, upper=restrict(p.upper, keep[0], 1.0), lower=restrict(p.lower, keep[1], 1.0))


def test_start_from_a_relaxations_iterate_gives_the_minimizer_in_fewer_iterations():
    p = instance("aaap", Space("bsi", 1.2))
    full = IPMSolver().solve(p)
    rel = IPMSolver().solve(_relaxation_without_tightest(p, full.x, 3), warm=WarmStart(keep_state=True))
    state = rel.info.state
    assert state is not None and set(state.blocks) == {"upper", "lower"}
    assert IPMSolver().solve(p).info.state is None        # kept only when asked for
    plain = IPMSolver().solve(p, warm=WarmStart(x=rel.x))
    res = IPMSolver().solve(p, warm=WarmStart(x=rel.x, state=state))
    assert res.info.state_start is True and res.certified
    assert res.objective == pytest.approx(full.objective, rel=1e-7)
    assert res.iterations < plain.iterations


def test_a_failing_start_from_an_iterate_is_restarted_from_x():
    p = instance("aaap", Space("bsi", 1.2))
    full = IPMSolver().solve(p)
    rel = IPMSolver().solve(_relaxation_without_tightest(p, full.x, 3), warm=WarmStart(keep_state=True))
    state = rel.info.state
    bad = dataclasses.replace(state, blocks={k: (i, S, -Y) for k, (i, S, Y) in state.blocks.items()})  # duals outside the cone
    res = IPMSolver().solve(p, warm=WarmStart(x=rel.x, state=bad))
    assert res.info.state_start == "failed; restarted from x" and res.certified
    assert res.objective == pytest.approx(full.objective, rel=1e-7)


def test_state_start_keeps_the_held_blocks_and_centres_the_new_ones():
    from bsi_icp.sv.solvers.ipm_blocks import lmi_groups
    from bsi_icp.sv.solvers.ipm_start import Iterate, record_state, state_start

    p = instance("aaap", Space("bsi", 1.2))
    full = IPMSolver().solve(p)
    rel_p = _relaxation_without_tightest(p, full.x, 3)
    rel = IPMSolver().solve(rel_p, warm=WarmStart(keep_state=True))
    x_ref, mag = full.x, 2.5
    groups = lmi_groups(p, x_ref, 1e-7)
    st = rel.info.state
    it = state_start(st, groups, np.zeros(p.N), np.arange(p.N), x_ref, mag, None, np.zeros(0))
    d, S, Y = it.d, it.S, it.Y
    assert np.allclose(d, st.x - x_ref)
    mu = st.mu / mag
    for g, Sg, Yg in zip(groups, S, Y):
        idx, Sk, Yk = st.blocks[g.kind]
        held = np.isin(g.idx, idx)
        assert 0 < held.sum() < g.k
        pos = np.searchsorted(idx, g.idx[held])
        assert np.array_equal(Sg[held], Sk[pos]) and np.allclose(Yg[held], Yk[pos] / mag)
        assert np.linalg.eigvalsh(Sg[~held])[:, 0].min() >= np.sqrt(mu) * (1 - 1e-9)
        assert np.allclose(Sg[~held] @ Yg[~held], mu * np.eye(g.p), atol=1e-9 * mu)
    # a record of these S, Y returns them
    again = record_state(groups, x_ref + d, Iterate(d, S, Y, np.zeros(0), np.zeros(0)), mu, mag)
    i0, S0, _ = again.blocks[groups[0].kind]
    assert np.array_equal(i0, np.sort(groups[0].idx)) and np.array_equal(S0, S[0][np.argsort(groups[0].idx)])


def test_ipm_chooses_the_ordering_once_per_size_and_keeps_it_for_new_patterns(monkeypatch):
    from bsi_icp.sv.solvers import pardiso, spd

    if spd.default_backend() != "pardiso" or pardiso.library() is None:
        pytest.skip("the ordering is chosen by fill with PARDISO only")
    calls = []
    least_fill = spd.least_fill
    monkeypatch.setattr(spd, "least_fill", lambda L: calls.append(L.shape[0]) or least_fill(L))
    monkeypatch.setattr(spd.SPDFactor, "PARDISO_METIS_MIN", 1)   # every pattern is "large"
    a, b = instance("aaap", Space("bsi", 1.2)), instance("arap", Space("bsi", 1.2))
    assert a.N == b.N   # one cage, two energies: two patterns of one size
    solver = get_solver("ipm")
    first = solver.solve(a)
    chosen = solver._factor.ordering
    second = solver.solve(b)
    assert len(calls) == 1 and solver._factor.ordering == chosen   # analysed once by fill
    for p, res in ((a, first), (b, second)):
        assert res.certificate.certified
        assert res.objective == pytest.approx(get_solver("clarabel").solve(p).objective, rel=1e-5, abs=1e-8)

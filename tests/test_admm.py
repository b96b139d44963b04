"""The ADMM backend against the exact clarabel backend, its kernels against sets.py, and its certificate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bsi_icp.mesh.generate import box
from bsi_icp.sv import energies, linalg3, sets
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.problem import Handles, build
from bsi_icp.sv.solvers import get_solver
from bsi_icp.sv.solvers import kernels
from bsi_icp.sv.spaces import Space
from bsi_icp.sv.step import Quadratic
from bsi_icp.mesh.tetmesh import TetMesh

RNG = np.random.default_rng(7)


# ------------------------------------------------------------------------------ kernels
def _random_blocks(k, rng):
    A = rng.standard_normal((k, 3, 3))
    A[: k // 4] = np.eye(3) + 1e-10 * rng.standard_normal((k // 4, 3, 3))  # repeated σ
    A[k // 4: k // 3] = 1.3 * np.eye(3)                                      # exactly repeated
    return A


@pytest.mark.parametrize("w", [0.25, 1.0, 4.0])
def test_upper_projection_matches_sets(w):
    A = _random_blocks(300, RNG)
    t = RNG.uniform(-0.5, 2.5, 300)
    A1, t1 = kernels.project_upper_batch(A.reshape(-1, 9).copy(), t.copy(), w)
    A2, t2 = sets.project_upper_epigraph(A, t, w)
    assert np.abs(A1.reshape(-1, 3, 3) - A2).max() < 1e-12
    assert np.abs(t1 - t2).max() < 1e-12


@pytest.mark.parametrize("w", [0.25, 1.0, 4.0])
def test_lower_projection_matches_sets(w):
    A = _random_blocks(300, RNG)
    R = closest_rotation(RNG.standard_normal((300, 3, 3)))
    t = RNG.uniform(-1.0, 2.0, 300)
    A1, t1 = kernels.project_lower_batch(A.reshape(-1, 9).copy(), R.reshape(-1, 9).copy(), t.copy(), w)
    A2, t2 = sets.project_lower_epigraph(A, R, t, w)
    assert np.abs(A1.reshape(-1, 3, 3) - A2).max() < 1e-12
    assert np.abs(t1 - t2).max() < 1e-12


def test_eigh3_repeated_eigenvalues():
    Q0 = closest_rotation(RNG.standard_normal((200, 3, 3)))
    lam0 = np.sort(RNG.choice([0.5, 1.0, 2.0], size=(200, 3)), axis=1)  # many repeats
    S = Q0 @ (lam0[:, :, None] * np.swapaxes(Q0, 1, 2))
    lam, Q = linalg3.eigh3_batch(np.ascontiguousarray(S))
    assert np.abs(lam - lam0).max() < 1e-13
    assert np.abs(Q @ (lam[:, :, None] * np.swapaxes(Q, 1, 2)) - S).max() < 1e-13
    assert np.abs(np.swapaxes(Q, 1, 2) @ Q - np.eye(3)).max() < 1e-13


# ------------------------------------------------------------------------ problem instances
def _mesh():
    V, T = box(4, 2, 2, size=(4.0, 2.0, 2.0))
    return TetMesh(V, T)


def _targets(mesh, amount=0.6):
    """Handles at both ends: the right end stretched and twisted (forces active bounds)."""
    V = mesh.V
    left = np.flatnonzero(V[:, 0] == V[:, 0].min())
    right = np.flatnonzero(V[:, 0] == V[:, 0].max())
    idx = np.r_[left, right]
    tgt = V[idx].copy()
    c, s = np.cos(amount), np.sin(amount)
    r = tgt[len(left):]
    yz = r[:, 1:] - 1.0
    r[:, 1:] = 1.0 + yz @ np.array([[c, s], [-s, c]])
    r[:, 0] += 1.5 * amount
    tgt[len(left):] = r
    return idx, tgt


def _fit(mesh):
    rng = np.random.default_rng(3)
    idx = rng.choice(mesh.n, 12, replace=False)
    tgt = mesh.V[idx] * np.array([1.6, 1.0, 0.8]) + 0.05 * rng.standard_normal((12, 3))
    return Quadratic.least_squares(energies.selection(mesh.n, idx), tgt.ravel(), 1.0)


def _round_of(tmpl, U):
    x0 = tmpl.initial_x(U)
    return tmpl.round(closest_rotation(tmpl.base.blocks(x0)))


def _assert_matches(problem, admm_opts=None):
    exact = get_solver("clarabel").solve(problem)
    fast = get_solver("admm", **(admm_opts or {})).solve(problem)
    scale = max(1.0, abs(exact.objective))
    assert fast.certified, fast.info.attempts
    assert problem.worst_violation(fast.x) <= 1e-9
    assert abs(fast.objective - exact.objective) <= 1e-4 * scale, (fast.objective, exact.objective)
    return exact, fast


CASES = [
    ("aaap", Space("bi", 2.0), "hard"),
    ("aaap", Space("bsi", 1.5), "soft"),
    ("aaap", Space("bsi", 1.5), "fit"),
    ("aaap", Space("bcd", 2.0), "hard"),
    ("arap", Space("bsi", 1.5), "hard"),
    ("arap", Space("bi", 2.0), "soft"),
    ("lscm", Space("bi", 2.5), "hard"),
]


@pytest.mark.parametrize("energy,space,kind", CASES, ids=[f"{e}-{s.name}-{k}" for e, s, k in CASES])
def test_admm_matches_clarabel(energy, space, kind):
    mesh = _mesh()
    idx, tgt = _targets(mesh)
    handles = None if kind == "fit" else Handles(idx, tgt, hard=(kind == "hard"), weight=10.0)
    extra = _fit(mesh) if kind == "fit" else None
    tmpl = build(mesh, energy, space, handles=handles, extra=extra)
    U0 = mesh.V.copy()  # the rest pose (σ = 1) is feasible for every space here
    if kind == "hard":
        # hard targets that a map of the space reaches: those of the soft solution, which
        # is also the (feasible) start of the round
        soft = build(mesh, energy, space, handles=Handles(idx, tgt, hard=False, weight=10.0))
        U0 = soft.U(get_solver("clarabel").solve(_round_of(soft, mesh.V)).x)
        tmpl = build(mesh, energy, space, handles=Handles(idx, U0[idx], hard=True))
    _assert_matches(_round_of(tmpl, U0))


def test_eqc_feasibility_matches_clarabel():
    mesh = _mesh()
    idx, tgt = _targets(mesh, 0.4)
    from bsi_icp.sv.problem import build as build_
    tmpl = build_(mesh, "eqc", Space("eqc", 3.0), handles=Handles(idx, tgt, hard=False, weight=10.0))
    _assert_matches(_round_of(tmpl, mesh.V))


# ---------------------------------------------------------------------------- certificate
def _bsi_round():
    mesh = _mesh()
    tmpl = build(mesh, "aaap", Space("bsi", 1.5), extra=_fit(mesh))
    return _round_of(tmpl, mesh.V)


def test_certificate_detects_unconverged_iterate():
    p = _bsi_round()
    res = get_solver("admm", max_iter=3, repair_tries=0, fallback=None).solve(p)
    assert not res.certified
    assert res.status == "uncertified"
    assert res.worst_violation == pytest.approx(p.worst_violation(res.x))
    assert res.worst_violation > 1e-9


def test_certificate_falls_back_to_exact_backend():
    p = _bsi_round()
    res = get_solver("admm", max_iter=3, repair_tries=0).solve(p)
    assert res.info.fallback == "clarabel"
    assert res.certified
    exact = get_solver("clarabel").solve(p)
    assert abs(res.objective - exact.objective) <= 1e-7 * max(1.0, abs(exact.objective))


def test_certificate_repairs_by_tightening():
    """With no initial margin the first solve ends slightly infeasible; the repair fixes it."""
    p = _bsi_round()
    res = get_solver("admm", margin=0.0, fallback=None).solve(p)
    first = res.info.attempts[0]
    assert first.worst_violation > 1e-9  # the plain ADMM iterate is not certifiable ...
    assert len(res.info.attempts) >= 2 or res.info.repair == "line_search"
    assert res.certified            # ... the repaired one is
    assert p.worst_violation(res.x) <= 1e-9
    assert p.residuals(res.x)["min_det"] > 0


def test_warm_start_from_infeasible_iterate_is_repaired():
    """A deliberately infeasible warm start (folded map, scrambled duals) is still certified."""
    p = _bsi_round()
    s = get_solver("admm")
    first = s.solve(p)
    x = first.warm.x.copy()
    x[p.names["U"]] += 0.5 * RNG.standard_normal(x[p.names["U"]].shape)  # folds tets
    state = dataclasses.replace(first.warm.admm)
    state.u_up = state.u_up + RNG.standard_normal(state.u_up.shape)
    warm = first.warm.replace(x=x, admm=state)
    assert p.worst_violation(warm.x) > 1e-3
    res = s.solve(p.with_round(R=p.R), warm=warm)
    assert res.certified
    assert abs(res.objective - first.objective) <= 1e-4 * max(1.0, abs(first.objective))


def test_factorization_is_reused_across_rounds():
    p = _bsi_round()
    s = get_solver("admm", rho=50.0, adaptive_rho=False)
    r1 = s.solve(p)
    assert r1.info.factorizations == 1
    R2 = closest_rotation(p.blocks(r1.x))
    r2 = s.solve(p.with_round(R=R2), warm=r1.warm)
    assert r2.info.factorizations == 0  # same structure_id and ρ: the factor is reused
    exact = get_solver("clarabel").solve(p.with_round(R=R2))
    assert abs(r2.objective - exact.objective) <= 1e-4 * max(1.0, abs(exact.objective))


def test_numpy_local_step_matches_compiled():
    """The vectorized sets.py path (used for d ≠ 3) gives the same solve as the numba kernels."""
    p = _bsi_round()
    a = get_solver("admm", use_numba=False).solve(p)
    b = get_solver("admm").solve(p)
    assert a.certified and b.certified
    assert abs(a.objective - b.objective) <= 1e-8 * max(1.0, abs(b.objective))

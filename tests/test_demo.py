"""``bsi-icp demo``: the comparison it prints and writes is what the written files give, and the
page (index.html, comparison.png) is written, self-contained."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from bsi_icp.certificate import Bound, certify_files
from bsi_icp.mesh.io import load_surface, load_tetmesh
from bsi_icp.mesh.shapes import bend_at_joint, capsule, limb_pair
from bsi_icp.registration.demo import KEYS, METHODS, run_demo
from bsi_icp.report.demo_page import write_demo_page

TINY = {"cage_tets": 300, "iterations": 4, "hks_eigenpairs": 20}
TINY_PAIR = {"rings": 16, "sectors": 12}


def test_capsule_is_closed_and_outward():
    V, F = capsule(rings=10, sectors=8, cap_rings=3)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(E, axis=0, return_counts=True)
    assert (counts == 2).all()          # every edge has two triangles: closed, manifold
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert vol > 0 and len(V) == 8 * (10 + 2 * 2) + 2


def test_bend_at_joint_is_rigid_away_from_the_joint():
    V = np.c_[np.linspace(-2, 2, 41), np.zeros(41), np.zeros(41)]
    B = bend_at_joint(V, joint=0.0, width=1.0, angle=90.0, stretch=1.0)
    near, far = V[:, 0] < -0.6, V[:, 0] > 0.6
    np.testing.assert_allclose(B[near], V[near], atol=1e-9)
    d = np.diff(B[far], axis=0)   # beyond the joint: a straight line along z, unstretched
    np.testing.assert_allclose(d[:, 0], 0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.1, rtol=1e-3)


def test_limb_pair_shares_connectivity():
    SV, SF, TV, TF = limb_pair(3, **TINY_PAIR)
    assert SV.shape == TV.shape and np.array_equal(SF, TF)
    assert not np.allclose(limb_pair(4, **TINY_PAIR)[0], SV)   # the seed sets the bumps


def _independent(folder, source, target):
    """gt, flipped, folds, coverage and the max scaled distortion, from the files alone."""
    m = json.loads((folder / "metrics.json").read_text())
    man = json.loads((folder / "registration.json").read_text())
    deformed = folder / man["deformed"]
    bsi = man["method"] == "bsi"
    bound = Bound("scaled_isometric", k=m["k_final"], s=m["scale"]) if bsi else Bound("none")
    cert = certify_files(folder / "cage_rest.vtu", folder / "cage_deformed.vtu", bound, source=source,
                         source_cage=folder / "cage_source.vtu", deformed_surface=deformed)
    CV, CT = load_tetmesh(folder / "cage_rest.vtu")
    U, _ = load_tetmesh(folder / "cage_deformed.vtu")
    E0 = np.transpose(CV[CT[:, 1:]] - CV[CT[:, :1]], (0, 2, 1))
    E1 = np.transpose(U[CT[:, 1:]] - U[CT[:, :1]], (0, 2, 1))
    A = E1 @ np.linalg.inv(E0)
    sig = np.linalg.svd(A, compute_uv=False)
    ok = np.linalg.det(A) > 0
    s = m["scale"]
    Q, T = load_surface(deformed).V, load_surface(target).V
    gt = np.linalg.norm(Q - T, axis=1).mean() / np.linalg.norm(np.ptp(T, axis=0))
    return {"gt_mean": gt, "scaled_max": float(np.maximum(sig[ok, 0] / s, s / sig[ok, 2]).max()),
            "flipped": int((~ok).sum()), "surface_folds": cert.surface_folds, "coverage": cert.coverage,
            "fit_rms": m["fit_rms"], "seconds": m["timings"]["total"], "scale": s,
            "bsi_certified": cert.certified if bsi else None}


def test_demo_comparison_is_recomputed_from_the_written_files_and_the_page_is_written(tmp_path):
    out = tmp_path / "demo"
    printed = []
    rows = run_demo(out, seed=1, progress=False, echo=printed.append, config=TINY, pair=TINY_PAIR)
    written = json.loads((out / "comparison.json").read_text())
    src, tgt = out / "pair" / "source.ply", out / "pair" / "target.ply"
    table = {line.split()[0]: line.split()[1:] for line in printed if line.split() and line.split()[0] in KEYS}
    for j, m in enumerate(METHODS):
        assert written[m] == json.loads(json.dumps(rows[m]))
        ref = _independent(out / m, src, tgt)
        for key in KEYS:
            assert rows[m][key] == pytest.approx(ref[key], rel=1e-6, abs=1e-12), (m, key)
            assert float(table[key][j]) == pytest.approx(rows[m][key], rel=1e-3, abs=1e-12), (m, key)
    assert written["bsi"]["certified"] and written["bsi"]["flipped"] == 0
    assert written["bsi"]["scaled_max"] <= written["bsi"]["k"] * (1 + 1e-6)

    page, pic = write_demo_page(out)
    assert pic.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = page.read_text(encoding="utf-8")
    assert "data:image/png;base64," in text
    assert not re.search(r"(src|href)=\"(?!data:|#)", text)   # nothing outside the page
    for m in METHODS:   # the table shows the written values
        assert f"{rows[m]['gt_mean']:.4g}" in text and f"{rows[m]['fit_rms']:.4g}" in text

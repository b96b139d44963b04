"""Closest points on a triangle mesh: the package's index (mesh.bvh, exact in float64) against
open3d's ``RaycastingScene`` (float32), measured in the same run on the same points. open3d's
times leave out the exact float64 point on its triangle, which the package used to add
(5 ms per 10 000 points), so they are a lower bound on an exact answer with it.

For each pair SOURCE:TARGET (default: the shared human test pair and the camel 01 → 06;
a path that is not there is skipped with a line; with none left, a generated pair) it times,
best of ``--repeats``:

- ``build``: the index of the target;
- ``query``: the source's vertices against the target (the ICP's forward matching);
- ``near``: points 0.2–0.3 % of the diagonal off the target (a converged ICP's matching);
- ``warm``: the same points, each search started from the triangle matched by its position
  0.1 % of the diagonal before (the ICP's next iteration; open3d has no such start, and
  repeats ``near``);
- ``moved``: the source's index at new vertex positions (ours refits the hierarchy, open3d
  builds a new scene) and the target's vertices against it (the backward matching);
- ``within``: which cells of a 64³ grid over the target lie within 2 % of its diagonal (the
  voxel cage's test; open3d answers it with full distances),

and prints each ratio open3d / ours and the largest difference of the distances.

    python scripts/bench_closest.py --repeats 5

Prints numbers, not verdicts.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bsi_icp.mesh.closest import SurfaceIndex
from bsi_icp.mesh.io import load_surface
from bsi_icp.mesh.shapes import demo_pair

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PAIRS = [f"{DATA}/human/test_source.obj:{DATA}/human/test_target.obj",
         f"{DATA}/camel/camel-gallop-01.off:{DATA}/camel/camel-gallop-06.off"]


class Open3dIndex:
    """open3d's scene in float32 about the surface's box centre, points recomputed in float64."""

    def __init__(self, V, F):
        import open3d as o3d

        self.o3d, self.V, self.F = o3d, V, F
        self.origin = 0.5 * (V.min(axis=0) + V.max(axis=0))
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((V - self.origin).astype(np.float32)),
                                 o3d.core.Tensor(F.astype(np.uint32)))

    def query_fast(self, P):
        """open3d's closest points (triangle ids and float32 points, what the ICP's matching
        needs), their distances returned; the exact float64 point on each triangle, which the
        package used to add, is not counted."""
        r = self.scene.compute_closest_points(self.o3d.core.Tensor((P - self.origin).astype(np.float32)))
        return np.linalg.norm(r["points"].numpy() + self.origin - P, axis=1)

    def distance(self, P):
        """open3d's float32 distances alone (no triangle ids)."""
        return self.scene.compute_distance(self.o3d.core.Tensor((P - self.origin).astype(np.float32))).numpy()


def best(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def grid(V, n=64):
    lo, hi = V.min(axis=0), V.max(axis=0)
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def bench(name, S, T, repeats):
    (SV, SF), (TV, TF) = S, T
    diag = float(np.linalg.norm(np.ptp(TV, axis=0)))
    moved = SV + 0.01 * diag * np.sin(7 * SV[:, [1, 2, 0]] / diag)
    G = grid(TV)
    SurfaceIndex(TV, TF).query(SV[:10])   # kernels loaded before timing
    ours, theirs = {}, {}
    ours["build"], ix = best(lambda: SurfaceIndex(TV, TF), repeats)
    theirs["build"], ox = best(lambda: Open3dIndex(TV, TF), repeats)
    ours["query"], dq = best(lambda: ix.query(SV).dist, repeats)
    theirs["query"], oq = best(lambda: ox.query_fast(SV), repeats)
    # a matched surface 0.2 % of the diagonal off the target, then moved by 0.1 %: a converged ICP iteration
    near0 = TV + 0.002 * diag * np.sin(5 * TV[:, [2, 0, 1]] / diag)
    near = near0 + 0.001 * diag * np.sin(11 * TV / diag)
    last = ix.query(near0).face
    ours["near"], dn = best(lambda: ix.query(near).dist, repeats)
    theirs["near"], on = best(lambda: ox.query_fast(near), repeats)
    ours["warm"], dw = best(lambda: ix.query(near, hint=last).dist, repeats)
    theirs["warm"], ow = best(lambda: ox.query_fast(near), repeats)
    assert np.array_equal(dw, dn)   # the hint changes the search, not its answer
    src = SurfaceIndex(SV, SF)
    ours["moved"], dm = best(lambda: src.moved(moved).query(TV).dist, repeats)
    theirs["moved"], om = best(lambda: Open3dIndex(moved, SF).query_fast(TV), repeats)
    r = 0.02 * diag
    ours["within"], wi = best(lambda: ix.within(G, r), repeats)
    theirs["within"], wo = best(lambda: ox.distance(G) <= r, repeats)
    print(f"\n{name}: source {len(SV)} vertices, target {len(TV)} vertices / {len(TF)} faces, grid {len(G)} points")
    print(f"{'':8} {'ours ms':>9} {'open3d ms':>10} {'open3d/ours':>12}")
    for k in ours:
        print(f"{k:8} {1e3 * ours[k]:9.2f} {1e3 * theirs[k]:10.2f} {theirs[k] / ours[k]:11.2f}x")
    print(f"largest |ours - open3d| / diag (open3d in float32): query {np.abs(dq - oq).max() / diag:.1e}, "
          f"near {np.abs(dn - on).max() / diag:.1e}, moved {np.abs(dm - om).max() / diag:.1e}; within: {int((wi != wo).sum())} of {len(G)} differ")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", nargs="*", default=PAIRS, metavar="SOURCE:TARGET")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    ran = 0
    for spec in args.pairs:
        s, _, t = spec.partition(":")
        if not (Path(s).is_file() and Path(t).is_file()):
            print(f"{spec}: not there, skipped")
            continue
        S, T = load_surface(s), load_surface(t)
        bench(f"{Path(s).name} -> {Path(t).name}", (S.V, S.F), (T.V, T.F), args.repeats)
        ran += 1
    if not ran:
        SV, SF, TV, TF = demo_pair(0)
        bench("generated demo pair", (np.asarray(SV, float), np.asarray(SF)), (np.asarray(TV, float), np.asarray(TF)),
              args.repeats)


if __name__ == "__main__":
    main()

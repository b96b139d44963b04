# Tuned defaults for human body scans (articulated, same person, already in one frame): a
# solid cage (grid cells inside the watertight body, holding one of its vertices or crossed by
# one of its edges) contains every vertex, so the bound covers the whole surface. Coarse to
# fine: 7 iterations on the parent cells (about 1 600 tets), the last 3 on the 8 000-tet cage;
# k reaches k_max after 5 of the 10 iterations (delta 0.2). Add --landmarks FILE for large
# articulations. Measured in docs/guarantee.md.
method: bsi
align: none
cage: solid
cage_tets: 8000
cage_levels: 2
fine_iterations: 3
iterations: 10
rounds: 1
hks_eigenpairs: 30
k_max: 2.0
delta: 0.2
lambda_fit: 1.0
lambda_smooth: 0.0001

# Tuned defaults for human body scans (articulated, same person, already in one frame): a
# solid cage (grid cells inside the watertight body, holding one of its vertices or crossed by
# one of its edges) contains every vertex, so the bound covers the whole surface. Coarse to
# fine: 7 iterations on the parent cells (about 1 600 tets), the last 3 on the 8 000-tet cage;
# k reaches k_max after 5 of the 10 iterations (delta 0.2). Add --landmarks FILE for large
# articulations. Without a landmark file, the automatic landmarks the map at k = 2 leaves more
# than twice the median residual away are left out (auto_landmark_trim), and the loop may run
# 60 iterations (auto_iterations; the stopping test ends it sooner once the fit is flat, and
# the fine cage runs what the coarse cage leaves of them): the automatic landmarks are 1-4 %
# off, and closest points take over after they fade. Measured
# in docs/guarantee.md and docs/registration.md.
method: bsi
align: none
cage: solid
cage_tets: 8000
cage_levels: 2
fine_iterations: 3
iterations: 10
auto_iterations: 60
rounds: 1
hks_eigenpairs: 30
k_max: 2.0
delta: 0.2
lambda_fit: 1.0
lambda_smooth: 0.0001
auto_landmark_trim: 2.0

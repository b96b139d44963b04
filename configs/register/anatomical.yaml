# Tuned defaults for anatomical surfaces (bones, teeth from CT): unrelated scanner poses and
# scales, open crown surfaces. An enclosing cage warps the space around the surface; a fine cage
# (6000 tets) lets it follow the shape differences between individuals while every tet stays
# within the bound. Coarse to fine: up to 30 iterations on the parent cells (about 1 300 tets),
# the rest of the 45 on the 6000-tet cage while each gains 1 % (fine_tolerance). The aaap
# weight of the register defaults (1e-4) keeps the Jacobians of neighbouring tets close, so that
# the cusps do not fold at k = 3.5, and fold repair removes what is left. Measured in
# docs/registration.md and docs/guarantee.md.
method: bsi
align: similarity
cage: enclosing
cage_tets: 6000
cage_levels: 2
fine_iterations: 15
cage_margin: 0.02
iterations: 45
rounds: 1
k_max: 3.5
delta: 0.1
lambda_fit: 1.0
lambda_smooth: 1.0e-4
fold_repair: 4
auto_correspondences: false   # the teeth numbers of docs/guarantee.md are measured without them

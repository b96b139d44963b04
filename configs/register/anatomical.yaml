# Tuned defaults for anatomical surfaces (bones, teeth from CT): unrelated scanner poses and
# scales, open crown surfaces. An enclosing cage warps the space around the surface; a fine cage
# (6000 tets) and a light aaap term let it follow the shape differences between individuals
# while every tet stays within the bound. Coarse to fine: 30 iterations on the parent cells
# (about 1 300 tets), the last 15 on the 6000-tet cage. Measured in docs/registration.md.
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
lambda_smooth: 1.0e-6
fold_repair: 0                # the cusps' folds cost fit to repair (docs/guarantee.md)

# Tuned defaults for anatomical surfaces (bones, teeth from CT): unrelated scanner poses and
# scales, open crown surfaces. An enclosing cage warps the space around the surface; a fine cage
# (6000 tets) and a light aaap term let it follow the shape differences between individuals
# while every tet stays within the bound (measured in docs/registration.md: symmetric fit RMS
# 0.4-1.0% of the target's diagonal on the teeth pairs, no flipped tet).
method: bsi
align: similarity
cage: enclosing
cage_tets: 6000
cage_margin: 0.02
iterations: 45
rounds: 1                     # 2 rounds: the same fit (j02->j01 0.88% vs 0.87%) in 184 s vs 108 s
k_max: 3.5
delta: 0.1
lambda_fit: 1.0
lambda_smooth: 1.0e-6

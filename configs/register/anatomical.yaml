# Tuned defaults for anatomical surfaces (bones, teeth from CT): unrelated scanner poses and
# scales, open crown surfaces. An enclosing cage warps the space around the surface.
method: bsi
align: similarity
cage: enclosing
cage_tets: 1500
cage_margin: 0.02
iterations: 20
rounds: 2
k_max: 2.5
delta: 0.1
lambda_fit: 1.0
lambda_smooth: 0.0001

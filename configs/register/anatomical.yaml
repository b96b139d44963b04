# Tuned defaults for anatomical surfaces (bones, teeth from CT): unrelated scanner poses and
# scales, open crown surfaces. An enclosing cage warps the space around the surface.
method: bsi
align: similarity
cage: enclosing
cage_tets: 3000
cage_margin: 0.05
iterations: 30
rounds: 2
k_max: 1.5
delta: 0.05
lambda_fit: 1.0
lambda_smooth: 0.01
hks_weights: true
reject_angle: 75

# Tuned defaults for human body scans (articulated, same person): finer enclosing cage,
# larger distortion bound; add --landmarks for large articulations.
method: bsi
align: none
cage: enclosing
cage_tets: 8000
cage_margin: 0.03
iterations: 30
rounds: 2
k_max: 2.0
delta: 0.05
lambda_fit: 1.0
lambda_smooth: 0.005
hks_weights: true
reject_angle: 75

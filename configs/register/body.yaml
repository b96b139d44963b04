# Tuned defaults for human body scans (articulated, same person, already in one frame):
# a finer enclosing cage with a small margin so that nearby limbs do not share tets.
# Add --landmarks FILE for large articulations.
method: bsi
align: none
cage: enclosing
cage_tets: 4000
cage_margin: 0.02
iterations: 30
rounds: 2
k_max: 2.5
delta: 0.1
lambda_fit: 1.0
lambda_smooth: 0.0001

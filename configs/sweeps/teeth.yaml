# The 8 primate molars of ../shared/data/teeth: every ordered pair within a series
# (a10 a13 a15 a16 | j01 j02 | x03 x04: 12 + 2 + 2 = 16 pairs), bsi-ICP against the ARAP
# baseline (the paper's Figure 6 comparison). No dense ground truth: fit, distortion, flips.
#   bsi-icp sweep configs/sweeps/teeth.yaml --workers 2
#   bsi-icp report out/sweeps/teeth -o out/sweeps/teeth/report.html
name: teeth
output: ../../out/sweeps/teeth          # relative to this file: <repo>/out/sweeps/teeth
time_limit: 1800                        # seconds per run
seed: 0
dataset:
  folder: ../../../shared/data/teeth    # <repo>/../shared/data/teeth
  pattern: "*.off"
  pairs: within-series                  # series = leading letters of the name
  ground_truth: none
methods:
  - name: bsi
    params:
      align: similarity                 # each tooth is in its own scanner pose and scale
      cage: enclosing
      cage_tets: 3000
      iterations: 30
      k_max: 2.0
      delta: 0.05
  - name: baseline
    params:
      align: similarity
      cage: enclosing
      cage_tets: 3000
      iterations: 30
      lambda_r_max: 10.0
      lambda_r_min: 0.05
      delta_r: 1.5

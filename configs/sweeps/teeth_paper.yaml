# The paper's Figure 6 comparison at the paper's settings: every ordered pair of the 8 primate
# molars of ../shared/data/teeth (8 × 7 = 56 pairs), bsi-ICP against the ARAP baseline, each
# with the full schedule of configs/register/anatomical.yaml (45 ICP iterations, the last 15 on
# a 6000-tet enclosing cage, the first 30 on its parent cells). bsi's bound k = 1 + nΔ rises to
# k_max = 3.5 after 25 iterations; the baseline's λ_r = λ_r_max / δ_rⁿ decays to its floor
# λ_r_min after 21. The common
# parameters (alignment, cage, iterations, rounds, HKS, λ_fit, λ_smooth) are the same for both.
# No dense ground truth: fit, distortion, flips and folds. Measured in docs/sweeps.md.
#   bsi-icp sweep configs/sweeps/teeth_paper.yaml --workers 2
#   bsi-icp report out/sweeps/teeth_paper -o out/sweeps/teeth_paper/report.html
name: teeth_paper
output: ../../out/sweeps/teeth_paper
time_limit: 1800
seed: 0
dataset:
  folder: ../../../shared/data/teeth
  pattern: "*.off"
  pairs: all
  ground_truth: none
methods:
  - name: bsi
    params:
      align: similarity
      cage: enclosing
      cage_tets: 6000
      cage_levels: 2
      fine_iterations: 15
      cage_margin: 0.02
      iterations: 45
      rounds: 1
      lambda_fit: 1.0
      lambda_smooth: 1.0e-6
      k_max: 3.5
      delta: 0.1
  - name: baseline
    params:
      align: similarity
      cage: enclosing
      cage_tets: 6000
      cage_levels: 2
      fine_iterations: 15
      cage_margin: 0.02
      iterations: 45
      rounds: 1
      lambda_fit: 1.0
      lambda_smooth: 1.0e-6
      lambda_r_max: 0.1
      lambda_r_min: 5.0e-4
      delta_r: 1.3

# The 8 primate molars of ../shared/data/teeth: every ordered pair within a series
# (a10 a13 a15 a16 | j01 j02 | x03 x04: 12 + 2 + 2 = 16 pairs), bsi-ICP against the ARAP
# baseline (the paper's Figure 6 comparison). No dense ground truth: fit, distortion, flips.
#   bsi-icp sweep configs/sweeps/teeth.yaml --workers 2
#   bsi-icp report out/sweeps/teeth -o out/sweeps/teeth/report.html
#
# This is the LIGHT, CI-size setting (about 20-30 s per run on 2 cores, 32 runs): a coarse
# cage (~600 tets), 10 ICP iterations, 1 Algorithm-2 round per iteration, 30 HKS
# eigenpairs. bsi and the baseline get the same cage, iterations and smoothness weight, so
# the comparison is fair; for paper-size runs raise cage_tets (3000+), iterations (30),
# rounds (2) and hks_eigenpairs (100, the RegistrationConfig defaults).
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
      cage_tets: 600
      cage_levels: 1                    # one cage (the light setting)
      iterations: 10
      rounds: 1
      hks_eigenpairs: 30
      lambda_smooth: 1.0e-4
      k_max: 2.0                        # k^(n) = 1 + n*delta up to k_max
      delta: 0.1
  - name: baseline
    params:
      align: similarity
      cage: enclosing
      cage_tets: 600
      cage_levels: 1                    # one cage (the light setting)
      iterations: 10
      rounds: 1
      hks_eigenpairs: 30
      lambda_smooth: 1.0e-4
      lambda_r_max: 0.1                 # lambda_r^(n) = lambda_r_max / delta_r^n down to lambda_r_min
      lambda_r_min: 5.0e-4
      delta_r: 1.3

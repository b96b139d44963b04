# The human scans of ../shared/data/human, all with exact ground truth (same connectivity):
# test_source -> test_target, and jump_source -> the two noisy jump targets with the
# automatically found landmarks. bsi-ICP and the baseline against the surface peers
# (trimesh nricp_amberg, pycpd deformable; `pip install 'bsi-icp[peers]'`).
#
# This is the LIGHT, CI-size setting (a ~1200-tet solid cage, 10 ICP iterations, 1
# Algorithm-2 round, 30 HKS eigenpairs; bsi and the baseline share cage, iterations and
# smoothness weight). For paper-size runs raise cage_tets (4000), iterations (30), rounds
# (2), hks_eigenpairs (100), and add `- name: nricp_sumner` to the peers.
#   bsi-icp sweep configs/sweeps/human.yaml --workers 2
#   bsi-icp report out/sweeps/human -o out/sweeps/human/report.html
name: human
output: ../../out/sweeps/human
time_limit: 3600
seed: 0
dataset:
  folder: ../../../shared/data/human
  pairs:
    - {source: test_source.obj, target: test_target.obj}
    - {source: jump_source.obj, target: jump_target_d03.obj, landmarks: jump_landmarks_d03.txt}
    - {source: jump_source.obj, target: jump_target_s005.obj, landmarks: jump_landmarks_s005.txt}
  ground_truth: same-connectivity
methods:
  - name: bsi
    params:
      align: none                        # the scans share one frame already
      cage: solid                        # articulation: grid cells inside the body, every vertex in a tet
      cage_tets: 1200
      cage_levels: 1                    # one cage (the light setting)
      iterations: 10
      rounds: 1
      hks_eigenpairs: 30
      lambda_smooth: 1.0e-4
      k_max: 2.0
      delta: 0.1
  - name: baseline
    params:
      align: none
      cage: solid
      cage_tets: 1200
      cage_levels: 1                    # one cage (the light setting)
      iterations: 10
      rounds: 1
      hks_eigenpairs: 30
      lambda_smooth: 1.0e-4
      lambda_r_max: 0.1
      lambda_r_min: 5.0e-4
      delta_r: 1.3
  - name: nricp_amberg                   # trimesh defaults (the SOURCES.md reference figures)
  - name: cpd
    params:
      n_points: 2000

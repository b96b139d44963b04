# The human scans of ../shared/data/human, all with exact ground truth (same connectivity):
# test_source -> test_target, and jump_source -> the two noisy jump targets with the
# automatically found landmarks. bsi-ICP and the baseline against the surface peers
# (trimesh nricp_amberg / nricp_sumner, pycpd deformable; `pip install 'bsi-icp[peers]'`).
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
      cage: interior                     # articulation: a cage inside the body
      cage_tets: 4000
      iterations: 30
      k_max: 2.0
  - name: baseline
    params:
      align: none
      cage: interior
      cage_tets: 4000
      iterations: 30
  - name: nricp_amberg                   # trimesh defaults (the SOURCES.md reference figures)
  - name: nricp_sumner
  - name: cpd
    params:
      n_points: 2000

# Tuned defaults for human body scans (articulated, same person, already in one frame): an
# interior cage (pytetwild on the watertight body) moves limbs independently; add
# --landmarks FILE for large articulations. Measured (docs/registration.md): jump d03 / s005
# with landmarks, ground-truth error 0.0071 / 0.0065 of the diagonal in about 50 s.
method: bsi
align: none
cage: interior
cage_tets: 600
iterations: 10
rounds: 1
hks_eigenpairs: 30
k_max: 2.0
delta: 0.1
lambda_fit: 1.0
lambda_smooth: 0.0001

# Figure 1: the "most conformal" map of a volumetric cube with its eight corners moved.
mesh: {generator: cube, cells: [8, 8, 8]}
handles:
  - select: {corners: true}
    offsets:
      - [-0.15, -0.10,  0.05]
      - [ 0.10, -0.20, -0.10]
      - [-0.05,  0.15, -0.20]
      - [ 0.20,  0.10,  0.10]
      - [ 0.15, -0.05,  0.20]
      - [-0.20,  0.05, -0.05]
      - [ 0.05,  0.20,  0.15]
      - [-0.10, -0.15,  0.20]
hard: true
energy: eqc
eqc_k0: 50
max_rounds: 6
eps: 1.0e-3
eqc_max_outer: 10

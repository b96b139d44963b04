# Figure 2 (i): extremal quasiconformal map (tau-feasibility loop from k = 50)
mesh: {generator: bar, cells: [30, 5, 5]}
handles:
  - select: {x_max: 2}
    fixed: true
  - select: {x_min: 28}
    rotate:
      - {axis: [1, 0, 0], degrees: 70}
      - {axis: [0, 1, 0], degrees: 45}
    translate: [-16, 0, 8]
hard: true
max_rounds: 6
eps: 1.0e-3
energy: eqc
eqc_k0: 50
eqc_max_outer: 16

# Figure 2 (b): arap restricted to 2-bounded conformal distortion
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
energy: arap
space: bcd
k: 2

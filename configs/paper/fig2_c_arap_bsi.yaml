# Figure 2 (c): arap restricted to sqrt(2)-bounded scaled isometry
mesh: {generator: bar, cells: [30, 5, 5]}
handles:
  - select: {x_max: 2}
    fixed: true
  - select: {x_min: 28}
    rotate:
      - {axis: [1, 0, 0], degrees: 70}
      - {axis: [0, 1, 0], degrees: 45}
    translate: [-10, 0, 10]
hard: true
max_rounds: 30
eps: 1.0e-4
energy: arap
space: bsi
k: 1.4142135623730951

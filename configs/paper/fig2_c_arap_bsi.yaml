# Figure 2 (c): arap restricted to sqrt(2)-bounded scaled isometry
mesh: {generator: bar, cells: [30, 5, 5]}
handles:
  - select: {x_max: 2}
    fixed: true
  - select: {x_min: 28}
    rotate:
      - {axis: [1, 0, 0], degrees: 70}
      - {axis: [0, 1, 0], degrees: 45}
    translate: [-16, 0, 8]
# hard handles: phase I stalls at t = 0.016 > 0 on this bar (no strictly feasible start found),
# so the handles are soft (weight handle_weight = 1000); metrics.json reports the handle residual
hard: false
handle_weight: 1000
max_rounds: 20
eps: 1.0e-3
energy: arap
space: bsi
k: 1.4142135623730951

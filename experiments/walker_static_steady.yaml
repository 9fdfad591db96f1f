# Steady-state refinement of the static-set walker path (docs/walker.md): walker_static.yaml scores the
# 8th drive period, which near this resonance is not yet the limit cycle (its optimum, 3.03 mm at
# period 8, costs 7.19 mm at period 20). This run starts from that optimum
# (envs/data/walker_static_design.npy, 21.124 Hz) and scores period 20. Corner shifts are bounded
# around the start design. Everything else as walker_static.yaml. Session 5: 7.19 -> 1.31 mm in 150
# evaluations (898 s), f 21.22 Hz; design in envs/data/walker_static_steady_design.npy.
grid: {n_cols: 11, n_rows: 5}
design: {type: file, path: ../envs/data/walker_static_design.npy}   # optimum of walker_static.yaml (8 periods)
material: {stiffness: static}
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
struts:
  - block_a: bottom_middle
    block_b: top_middle
    pinned_midpoint: true
    actuator_mass: 5.0e-6
    signal: {type: triangle, frequency_hz: 21.124, amplitude_mm: 2.0}   # the 8-period optimum
endeffector: lower_right
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 51, phase0: 4.71238898038469}   # phase0 3 pi/2: best quarter offset for the start design
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # period 20: the limit cycle
optimizer:
  maxeval: 150
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5                  # larger first MMA steps overlapped neighbouring blocks
  optimize_frequency: true
  optimize_amplitude: false          # the thesis keeps A = 2 mm
  bounds: {frequency_hz: [10.0, 25.0]}
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 2.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false                  # triangle wave: speed 4 A f <= 200 mm/s inside these bounds

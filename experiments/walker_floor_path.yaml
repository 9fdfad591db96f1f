# The walking robot on the floor (issue 5) with the path-optimised design of experiments/walker.yaml
# (static hinge set, from (14 Hz, 2 mm): C = 2.28 mm at 19.05 Hz at period 20; corners in
# envs/data/walker_path_design.npy), put upright on a floor with in-plane gravity, penalty normal force
# with damping and regularised Coulomb friction; the strut's midpoint is free, so the robot can move.
# Triangle drive at the optimised (f, A). Everything else as experiments/walker_floor.yaml (docs/walker.md).
# Floor values are assumptions (no measured friction of PLA on the thesis's floor): 20 N/mm per
# corner, smoothing depth 0.01 mm, mu = 0.4, slip velocity scale 10 mm/s, 3e-3 N s/mm normal damping.
grid: {n_cols: 11, n_rows: 5}
design: {type: file, path: ../envs/data/walker_path_design.npy}   # path-optimised (experiments/walker.yaml, C = 2.28 mm at period 20)
material: {stiffness: static}
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
  - {type: gravity, g_mm_s2: 9806.65}
  - {type: floor, stiffness_n_mm: 20.0, delta_mm: 0.01}
  - {type: floor_friction, mu: 0.4, slip_velocity_mm_s: 10.0, damping_n_s_mm: 3.0e-3}
struts:
  - block_a: bottom_middle
    block_b: top_middle
    pinned_midpoint: false
    actuator_mass: 5.0e-6
    signal: {type: triangle, frequency_hz: 19.0547, amplitude_mm: 2.0}   # the path optimum
endeffector: lower_right
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 51, phase0: 4.71238898038469}   # as experiments/walker.yaml
velocity: {n_cycles: 8, forward: 1}       # mean velocity over the last 8 periods; forward = +x (right), the direction it walks
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float32, max_overlap_mm: 1.0}   # the walker.yaml design's blocks penetrate 0.3 mm without the floor, 0.62 mm on it (docs/walker.md, known issue)

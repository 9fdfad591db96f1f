# The walker the toolkit designs for walking (issue 21): the velocity optimum of
# `metarobo optimize-velocity experiments/walker_velocity.yaml` (corners in
# envs/data/walker_velocity_design.npy) on the floor of experiments/walker_floor.yaml (gravity, penalty
# floor, regularised friction, strut midpoint free), static hinge set as the design run. It walks to -x.
# The env default walker (envs/walker.py DEFAULT_CONFIG) and the design `metarobo export` prints.
# On the floor its blocks never overlap (0.000 mm over 24 periods, float32); in the walker-floor study's
# other phase (strut midpoint pinned, no floor: the path-design condition, not how it walks) blocks 9 and
# 10 press 0.42 mm into each other, so the overlap check only reports (simulation.max_overlap_mm: null).
# Floor values are assumptions (no measured friction of PLA on the thesis's floor): docs/walker.md.
grid: {n_cols: 11, n_rows: 5}
design: {type: file, path: ../envs/data/walker_velocity_design.npy}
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
    signal: {type: triangle, frequency_hz: 19.2492, amplitude_mm: 2.0}   # the velocity optimum's drive
endeffector: lower_right
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 24}   # only sets 24 samples per period
velocity: {n_cycles: 12, forward: -1}     # mean velocity over the last 12 periods; forward = -x, the direction it walks
simulation: {n_periods: 24, solver: verlet, cfl: 1.0, dtype: float32, max_overlap_mm: null}   # the env floor-model settings; overlap only reported: see the header

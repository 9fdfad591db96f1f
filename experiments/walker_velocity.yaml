# Design for velocity (issue 5, beyond the thesis): start from the path-optimised walker
# (envs/data/walker_path_design.npy, from `metarobo optimize experiments/walker.yaml`) on the floor
# (gravity, penalty contact, friction; strut midpoint free) and let MMA move the corners (and f)
# to maximise the mean forward (-x, the direction it walks) body velocity over the last 4 of 12 drive periods.
# `metarobo optimize-velocity experiments/walker_velocity.yaml --out out/walker_velocity` (about 2 min).
# The start's blocks 5/6 touch at rest (-0.16 mm apart) and trial designs press blocks into each other, so
# the overlap check would fail most trials (it did: 15.8 -> 16.0 mm/s, 84 evaluations); instead it only
# reports, the rest separation is a constraint (min_separation_mm 0, the default) and the penetration of
# every frame is a penalty (optimizer.overlap_penalty, mm/s per mm): the optimum (29.9 mm/s, 19.25 Hz)
# has none left (envs/data/walker_velocity_design.npy, experiments/walker_velocity_found.yaml).
# The history's cost_mm column is then minus the velocity in mm/s. No frequency_scan here: on the floor the
# mean velocity over a few periods is sensitive at the level of the time discretisation (docs/walker.md), so a
# batched scan's values are not comparable with single runs.
# Issue 20: 'surrogate' makes that command the surrogate-assisted search (screen and optimise on the shipped
# walker-velocity surrogate, verify 5 designs in one batch, refine with simulator MMA): 48.39 mm/s at 11.87 Hz
# in 50-86 s, where the MMA alone (--simulator-only) now stops at 15.79 -> 15.55 mm/s (docs/surrogate.md 'Walker velocity').
surrogate: surrogate_walker_velocity.yaml
grid: {n_cols: 11, n_rows: 5}
design: {type: file, path: ../envs/data/walker_path_design.npy}
material: {stiffness: static}   # as experiments/walker.yaml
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
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 24}   # only sets 24 samples per period
velocity: {n_cycles: 4, forward: -1}        # -x: the direction this design walks on the floor (walker-floor_path)
simulation: {n_periods: 12, solver: verlet, cfl: 1.0, dtype: float64, max_overlap_mm: null}   # overlap only reported: the penalty below removes it
optimizer:
  maxeval: 150
  overlap_penalty: 20.0          # mm/s of cost per mm of summed penetration (metarobo.overlap.overlap_penalty)
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.0
  optimize_frequency: true
  optimize_amplitude: false
  bounds: {frequency_hz: [10.0, 30.0]}
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 2.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false

# Multi-gait search (thesis Outlook and SI sections 7-8): ONE 13 x 9 metamaterial whose endeffector
# traces a clockwise ellipse when driven at 14 Hz and a counter-clockwise one at 18 Hz, both with
# the same amplitude A = 2 mm (raised cosine, A = peak-to-peak travel). Rotating squares (15 deg,
# spacing 15 mm), thesis dynamic hinge stiffness, driven vertically at the top-left block, top-right
# and lower-middle blocks clamped, endeffector the lower-right block (as the 13 x 7 path cases).
# f and A are fixed (the gaits are defined by them); only the corners are optimised.
# areal_density 1.4e-7 Mg/mm^2 (~23 x PLA, loaded blocks): with PLA the lowest mode of this clamped
# grid is at 57.7 Hz and the endeffector only follows the drive quasi-statically at 14-18 Hz; the
# heavier blocks put the first modes at ~12 and ~14 Hz. zeta 0.05 (thesis 0.0186) so 6 periods reach
# the limit cycle. Targets: vertical ellipses 0.15 x 0.3 mm, phase0 the quarter-step offset that best
# fits the start design's path. 'search' configures 'metarobo multigait' (docs/surrogate.md).
grid: {n_cols: 13, n_rows: 9}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: dynamic, areal_density: 1.4e-7}
effects:
  - hinges
  - {type: ground_damping, zeta: 0.05}
  - contact
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 14.0, amplitude_mm: 2.0}
endeffector: lower_right
conditions:
  - {frequency_hz: 14.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 0.15, rb_mm: 0.3, direction: cw, n_points: 24, phase0: 0.785398163397}}
  - {frequency_hz: 18.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 0.15, rb_mm: 0.3, direction: ccw, n_points: 24, phase0: 0.523598775598}}
simulation: {n_periods: 6, solver: verlet, cfl: 0.5, dtype: float64}
optimizer:
  maxeval: 20
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5
  optimize_frequency: false
  optimize_amplitude: false
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.7, 1.5]
search:
  simulator_only: {maxeval: 8}          # MMA evaluations on simulator gradients
  surrogate_assisted:
    checkpoint: ../checkpoints/surrogate_multigait/surrogate.ckpt
    surrogate_config: surrogate_multigait.yaml
    n_screen: 1024                      # candidates drawn like the training designs, ranked by the surrogate (4096: 9 s more, ended higher in session 5)
    n_starts: 3                         # best screened designs (plus the start) optimised on the surrogate
    surrogate_maxeval: 50               # MMA evaluations on the surrogate per start
    trust_mm: 0.1                       # bound on each smooth-mode amplitude around a start (mm): stay in the training family
    n_verify: 4                         # surrogate optima verified with the simulator (one batched simulation)
    corrections: 2                      # rounds of the surrogate corrected by its error at the best verified design (a third was rejected in session 5)
    correction_trust_mm: [0.05, 0.1, 0.2]   # one corrected optimum per radius per round, verified in one batch
    refine_maxeval: 0                   # simulator-gradient MMA steps afterwards (each ~12 s here: the rounds above gain more per second)

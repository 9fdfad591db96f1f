# BLOCK-TO-BLOCK CONTACT STUDY, one start: experiments/rules/ellipse_horizontal_overlap_allowed.yaml's
# search (the best scan point, 150 MMA evaluations, refinement; there 4.86 mm with blocks 11 and 12
# passing 1.66 mm through each other) with block-to-block contact physics instead of letting them pass:
# the `block_contact` effect (docs/config.md 'Block-to-block contact'; the thesis's simulator did not
# have it) at 30 N/mm per corner (omega_max 12394 -> 32329 rad/s: 2.6 x the steps). With a penalty
# contact the blocks' penetration is the contact's compliance, not a design that passes through
# itself: the overlap check stays on with a 0.3 mm tolerance (0.05 mm without contact), and the result
# is re-simulated at 3 x the stiffness (and half the step) to show C does not depend on it.
# Everything else is the thesis-faithful experiments/ellipse_horizontal.yaml.
# Result: docs/optimization.md ('Rules studies').
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace the angle
material: {stiffness: static}          # SI Table 1 static set; areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
  - {type: block_contact, stiffness_n_mm: 30.0}   # penalty per corner (N/mm); delta_mm 0.01, reach_mm 5 (defaults)
clamps: [lower_middle]
drives:
  - block: top_middle
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # thesis start; A = peak-to-peak travel
endeffector: lower_right
target: {type: ellipse, ra_mm: 10.0, rb_mm: 5.0, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64, max_overlap_mm: 0.3}   # score period 20; penetration up to 0.3 mm is the contact's compliance
optimizer:
  maxeval: 300                      # MMA evaluations in all (starts + refinement); the scan's batched simulations come on top
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5                  # box around each start design, per corner coordinate
  optimize_frequency: true
  optimize_amplitude: true
  bounds: {frequency_hz: [10.0, 25.0], amplitude_mm: [2.0, 16.0]}
  cost: l2                           # thesis Eq. 1 (the search's last stages and its refinement use it)
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0           # neighbouring blocks must not overlap at rest
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false
search:                              # global search before MMA (docs/optimization.md, 'Global search')
  families: {angle_deg: [15, 20, 25, 30]}   # start designs: rotating squares of these angles
  n_frequencies: 16                  # each scored at 16 x 8 (f, A) points over the bounds, one batch per family
  n_amplitudes: 8
  free_phase: true                   # the target's drive phase is chosen by the search (the thesis does not state it)
  starts: 1                          # MMA from the best scan point ...
  start_maxeval: 150                 # ... 150 evaluations each: phase-free cost, then Eq. 1
  stages:
    - {cost: phase_free, share: 0.4}
    - {cost: l2, share: 0.6}

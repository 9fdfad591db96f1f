# BLOCK-TO-BLOCK CONTACT STUDY: experiments/ellipse_horizontal.yaml (the thesis-faithful config) plus
# block-to-block contact physics, which the thesis's simulator did not have: the `block_contact` effect
# (a penalty force on block corners inside other blocks, docs/config.md 'Block-to-block contact'), so
# that the endeffector block 12 can press against its neighbour 11 instead of passing through it. The
# overlap check stays on (tolerance 0.05 mm) and everything else, the search included, is unchanged.
# Cost: the contact stiffness enters omega_max (12394 -> 55906 rad/s at 100 N/mm), so each simulation
# takes about 4 x the faithful config's steps.
# Thesis horizontal-ellipse case (paper Results, Fig. 5 A2-D2): 13 x 7 blocks, driven vertically at
# the top-middle block, only the lower-middle block clamped, endeffector the lower-right block.
# Target: x = ra cos t, y = rb sin t (Eq. 5), ra/rb = 10/5 mm, 51 points, CCW.
# Thesis optimum (20.23 Hz, 8.59 mm), C ~ 5 mm.
# Thesis-faithful: the static hinge set (SI Table 1; the thesis's optimisations came before the
# dynamic tuning, SI section 4), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2), damping
# ratio 1.86 %, hinge contact, f and A free inside the thesis's range (10-25 Hz, 2-16 mm).
# Result and timing: docs/optimization.md ('Thesis cases'); the design's figure: docs/figures/.
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace the angle
material: {stiffness: static}          # SI Table 1 static set; areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
  - {type: block_contact, stiffness_n_mm: 100.0}   # penalty per corner (N/mm); delta_mm 0.01, reach_mm 5 (defaults)
clamps: [lower_middle]
drives:
  - block: top_middle
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # thesis start; A = peak-to-peak travel
endeffector: lower_right
target: {type: ellipse, ra_mm: 10.0, rb_mm: 5.0, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # score period 20: the limit cycle (checked in result.json's verification)
optimizer:
  maxeval: 700                      # MMA evaluations in all (starts + refinement); the scan's batched simulations come on top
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
  starts: 3                          # MMA from the 3 best distinct scan points ...
  start_maxeval: 150                 # ... 150 evaluations each: phase-free cost, then Eq. 1
  stages:
    - {cost: phase_free, share: 0.4}
    - {cost: l2, share: 0.6}

# Thesis horizontal-ellipse case (paper Results, Fig. 5 A2-D2): 13 x 7 blocks, driven vertically at
# the top-middle block, only the lower-middle block clamped, endeffector the lower-right block.
# Target: x = ra cos t, y = rb sin t (Eq. 5), ra/rb = 10/5 mm, 51 points, CCW.
# Thesis optimum (20.23 Hz, 8.59 mm), C ~ 5 mm.
# Thesis-faithful: the static hinge set (SI Table 1; the thesis's optimisations came before the
# dynamic tuning, SI section 4), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2), damping
# ratio 1.86 %, hinge contact, f and A free inside the thesis's range (10-25 Hz, 2-16 mm).
# The search solves a relaxed problem first (search.relax: f up to 40 Hz, A from 0.5 mm, the Xeryon
# stage's envelope), then projects each start's design into 10-25 Hz / 2-16 mm and refines it under
# these rules (docs/optimization.md, 'Global search'). Session 17: C = 3.75 mm on the limit cycle at
# 24.96 Hz / 5.10 mm, 348 evaluations, 5.3 min wall. Result: docs/optimization.md ('Thesis cases').
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace angle and hinge ratio
material: {stiffness: static}          # SI Table 1 static set; areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [lower_middle]
drives:
  - block: top_middle
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # thesis start; A = peak-to-peak travel
endeffector: lower_right
target: {type: ellipse, ra_mm: 10.0, rb_mm: 5.0, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # score period 20: the limit cycle (checked in result.json's verification)
optimizer:
  maxeval: 420                      # MMA evaluations in all (starts + refinement); the scan's batched simulations come on top
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5                  # box around each start design, per corner coordinate
  optimize_frequency: true
  optimize_amplitude: true
  bounds: {frequency_hz: [10.0, 25.0], amplitude_mm: [2.0, 16.0]}   # the thesis's range: the refinement and the result
  cost: l2                           # thesis Eq. 1 (the search's last stages and its refinement use it)
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0           # neighbouring blocks must not overlap at rest
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false
search:                              # global search before MMA (docs/optimization.md, 'Global search')
  families: {angle_deg: [33, 35, 37], hinge_ratio: [0.3, 0.35, 0.4]}   # start designs: rotating squares of these angles x hinge ratios
                                     # (hinge length / spacing); wider hinges than 0.15 leave the blocks room (session 16)
  relax: {bounds: {frequency_hz: [10.0, 40.0], amplitude_mm: [0.5, 16.0]}, actuator: true}   # the scan and the starts: a wider band and
                                     # the stage's envelope (400 mm/s), which ranks the small-amplitude starts of the best basin first
  n_frequencies: 16                  # each scored at 16 x 8 (f, A) points over the relaxed bounds, one batch per family
  n_amplitudes: 8
  free_phase: true                   # the target's drive phase is chosen by the search (the thesis does not state it)
  starts: 2                          # MMA from the 2 best distinct scan points ...
  start_maxeval: 120                 # ... 120 evaluations each: phase-free cost, then Eq. 1
  stages:
    - {cost: phase_free, share: 0.4}
    - {cost: l2, share: 0.6}

# Thesis vertical-ellipse case (paper Results, Fig. 5 A3-D3): 13 x 7 blocks, driven at the top-right
# block at 45 deg to the horizontal, the lower-middle block clamped, endeffector the lower-right block.
# Target: x = rb cos t, y = ra sin t (Eq. 6), 5 x 10 mm radii, 51 points, CCW.
# Thesis optimum (18.68 Hz, 15.50 mm), C ~ 5 mm.
# Thesis-faithful: the static hinge set (SI Table 1; the thesis's optimisations came before the
# dynamic tuning, SI section 4), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2), damping
# ratio 1.86 %, hinge contact, f and A free inside the thesis's range (10-25 Hz, 2-16 mm).
# Drive direction: "45 degrees (to the horizontal)" fits 45, 135, 225 and 315 deg; this config reads it
# as 315 (down and to the right at the first stroke): with this search it ends at 12.5-13.6 mm, the 45 deg
# reading at 17-19 mm (experiments/rules/ellipse_vertical_drive45.yaml, docs/optimization.md).
# The search solves a relaxed problem first (search.relax: f up to 40 Hz, A from 0.5 mm, the Xeryon
# stage's envelope), then projects into the thesis's band and refines under these rules.
# Session 17: C = 12.53 mm on the limit cycle at 21.50 Hz / 5.92 mm, 739 evaluations, 14.1 min; its
# design (shipped as experiments/data/ellipse_vertical_search_found.npy) goes on to 6.85 mm in
# experiments/ellipse_vertical_found.yaml. Result: docs/optimization.md ('Thesis cases').
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace the angle
material: {stiffness: static}          # SI Table 1 static set; areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [lower_middle]
drives:
  - block: top_right
    direction_deg: 315
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # thesis start; A = peak-to-peak travel
endeffector: lower_right
target: {type: ellipse, ra_mm: 5.0, rb_mm: 10.0, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 60, solver: verlet, cfl: 1.0, dtype: float64}   # score period 60: this grid's lowest mode (5-7 Hz) settles slowly; the limit cycle is checked in result.json's verification
optimizer:
  maxeval: 1100                     # MMA evaluations in all (screening, starts, refinement); the scan's batched simulations come on top
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 3.0                  # box around each start design, per corner coordinate (3 mm: 12.53 mm against 13.63 with 1.5)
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
  families: {angle_deg: [25, 30, 35], hinge_ratio: [0.15]}   # start designs: rotating squares of these angles
  relax: {bounds: {frequency_hz: [10.0, 40.0], amplitude_mm: [0.5, 16.0]}, actuator: true}   # the scan and the starts: a wider band and the stage's envelope
  n_frequencies: 31                  # each scored at 31 x 8 (f, A) points over the relaxed bounds, one batch per family
  n_amplitudes: 8
  free_phase: true                   # the target's drive phase is chosen by the search (the thesis does not state it)
  scan_periods: 20                   # the scan and the first stage score period 20 (cheaper), the l2 stage and the refinement period 60
  screen_starts: 12                  # short MMA runs (30 evaluations of the first stage) from 12 candidates,
  screen_maxeval: 30                 #   the best scan point of each (family, frequency)
  starts: 3                          # the 3 best screened go on ...
  start_maxeval: 200                 # ... 200 evaluations each: phase-free cost (period 20), then Eq. 1 (period 60)
  stages:
    - {cost: phase_free, share: 0.4, n_periods: 20}
    - {cost: l2, share: 0.6}

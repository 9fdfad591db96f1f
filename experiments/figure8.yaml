# Thesis figure-eight case (paper Results, Fig. 5 A1-D1): 13 x 7 blocks, driven vertically at the
# top-left block, top-right and lower-middle blocks fully clamped, endeffector the lower-right block.
# Target: x = ra cos t, y = rb sin t cos t (Eq. 3), ra/rb = 10/5 mm, 51 points, parameter order
# unmodified (ccw). Thesis optimum (19.40 Hz, 13.62 mm), C ~ 5 mm.
# Thesis-faithful: the static hinge set (SI Table 1; the thesis's optimisations came before the
# dynamic tuning, SI section 4), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2), damping
# ratio 1.86 %, hinge contact, f and A free inside the thesis's range (10-25 Hz, 2-16 mm).
# Result (session 10: C = 0.669 mm, 25.0 Hz / 12.04 mm, no block overlap) and timing: docs/optimization.md
# ('Thesis cases'); the design's figure: docs/figures/thesis_figure8.png.
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace the angle
material: {stiffness: static}          # SI Table 1 static set; areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # thesis start; A = peak-to-peak travel
endeffector: lower_right
target: {type: figure8, ra_mm: 10.0, rb_mm: 5.0, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # score period 20: the limit cycle (checked in result.json's verification)
optimizer:
  maxeval: 1300                     # MMA evaluations in all (screening, starts, refinement); the scan's batched simulations come on top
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
  scan_check_overlap: false          # the scan and the stages pass through trial designs whose blocks overlap (reported, not failed);
                                     # the refinement, the starts' final comparison and the verification keep the 0.05 mm check
  screen_starts: 24                  # short MMA runs (20 evaluations of the first stage) from 24 candidates:
  screen_maxeval: 20                 #   the best scan point of each (family, frequency) ...
  screen_amplitude_bands: 2          #   ... 12 with A in 2-9 mm, 12 in 9-16 mm (the scan cost favours large A)
  starts: 3                          # the 3 best screened go on ...
  start_maxeval: 200                 # ... 200 evaluations each: phase-free cost, then Eq. 1
  stages:
    - {cost: phase_free, share: 0.4, check_overlap: false}
    - {cost: l2, share: 0.6, check_overlap: false}

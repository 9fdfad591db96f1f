# Thesis horizontal-ellipse case (paper Results, Fig. 5 A2-D2): 13 x 7 blocks, driven vertically at
# the top-middle block, only the lower-middle block clamped, endeffector the lower-right block.
# Target: x = ra cos t, y = rb sin t (Eq. 5), ra/rb = 10/5 mm, 51 points, CCW.
# Thesis optimum (20.23 Hz, 8.59 mm), C ~ 5 mm.
# Thesis-faithful: the static hinge set (SI Table 1; the thesis's optimisations came before the
# dynamic tuning, SI section 4), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2), damping
# ratio 1.86 %, hinge contact, f and A free inside the thesis's range (10-25 Hz, 2-16 mm).
# Session 16: C = 5.70 mm on the limit cycle at 24.98 Hz / 9.33 mm, 14.3 min wall (load 2-3).
# Result and timing: docs/optimization.md ('Thesis cases'); the design's figure: docs/figures/.
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace the angle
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
  maxeval: 900                      # MMA evaluations in all (screening, starts, refinement); the scan's batched simulations come on top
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
  families: {angle_deg: [33, 35, 37], hinge_ratio: [0.3, 0.35, 0.4]}   # start designs: rotating squares of these angles x hinge ratios
                                     # (hinge length / spacing); session 16: wider hinges than the 0.15 of 15-30 deg took C from 7.71 to 5.70 mm
  n_frequencies: 16                  # each scored at 16 x 8 (f, A) points over the bounds, one batch per family
  n_amplitudes: 8
  free_phase: true                   # the target's drive phase is chosen by the search (the thesis does not state it)
  screen_starts: 12                  # short MMA runs (20 evaluations of the first stage) from 12 candidates,
  screen_maxeval: 20                 #   the best scan point of each (family, frequency)
  starts: 3                          # the 3 best screened go on ...
  start_maxeval: 150                 # ... 150 evaluations each: phase-free cost, then Eq. 1
  stages:
    - {cost: phase_free, share: 0.4}
    - {cost: l2, share: 0.6}

# Thesis vertical-ellipse case (paper Results, Fig. 5 A3-D3): 13 x 7 blocks, driven at the top-right
# block at 45 deg to the horizontal (read as 315 deg, as experiments/ellipse_vertical.yaml), the
# lower-middle block clamped, endeffector the lower-right block.
# Target: x = rb cos t, y = ra sin t (Eq. 6), 5 x 10 mm radii, 51 points, CCW.
# Thesis optimum (18.68 Hz, 15.50 mm), C ~ 5 mm.
# STAGE-FEASIBLE VARIANT: the drive must stay inside the Xeryon XLA-5's envelope (400 mm/s,
# 840 m/s^2; metarobo/hardware/limits.py) as an optimisation constraint, at any frequency the model
# makes sense for (10-40 Hz). Otherwise as the thesis-faithful experiments/ellipse_vertical.yaml,
# whose relaxed stages are this problem. Result: docs/optimization.md ('Stage-feasible variants').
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
  bounds: {frequency_hz: [10.0, 40.0], amplitude_mm: [0.5, 16.0]}
  cost: l2                           # thesis Eq. 1 (the search's last stages and its refinement use it)
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0           # neighbouring blocks must not overlap at rest
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: true                    # Xeryon XLA-5: peak speed pi f A <= 400 mm/s, peak acceleration 2 pi^2 f^2 A <= 840 m/s^2
search:                              # global search before MMA (docs/optimization.md, 'Global search')
  families: {angle_deg: [25, 30, 35], hinge_ratio: [0.15]}   # start designs: rotating squares of these angles
  n_frequencies: 31                  # each scored at 31 x 8 (f, A) points over the bounds, one batch per family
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

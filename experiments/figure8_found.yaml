# The thesis figure-eight (experiments/figure8.yaml's rules, all of them: the static set, PLA 5 mm,
# zeta 1.86 %, hinge contact, the block-overlap check at 0.05 mm, f in 10-25 Hz, A in 2-16 mm, the
# thesis's constraints) started from the design that experiments/rules/figure8_overlap_allowed.yaml
# found (session 10: C = 0.525 mm at 25.00 Hz / 12.38 mm; its blocks never overlap, so it is a
# design of the faithful rules). This run re-scores it under these rules (result.json:
# cost_initial_mm, verification) and lets MMA refine it for 30 evaluations.
# Target phase: the drive phase the search chose (phase0). docs/optimization.md, 'Thesis cases'.
grid:
  n_cols: 13
  n_rows: 7
design:
  type: file
  path: data/figure8_found.npy
material:
  stiffness: static
effects:
- hinges
- type: ground_damping
  zeta: 0.0186
- contact
clamps:
- top_right
- lower_middle
drives:
- block: top_left
  direction_deg: 90
  signal:
    type: raised_cosine
    frequency_hz: 24.999265807105854
    amplitude_mm: 12.379817456706471
endeffector: lower_right
target:
  type: figure8
  ra_mm: 10.0
  rb_mm: 5.0
  direction: ccw
  n_points: 51
  phase0: -4.681589052408319
simulation:
  n_periods: 20
  solver: verlet
  cfl: 1.0
  dtype: float64
optimizer:
  maxeval: 30
  ftol_rel: 1.0e-06
  xtol_rel: 1.0e-06
  parametrisation: free_corners
  max_shift_mm: 1.5
  optimize_frequency: true
  optimize_amplitude: true
  bounds:
    frequency_hz:
    - 10.0
    - 25.0
    amplitude_mm:
    - 2.0
    - 16.0
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio:
    - 0.5
    - 2.0
    actuator: false

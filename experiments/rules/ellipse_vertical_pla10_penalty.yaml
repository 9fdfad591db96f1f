# THE 10 MM PRINT (allowed by the issue if stated), continued with the overlap penalty (session 17):
# experiments/rules/ellipse_vertical_pla10_from_wide_drive.yaml's design (C = 17.105 mm, its blocks at the
# 0.05 mm overlap tolerance) under the same faithful bounds, but with the overlap check off during MMA and
# optimizer.overlap_penalty: 10 (10 x sqrt(sum of squared penetration depths), mm) added to Eq. 1, so MMA
# can leave the overlap cliff instead of failing at it. The result must still obey the faithful rule
# (block overlap <= 0.05 mm), which result.json's verification reports (max_block_overlap_mm).
# Result (measured): C = 17.06 mm on the limit cycle (from period 36) at 21.95 Hz / 6.97 mm, half step
# -0.002 mm, block overlap 0.000 mm (0.0008 at half the step), 69 evaluations (xtol), 278 s: a local
# minimum 0.04 mm below the start, now clear of the cliff. docs/optimization.md ('Thesis cases').
grid:
  n_cols: 13
  n_rows: 7
design:
  type: file
  path: ../data/ellipse_vertical_wide_drive_found.npy
material:
  stiffness: static
  areal_density: 1.24e-08
effects:
- hinges
- type: ground_damping
  zeta: 0.0186
- contact
clamps:
- lower_middle
drives:
- block: top_right
  direction_deg: 45
  signal:
    type: raised_cosine
    frequency_hz: 21.930972259411686
    amplitude_mm: 6.972695680656495
endeffector: lower_right
target:
  type: ellipse
  ra_mm: 5.0
  rb_mm: 10.0
  direction: ccw
  n_points: 51
  phase0: -4.804788764313801
simulation:
  n_periods: 60
  solver: verlet
  cfl: 1.0
  dtype: float64
  max_overlap_mm: null
optimizer:
  maxeval: 150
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
  overlap_penalty: 10.0

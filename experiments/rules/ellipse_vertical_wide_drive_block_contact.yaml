# BLOCK-TO-BLOCK CONTACT STUDY, continued: the design experiments/rules/ellipse_vertical_wide_drive.yaml
# found (17.10 mm on the limit cycle at 31.07 Hz / 6.97 mm, shipped in experiments/data; its blocks sit
# at the 0.05 mm overlap tolerance, where MMA stopped) continued with block-to-block contact physics
# (`block_contact`, 30 N/mm per corner; penetration up to 0.3 mm is the contact's compliance), a new
# 1.5 mm corner box about it and Eq. 1 alone. Drive range as that study (10-40 Hz, 0.5-16 mm).
# Result: docs/optimization.md ('Rules studies').
grid:
  n_cols: 13
  n_rows: 7
design:
  type: file
  path: ../data/ellipse_vertical_wide_drive_found.npy
material:
  stiffness: static
effects:
- hinges
- type: ground_damping
  zeta: 0.0186
- contact
- type: block_contact
  stiffness_n_mm: 30.0
clamps:
- lower_middle
drives:
- block: top_right
  direction_deg: 45
  signal:
    type: raised_cosine
    frequency_hz: 31.065224078138566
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
  max_overlap_mm: 0.3
optimizer:
  maxeval: 120
  ftol_rel: 1.0e-06
  xtol_rel: 1.0e-06
  parametrisation: free_corners
  max_shift_mm: 1.5
  optimize_frequency: true
  optimize_amplitude: true
  bounds:
    frequency_hz:
    - 10.0
    - 40.0
    amplitude_mm:
    - 0.5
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

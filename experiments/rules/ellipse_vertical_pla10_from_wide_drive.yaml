# THE 10 MM PRINT (allowed by the issue if stated; session 16): the design that
# experiments/rules/ellipse_vertical_wide_drive.yaml found at 31.07 Hz / 6.97 mm (5 mm PLA, drive range
# widened to 10-40 Hz) printed 10 mm thick (areal density 1.24e-8 Mg/mm^2) and driven at
# f * sqrt(6.18e-9 / 1.24e-8) = 21.93 Hz, inside the thesis's 10-25 Hz. Mass and the ground dashpots
# scale as rho and sqrt(rho), so time scales by sqrt(rho) and the path is the same: C = 17.105 mm
# (measured), now under the faithful drive band. MMA (40 evaluations at most, the faithful bounds)
# does not move it. Result: docs/optimization.md ('Thesis cases', session 16).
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
optimizer:
  maxeval: 40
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

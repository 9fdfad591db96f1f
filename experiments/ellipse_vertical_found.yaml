# The thesis vertical ellipse (experiments/ellipse_vertical.yaml's rules, all of them: the static set,
# PLA 5 mm, zeta 1.86 %, hinge contact, f in 10-25 Hz, A in 2-16 mm, the thesis's constraints, the
# drive at 315 deg) continued from the design that experiments/ellipse_vertical.yaml found (session 17:
# C = 12.53 mm at 21.50 Hz / 5.92 mm, its blocks at the 0.05 mm overlap tolerance; shipped in
# experiments/data). MMA goes on with the overlap check off and optimizer.overlap_penalty: 10
# (10 x sqrt(sum of squared penetration depths), mm, added to Eq. 1), so it can pass the cliff of
# touching blocks instead of failing at it, as the figure eight's search does; the result must still
# obey the no-overlap rule (<= 0.05 mm), which result.json's verification reports. A new 1.5 mm corner
# box about the design; the hinge-length bounds are relative to it (check them against the family's).
# Result (measured): C = 6.85 mm on the limit cycle (from period 17) at 21.60 Hz / 7.35 mm, half step
# +0.0005 mm, block overlap 0.000 mm (0.0003 at half the step), 129 evaluations (xtol).
# Target phase: the drive phase the search chose (phase0). docs/optimization.md, 'Thesis cases'.
grid:
  n_cols: 13
  n_rows: 7
design:
  type: file
  path: data/ellipse_vertical_search_found.npy
material:
  stiffness: static
effects:
- hinges
- type: ground_damping
  zeta: 0.0186
- contact
clamps:
- lower_middle
drives:
- block: top_right
  direction_deg: 315
  signal:
    type: raised_cosine
    frequency_hz: 21.49795972037524
    amplitude_mm: 5.922605714563786
endeffector: lower_right
target:
  type: ellipse
  ra_mm: 5.0
  rb_mm: 10.0
  direction: ccw
  n_points: 51
  phase0: 0.0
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

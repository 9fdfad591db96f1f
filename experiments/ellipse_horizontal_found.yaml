# The thesis horizontal ellipse (experiments/ellipse_horizontal.yaml's rules, all of them: the static
# set, PLA 5 mm, zeta 1.86 %, hinge contact, the block-overlap check at 0.05 mm, f in 10-25 Hz, A in
# 2-16 mm, the thesis's constraints) started from the design that experiments/ellipse_horizontal_stage.yaml
# found (session 16: C = 5.075 mm at 25.75 Hz / 4.94 mm inside the Xeryon stage's envelope; start family
# rotating squares 33 deg, hinge ratio 0.35; shipped in experiments/data). Its frequency is set to the
# band's 25 Hz and MMA refines it under the faithful rules (a new 1.5 mm corner box about it; the hinge
# ratios stay 0.62-1.31 of the family's, inside 0.5-2). Result: C = 4.78 mm on the limit cycle at
# 25.00 Hz / 4.98 mm, and its drive stays inside the stage's envelope (391 mm/s, 61 m/s^2).
# Target phase: the drive phase the stage search chose (phase0). docs/optimization.md, 'Thesis cases'.
grid:
  n_cols: 13
  n_rows: 7
design:
  type: file
  path: data/ellipse_horizontal_stage_found.npy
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
- block: top_middle
  direction_deg: 90
  signal:
    type: raised_cosine
    frequency_hz: 25.0               # the stage design's 25.75 Hz brought into the thesis's 10-25 Hz band (C 7.93 mm there)
    amplitude_mm: 4.944002427837273
endeffector: lower_right
target:
  type: ellipse
  ra_mm: 10.0
  rb_mm: 5.0
  direction: ccw
  n_points: 51
  phase0: -4.804788764313801
simulation:
  n_periods: 20
  solver: verlet
  cfl: 1.0
  dtype: float64
optimizer:
  maxeval: 200                      # 106 used (xtol_rel)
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

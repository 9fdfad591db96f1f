# Thesis walking-robot case (paper "Case study", SI sections 1 and 6): one of the two identical 11 x 5
# metamaterials, a body-mounted linear actuator (imaginary strut) between the top-middle and
# bottom-middle block centroids, strut midpoint pinned (the thesis's optimisation model), no floor.
# Drive: Xeryon-style triangle wave (piecewise linear, crossings at t = 0, T/2, T), start
# (f, A) = (14 Hz, 2 mm); thesis optimum (15.35 Hz, 2.0 mm), cost ~4 mm.
# Endeffector: lower-right block; target: horizontal ellipse ra/rb = 6/3 mm, 51 points, CCW.
# Hinges: the thesis's STATIC stiffness set (SI Table 1): first elastic mode 18.6 Hz, inside the drive
# band, as the thesis's 15.35 Hz optimum implies. With the dynamic set (first mode 69 Hz) the response
# stays quasi-static and MMA levels off at 14.8 mm after 500 evaluations (docs/walker.md).
# Masses: PLA blocks from the polygon (areal density 6.18e-9 Mg/mm^2 = 5 mm PLA). The actuator's
# moving parts are shared by the two metamaterials; each planar model carries half of them,
# split equally over its two actuated blocks (actuator_mass is the per-metamaterial share, Mg):
# 5 g per metamaterial (docs/walker.md).
# `metarobo optimize experiments/walker.yaml --out DIR`: 26.6 -> 2.28 mm at 19.05 Hz in 1,091 evaluations, about 6 minutes
# on 2 cores (native strut adjoint; docs/walker.md).
grid: {n_cols: 11, n_rows: 5}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: static}
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
struts:
  - block_a: bottom_middle
    block_b: top_middle
    pinned_midpoint: true
    actuator_mass: 5.0e-6
    signal: {type: triangle, frequency_hz: 14.0, amplitude_mm: 2.0}
endeffector: lower_right
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 51, phase0: 4.71238898038469}   # phase0 3 pi/2: best quarter offset for the start design
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # cfl 1.0 (stable below 2); the 20th period: the limit cycle near the resonance (the 8th is not yet)
optimizer:
  maxeval: 1500
  frequency_scan: 31                 # score the start design at 31 frequencies over 10-25 Hz first ...
  scan_starts: 3                     # ... and run MMA from the 3 best of them in turn (MMA is local: outcomes differ by start)
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5                  # larger first MMA steps overlapped neighbouring blocks
  optimize_frequency: true
  optimize_amplitude: false          # the thesis keeps A = 2 mm
  bounds: {frequency_hz: [10.0, 25.0]}
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 2.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false                  # triangle wave: speed 4 A f <= 200 mm/s inside these bounds

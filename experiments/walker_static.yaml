# The walker path optimisation of walker.yaml with the thesis's STATIC hinge stiffness set (SI
# Table 1): first elastic mode 18.6 Hz instead of 69 Hz, so the drive can sit near a resonance as
# the thesis's 15.35 Hz optimum implies (docs/walker.md). Session 5 ran it with compiled torch steps
# (1-5 s per evaluation after 6-7.5 min compiles); the native strut adjoint now runs it at 0.2-0.4 s per
# evaluation without compiling. experiments/walker.yaml is the same case from 14 Hz with a frequency scan.
# Session 5: 26.7 -> 6.15 mm in 200 evaluations, then '--resume --maxeval 500': 3.03 mm at 21.12 Hz
# (C <= 4 mm; 1241 s in all; design in envs/data/walker_static_design.npy). Caveat: period 8 is
# not yet the limit cycle near this resonance: the 20th period of that design costs 7.19 mm.
# Thesis walking-robot case (paper "Case study", SI sections 1 and 6): one of the two identical 11 x 5
# metamaterials, a body-mounted linear actuator (imaginary strut) between the top-middle and
# bottom-middle block centroids, strut midpoint pinned (the thesis's optimisation model), no floor.
# Drive: Xeryon-style triangle wave (piecewise linear, crossings at t = 0, T/2, T), start
# (f, A) = (15.35 Hz, 2 mm) here (walker.yaml starts at 14 Hz); thesis optimum (15.35 Hz, 2.0 mm), cost ~4 mm.
# Endeffector: lower-right block; target: horizontal ellipse ra/rb = 6/3 mm, 51 points, CCW.
# Masses: PLA blocks from the polygon (areal density 6.18e-9 Mg/mm^2 = 5 mm PLA). The actuator's
# moving parts are shared by the two metamaterials; each planar model carries half of them,
# split equally over its two actuated blocks (actuator_mass is the per-metamaterial share, Mg):
# 5 g per metamaterial (docs/walker.md).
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
    signal: {type: triangle, frequency_hz: 15.35, amplitude_mm: 2.0}   # start at the thesis's optimum frequency (from 14 Hz this MMA ran to the 10 Hz bound: 12.3 mm)
endeffector: lower_right
target: {type: ellipse, ra_mm: 6.0, rb_mm: 3.0, direction: ccw, n_points: 51, phase0: 4.71238898038469}   # phase0 3 pi/2: best quarter offset for the start design
simulation: {n_periods: 8, solver: verlet, cfl: 1.0, dtype: float64}   # cfl 1.0 (stable below 2); 8 periods reach the limit cycle (periodicity < 1e-4)
optimizer:
  maxeval: 200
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

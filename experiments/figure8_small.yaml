# Small figure-eight optimisation (a few minutes on 2 CPU cores): the README's main optimisation command.
# 7 x 4 rotating squares (15 deg, spacing 15 mm), thesis dynamic hinge stiffness, driven vertically
# at the top-left block, top-right block clamped, endeffector the lower-right block. Compared with
# the 13 x 7 thesis case (experiments/figure8.yaml): a smaller path (ra/rb = 1/0.5 mm, 25 points)
# driven near this small grid's first resonance (70 Hz, A = 1 mm; at 20 Hz it only follows the
# drive quasi-statically and cannot trace an eight), ground damping zeta = 0.05 so 8 periods reach
# the limit cycle, a larger step (cfl = 1.0, stable below 2) and 20 evaluations.
grid: {n_cols: 7, n_rows: 4}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: dynamic}
effects:
  - hinges
  - {type: ground_damping, zeta: 0.05}
  - contact
clamps: [top_right]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 70.0, amplitude_mm: 1.0}   # A = peak-to-peak travel
endeffector: lower_right
# phase0 = 3 pi/2: of the four quarter offsets, the one that best matches the start design's path.
target: {type: figure8, ra_mm: 1.0, rb_mm: 0.5, direction: ccw, n_points: 25, phase0: 4.71238898038469}
simulation: {n_periods: 8, solver: verlet, cfl: 1.0, dtype: float64}
optimizer:
  maxeval: 20
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5
  optimize_frequency: true
  optimize_amplitude: true
  bounds: {frequency_hz: [40.0, 120.0], amplitude_mm: [0.3, 3.0]}
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.7, 1.5]
    actuator: true            # Xeryon XLA-5: 400 mm/s, 840 m/s^2

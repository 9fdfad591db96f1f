# Thesis horizontal-ellipse case (Results, Fig. 5 A2-D2): 13 x 7 rotating squares, driven vertically at the
# top-middle block, only the lower-middle block clamped, endeffector the lower-right block.
# Target: x = ra cos t, y = rb sin t (Eq. 5), ra/rb = 10/5 mm, 51 points, counter-clockwise.
# Start (f, A) = (20 Hz, 7.5 mm); thesis optimum (20.23 Hz, 8.59 mm), cost ~5 mm.
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: dynamic}          # thesis SI Table 2 dynamic set
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [lower_middle]
drives:
  - block: top_middle
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 7.5}   # A = peak-to-peak travel
endeffector: lower_right
target: {type: ellipse, ra_mm: 10.0, rb_mm: 5.0, direction: ccw, n_points: 51, phase0: 0.0}
# 5 periods: from rest the start design's last-period samples settle to 0.0003 mm (of C) by period 4
# (measured over 30 periods); the history records each evaluation's periodicity to check this holds.
# cfl 1.0 (stability limit 2) moves the start design's last period by 0.0003 mm against cfl 0.5.
# compile stays off: the compiled 16-step graphs took over 7 minutes to build on the shared 2-core CPU.
simulation: {n_periods: 5, solver: verlet, cfl: 1.0, dtype: float64, compile: false}
optimizer:
  maxeval: 200
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners      # or bond_shifts
  max_shift_mm: 3.0
  optimize_frequency: true
  optimize_amplitude: true
  # as in figure8.yaml: with [10, 40] Hz x [2, 20] mm MMA's first steps (up to half the box) reach
  # amplitudes where the drive crushes its neighbours through the contact barrier
  bounds: {frequency_hz: [15.0, 25.0], amplitude_mm: [5.0, 16.0]}
  cost: l2                           # l2 (thesis Eq. 1) | phase_free | fourier
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0           # neighbouring blocks must not overlap (the gap angles do not ensure it)
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false                  # true: Xeryon XLA-5 limits (400 mm/s, 840 m/s^2); the thesis optimum exceeds 400 mm/s

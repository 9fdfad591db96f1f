# Small figure-eight path design: the README's first command (C 42.0 -> 3.46 mm; 46 s on 2 CPU cores with the native kernels' build, 24 s once built).
# The thesis's figure-eight case (experiments/figure8.yaml) shrunk to 9 x 5 blocks: rotating squares
# of 30 deg (first natural frequency 33 Hz with the static hinge set), driven vertically at the
# top-left block, top-right and lower-middle blocks clamped, endeffector the lower-right block;
# a figure-eight of half the thesis's size (ra/rb = 5/2.5 mm, Eq. 3, 51 points).
# A short global search (64 MMA evaluations in all): the start design scored at
# 4 x 4 (f, A) points just above the first natural frequency (batched simulations), MMA from the best with a phase-free cost first,
# then the thesis's Eq. 1 cost, then a refinement. The target's drive phase is chosen by the search
# (search.free_phase; the thesis does not state which target point belongs to drive phase 0).
grid: {n_cols: 9, n_rows: 5}
design: {type: rotating_squares, angle_deg: 30, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: static}           # thesis SI Table 1; PLA blocks 5 mm thick (6.18e-9 Mg/mm^2, the default)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 36.0, amplitude_mm: 6.4}   # A = peak-to-peak travel
endeffector: lower_right
target: {type: figure8, ra_mm: 5.0, rb_mm: 2.5, direction: ccw, n_points: 51, phase0: 0.0}
simulation: {n_periods: 20, solver: verlet, cfl: 1.0, dtype: float64}   # the 20th period: the limit cycle
optimizer:
  maxeval: 64
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5
  optimize_frequency: true
  optimize_amplitude: true
  bounds: {frequency_hz: [34.0, 40.0], amplitude_mm: [2.8, 8.2]}   # just above the first natural frequency (33 Hz)
  cost: l2
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
    actuator: false
search:
  n_frequencies: 4
  n_amplitudes: 4
  free_phase: true
  starts: 1
  start_maxeval: 48
  stages:
    - {cost: phase_free, share: 0.4}
    - {cost: l2, share: 0.6}

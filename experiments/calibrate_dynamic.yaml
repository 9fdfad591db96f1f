# Dynamic calibration: fit k_shear, k_rot and the ground-damping ratio zeta to tracked marker
# trajectories by simulating the scene (what the thesis tuned by hand, SI section 4, Table 2).
#   metarobo calibrate dynamic experiments/calibrate_dynamic.yaml --out out/calib_dynamic
# The scene is a 3 x 3 rotating-squares sample clamped at its bottom corners and driven vertically
# at the bottom middle by a 1 mm triangular pulse (10 ms up, 10 ms down), then left to ring down:
# the pulse excites the low modes (stiffness) and the ring-down shows their decay (damping).
# As shipped it runs on synthetic data: the scene with the `truth` values is simulated, rendered
# to DIR/synthetic.avi (0.1 mm/px, 3 mm red discs on the six free blocks, 2-count pixel noise),
# tracked (DIR/tracks.csv) and fitted from `fit.initial`. For a real test, replace `synthetic:`
# with `data: {tracks: path/to/tracks.csv}` (from `metarobo track`), list the marker blocks in
# the order of the markers in tracks.csv, and give the drive you applied.
grid: {n_cols: 3, n_rows: 3}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material: {stiffness: dynamic}
effects: [hinges, {type: ground_damping, zeta: 0.0186}]
clamps: [bottom_left, bottom_right]
drives:
  - block: bottom_middle
    direction_deg: 90
    signal: {type: sampled, times_s: [0.0, 0.01, 0.02, 1.0], positions_mm: [0.0, 1.0, 0.0, 0.0]}
markers: [[0, 1], [1, 1], [2, 1], [0, 2], [1, 2], [2, 2]]   # blocks carrying m0, m1, ... (rows from the bottom)
synthetic:
  t_end_s: 0.08
  fps: 1000
  mm_per_px: 0.1
  marker_size_mm: 3.0
  noise_dn: 2.0
  seed: 0
  cfl: 0.5                                                 # step of the simulation that makes the data
  truth: {k_shear: 3.683, k_rot: 2.640, zeta: 0.0186}       # thesis dynamic values (SI Table 2)
fit:
  parameters: [k_shear, k_rot, zeta]                       # k_stretch stays at the scene's 19.48 N/mm
  initial: {k_shear: 4.42, k_rot: 2.11, zeta: 0.0242}      # +20 %, -20 %, +30 %
  method: gauss_newton                                      # or lbfgs (autograd through the simulator)
  cfl: 0.5                                                  # same step as the data; 1.0 is twice as fast (see docs/hardware.md)
  max_evals: 40

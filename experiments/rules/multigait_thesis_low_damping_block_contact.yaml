# RULES STUDY, block contact: experiments/rules/multigait_thesis_low_damping_weighted.yaml (0.3 x the
# ground damping ratio, the 14 Hz gait weighted 3 x) with block-to-block contact physics. Without it
# that search did not move (29.75 = 3 x 8.81 + 3.33 mm, 71 evaluations): every step towards a better
# 14 Hz path pushed the endeffector block 12 into its neighbour 11 past the 0.05 mm overlap check. Here
# the `block_contact` effect (30 N/mm per corner; docs/config.md 'Block-to-block contact') makes that a
# collision; penetration up to 0.3 mm is the contact's compliance (the overlap check's tolerance).
# Result: docs/surrogate.md ('Thesis size').
grid: {n_cols: 13, n_rows: 9}
design: {type: file, path: ../data/multigait_thesis_low_damping_found.npy}
material: {stiffness: static}          # areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0056}          # 0.3 x the thesis's 1.86 %
  - contact
  - {type: block_contact, stiffness_n_mm: 30.0}   # penalty per corner (N/mm); delta_mm 0.01, reach_mm 5 (defaults)
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 14.0, amplitude_mm: 2.0}
endeffector: lower_right
conditions:
  - {frequency_hz: 14.0, amplitude_mm: 2.0, weight: 3.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: cw, n_points: 51, phase0: 0.0}}
  - {frequency_hz: 18.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: ccw, n_points: 51, phase0: 0.0}}
simulation: {n_periods: 40, solver: verlet, cfl: 1.0, dtype: float64, max_overlap_mm: 0.3}   # score period 40 (lighter damping, slower decay); the limit cycle is checked in result.json's verification
optimizer:
  maxeval: 20                        # replaced by search.simulator_only.maxeval
  ftol_rel: 1.0e-6
  xtol_rel: 1.0e-6
  parametrisation: free_corners
  max_shift_mm: 1.5                  # box around each start design, per corner coordinate
  optimize_frequency: false
  optimize_amplitude: false
  cost: l2                           # thesis Eq. 1, per gait, summed
  constraints:
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0           # neighbouring blocks must not overlap at rest
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
search:
  simulator_only:
    maxeval: 80                      # MMA evaluations in all (the start's stage and the refinement)
    global_search:                   # no families: the design above is the one start
      free_phase: true
      scan_periods: 40
      starts: 1
      start_maxeval: 60              # Eq. 1 (period 40), then the refinement's 20
      stages:
        - {cost: l2, share: 1.0}

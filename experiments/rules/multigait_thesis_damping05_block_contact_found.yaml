# RULES STUDY, continued: experiments/rules/multigait_thesis_damping05_block_contact.yaml (0.5 x the ground
# damping ratio, block contact; CW 6.21 / CCW 2.42 mm, both the right way) continued from its design
# (shipped in experiments/data) with a new 1.5 mm corner box and the 14 Hz gait weighted 2 x.
# Result: docs/surrogate.md ('Thesis size').
grid: {n_cols: 13, n_rows: 9}
design: {type: file, path: ../data/multigait_thesis_damping05_block_contact_found.npy}
material: {stiffness: static}          # areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0093}          # 0.5 x the thesis's 1.86 %
  - contact
  - {type: block_contact, stiffness_n_mm: 30.0}   # penalty per corner (N/mm); delta_mm 0.01, reach_mm 5 (defaults)
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 14.0, amplitude_mm: 2.0}
endeffector: lower_right
conditions:
  - {frequency_hz: 14.0, amplitude_mm: 2.0, weight: 2.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: cw, n_points: 51, phase0: 0.0}}
  - {frequency_hz: 18.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: ccw, n_points: 51, phase0: 0.0}}
simulation: {n_periods: 30, solver: verlet, cfl: 1.0, dtype: float64, max_overlap_mm: 0.3}   # score period 30: the start families' paths move < 1e-6 mm per period by period 40 (scan); the limit cycle is checked in result.json's verification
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
    maxeval: 50                      # MMA evaluations in all (the start's stage and the refinement)
    global_search:                   # no families: the design above is the one start
      free_phase: true
      scan_periods: 30
      starts: 1
      start_maxeval: 40              # Eq. 1 (period 30), then the refinement's 10
      stages:
        - {cost: l2, share: 1.0}

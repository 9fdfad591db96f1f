# Multi-gait at the thesis's size (thesis Outlook, SI sections 7-8; issue 20): ONE 13 x 9 metamaterial
# whose endeffector traces a clockwise ellipse when driven at 14 Hz and a counter-clockwise one at
# 18 Hz, both at A = 2 mm (raised cosine, A = peak-to-peak travel).
# Thesis-faithful rules, as the 13 x 7 path cases (experiments/figure8.yaml): the static hinge set
# (SI Table 1; the thesis's optimisations came before the dynamic tuning, SI section 4, and with it
# this grid's modes sit where the gaits are: 11.9 / 17.2 Hz for 32.5-deg squares, against 35.7 Hz for
# 15 deg and 57.7 Hz with the dynamic set), PLA blocks 5 mm thick (areal density 6.18e-9 Mg/mm^2,
# the default), ground damping ratio 1.86 %, hinge contact; driven vertically at the top-left block,
# top-right and lower-middle blocks clamped, endeffector the lower-right block (the thesis's drive and
# clamps of the path cases; it does not state the multi-gait ones). f and A are fixed (they define
# the gaits); only the corners vary. Targets: ellipses ra x rb = 4 x 2 mm, 51 points; the drive phase
# of each is the search's choice (free_phase).
# Result and timing: docs/surrogate.md ('Thesis size').
grid: {n_cols: 13, n_rows: 9}
design: {type: rotating_squares, angle_deg: 32.5, spacing_mm: 15, hinge_ratio: 0.15}   # the search's families replace these
material: {stiffness: static}          # areal density: the default 6.18e-9 Mg/mm^2 (PLA, 5 mm)
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [top_right, lower_middle]
drives:
  - block: top_left
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 14.0, amplitude_mm: 2.0}
endeffector: lower_right
conditions:
  - {frequency_hz: 14.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: cw, n_points: 51, phase0: 0.0}}
  - {frequency_hz: 18.0, amplitude_mm: 2.0, weight: 1.0, target: {type: ellipse, ra_mm: 4.0, rb_mm: 2.0, direction: ccw, n_points: 51, phase0: 0.0}}
simulation: {n_periods: 30, solver: verlet, cfl: 1.0, dtype: float64}   # score period 30: the start families' paths move < 1e-6 mm per period by period 40 (scan); the limit cycle is checked in result.json's verification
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
    maxeval: 130                     # MMA evaluations in all (starts and refinement); the scan's batched simulations come on top
    global_search:                   # docs/optimization.md 'Global search', over start families only (the drives are fixed)
      families: {angle_deg: [30, 32.5, 35], hinge_ratio: [0.1, 0.15, 0.2], spacing_mm: [13, 15]}
      free_phase: true               # each gait's target phase is chosen by the search
      scan_periods: 40               # each family: both gaits in one batched simulation of 40 periods
      starts: 2                      # MMA from the 2 best families ...
      start_maxeval: 30              # ... 30 evaluations each: phase-free cost (period 20), then Eq. 1 (period 30)
      stages:
        - {cost: phase_free, share: 0.5, n_periods: 20}
        - {cost: l2, share: 0.5}
  surrogate_assisted:                # docs/surrogate.md 'Thesis size: the surrogate'
    checkpoint: ../checkpoints/surrogate_multigait_thesis/surrogate.ckpt
    surrogate_config: surrogate_multigait_thesis.yaml
    families: true                   # candidates over the search's start families, each optimised in its own family's box
    free_phase: true                 # each gait's target phase chosen (surrogate to screen, simulator to verify)
    n_screen: 20000                  # candidates ranked on the surrogate (both gaits each)
    screen_batch: 4096
    n_starts: 4                      # best screened designs (plus the config's start) optimised on the surrogate
    surrogate_maxeval: 40
    trust_mm: 0.1                    # bound on each smooth-mode amplitude (mm) around a start
    smooth_modes: 3
    n_verify: 4                      # surrogate optima verified in one batched simulation
    corrections: 2
    correction_trust_mm: [0.05, 0.1, 0.2]
    refine_maxeval: 130              # simulator-gradient MMA evaluations afterwards: as many as the simulator-only search's

# Surrogate for the thesis-size multi-gait problem (experiments/multigait_thesis.yaml): dataset and
# training settings for 'metarobo surrogate generate|train|eval'. The surrogate maps (design, f, A) to
# the endeffector's last-period trajectory (51 drive-phase samples, mm), what the two gaits' costs use.
# Designs are drawn over the start families the simulator-only search explores (angle x hinge ratio x
# spacing) with corner perturbations inside its 1.5 mm box and under its constraints; every design is
# simulated at both gaits (14 Hz and 18 Hz, A = 2 mm). Choices and measurements: docs/surrogate.md
# ('Thesis size', 'Surrogate at this size').
scene_config: multigait_thesis.yaml
dataset:
  n_samples: 6000                 # (design, gait) pairs: 3000 designs x 2 gaits
  batch_size: 32                  # 16 designs x 2 gaits; one batched simulation per gait
  seed: 0
  drive: conditions               # every design at every condition of the scene config (14 and 18 Hz, 2 mm)
  frequency_hz: [14.0, 18.0]      # feature ranges (they hold both conditions)
  amplitude_mm: [2.0, 2.0]
  angles_deg: [30.0, 32.5, 35.0]  # the search's start families ...
  hinge_ratios: [0.1, 0.15, 0.2]
  spacings_mm: [13.0, 15.0]
  max_perturbation_mm: 0.6        # per design U(0, 0.6) mm RMS corner offset from its family's design
  max_shift_mm: 1.5               # ... inside the optimiser's box (optimizer.max_shift_mm of the scene config)
  smooth_modes: 3
  noise_fraction: 0.3
  n_periods: 10                   # the limit cycle settles fast (modal damping 20-30 %): period 10 is within 4e-6 mm of period 30
  n_points: 51
  dtype: float64                  # float32 is not faster with the native backend here
  cfl: 1.6                        # over the stiffest family's omega_max: 3e-5 mm from a cfl 1.0 run
  constraints:                    # as optimizer.constraints of multigait_thesis.yaml
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_separation_mm: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
training:
  seed: 0
  max_epochs: 60
  batch_size: 64
  lr: 2.0e-3
  weight_decay: 1.0e-4
  val_fraction: 0.1
  test_fraction: 0.15
  channels: 16
  n_conv: 3
  head_channels: 8
  hidden: 256

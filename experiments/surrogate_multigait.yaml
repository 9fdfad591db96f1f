# Surrogate for the multi-gait scene (experiments/multigait.yaml): dataset and training settings for
# 'metarobo surrogate generate|train|eval'. The surrogate maps (design, f, A) to the endeffector's
# last-period trajectory (24 drive-phase samples, mm) after 6 periods from rest, exactly what the
# multi-gait costs use. Ranges are narrow around the search's start design (see docs/surrogate.md).
scene_config: multigait.yaml
dataset:
  n_samples: 2048
  batch_size: 16
  seed: 0
  frequency_hz: [12.0, 20.0]      # both gaits (14, 18 Hz) and the f-A map around them
  frequency_sampling: van_der_corput   # batch k at 12 + 8 vdc(k + 1) Hz: 16, 14, 18, 13, 17, 15, 19, 12.5, ...
  amplitude_mm: [1.5, 2.5]        # raised cosine, peak-to-peak
  angles_deg: [13.0, 14.0, 15.0, 16.0, 17.0]   # rotating-squares base designs
  max_perturbation_mm: 0.6        # per sample U(0, 0.6) mm RMS corner offset
  smooth_modes: 3                 # smooth part: cosine modes p, q < 3 over the grid
  noise_fraction: 0.3             # independent per-corner share
  n_periods: 6
  n_points: 24
  dtype: float32                  # simulation precision (2.5x faster per step; the searches verify in float64)
  constraints:                    # as optimizer.constraints of multigait.yaml
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 0.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.7, 1.5]
training:
  seed: 0
  max_epochs: 60
  batch_size: 64
  lr: 2.0e-3
  weight_decay: 1.0e-4
  val_fraction: 0.1
  test_fraction: 0.15
  channels: 32
  n_conv: 4
  head_channels: 16
  hidden: 256

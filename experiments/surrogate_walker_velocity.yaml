# Surrogate of the floor walker's velocity design (experiments/walker_velocity.yaml; issue 20): the
# mean forward velocity (mm/s, last 4 of 12 periods) and the overlap penetration (mm, what
# optimizer.overlap_penalty weights) of (corners within the search's 1 mm box around the start
# design, f in the search's [10, 30] Hz), A = 2 mm as the search keeps it. Each batch is one
# frequency, so a sample has a single run's output times and step. 'metarobo surrogate generate|train|eval'
# as for the multi-gait surrogate; 'metarobo optimize-velocity experiments/walker_velocity.yaml
# --surrogate experiments/surrogate_walker_velocity.yaml' runs the surrogate-assisted search
# (docs/surrogate.md 'Walker velocity').
scene_config: walker_velocity.yaml
dataset:
  quantity: walker_velocity
  n_samples: 2048
  batch_size: 32
  seed: 0
  frequency_hz: [10.0, 30.0]      # optimizer.bounds.frequency_hz
  frequency_sampling: van_der_corput
  amplitude_mm: [2.0, 2.0]        # the strut's amplitude (optimize_amplitude: false)
  max_perturbation_mm: 0.5        # per sample U(0, 0.5) mm RMS corner offset (the velocity optimum moved 0.06 mm RMS, 0.23 mm at most) ...
  max_shift_mm: 1.0               # ... redrawn until every corner coordinate is within optimizer.max_shift_mm
  smooth_modes: 3
  noise_fraction: 0.3
  n_periods: 12                   # simulation.n_periods of walker_velocity.yaml
  n_points: 24                    # target.n_points (samples per period)
  dtype: float64                  # simulation.dtype
  constraints:                    # optimizer.constraints of walker_velocity.yaml (min_separation_mm 0 by default)
    min_corner_angle_deg: 30.0
    min_gap_angle_deg: 2.0
    min_edge_mm: 3.0
    hinge_length_ratio: [0.5, 2.0]
training:
  seed: 0
  max_epochs: 150
  batch_size: 64
  lr: 2.0e-3
  weight_decay: 1.0e-4
  val_fraction: 0.1
  test_fraction: 0.15
  channels: 32
  n_conv: 4
  head_channels: 16
  hidden: 256
search:                           # metarobo optimize-velocity walker_velocity.yaml --surrogate this file
  checkpoint: ../checkpoints/surrogate_walker_velocity/surrogate.ckpt
  n_screen: 4096                  # candidates drawn like the training designs, each at a uniform f in [10, 30] Hz
  n_starts: 4                     # surrogate MMA starts from the best of them (and the config's start)
  surrogate_maxeval: 60
  trust_mm: 0.3                   # bound on each smooth-mode amplitude (mm)
  smooth_modes: 3
  n_verify: 5                     # surrogate optima simulated in one batch
  refine_maxeval: 60              # simulator MMA evaluations from the best verified design
  seed: 1

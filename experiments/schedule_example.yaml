# Example replay schedule: two triangle-wave segments, feasible for the XLA-5-55-1250 with 20 g moving.
#   metarobo replay experiments/schedule_example.yaml --dry-run --log runs/example.mcap
# Segment 1 needs 4*A*f = 112 mm/s and 62.7 m/s^2 at the turns; segment 2 96 mm/s and 61.4 m/s^2
# (limits: 400 mm/s, min(840 m/s^2, 5 N / 20 g) = 250 m/s^2).
moving_mass_g: 20
segments:
  - {frequency_hz: 14, amplitude_mm: 2.0, duration_s: 1.0, waveform: triangle}
  - {frequency_hz: 16, amplitude_mm: 1.5, duration_s: 1.0, waveform: triangle}

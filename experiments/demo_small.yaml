# Small demo: 7 x 4 rotating squares, driven vertically at the bottom-middle block, thesis dynamic stiffness.
grid: {n_cols: 7, n_rows: 4}
design: {type: rotating_squares, angle_deg: 15}
material: {stiffness: dynamic}
effects: [hinges, ground_damping, contact]
clamps: [bottom_left, bottom_right]
drives:
  - block: bottom_middle
    direction_deg: 90
    signal: {type: raised_cosine, frequency_hz: 20.0, amplitude_mm: 3.0}
endeffector: top_right
simulation: {n_periods: 4, n_out: 200}

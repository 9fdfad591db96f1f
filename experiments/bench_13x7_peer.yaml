# The speed-benchmark scene with the JAX peer's (DifFlexMM's) boundary conditions: experiments/bench_13x7.yaml with
# the driven block's rotation held at zero (bench_13x7.yaml leaves it free). docs/performance.md says which
# figure uses which scene.
grid: {n_cols: 13, n_rows: 7}
design: {type: rotating_squares, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
material:
  stiffness: {k_stretch: 120.0, k_shear: 1.19, k_rot: 1.5}   # N/mm, N/mm, N*mm/rad
  areal_density: 6.18e-9                                      # Mg/mm^2
effects:
  - hinges
  - {type: ground_damping, zeta: 0.0186}
  - contact
clamps: [bottom_left, bottom_right]
drives:
  - block: bottom_middle
    direction_deg: 90
    rotation_fixed: true           # the JAX peer's boundary condition: the driven block does not rotate
    signal: {type: raised_cosine, frequency_hz: 30.0, amplitude_mm: 3.75}
endeffector: top_right
# cfl 1.9 (Verlet is stable below 2): endeffector error 3.3e-4 mm vs a dopri8 reference at
# rtol 1e-11, energy balance 4e-5; the default cfl (1.0) keeps more margin for hard contact cases
simulation: {n_periods: 5, n_out: 250, solver: verlet, cfl: 1.9, dtype: float64}

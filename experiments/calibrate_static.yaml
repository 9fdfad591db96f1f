# Static calibration of the hinge stiffnesses (thesis SI section 4): a 4 x 4 PLA/TPU specimen,
# bottom row gripped fixed, top row moved by d along a direction with its rotation held
# (Instron 5900, 50 N load cell), in tension (90 deg), compression (-90 deg) and shear (0 deg).
#   metarobo calibrate static experiments/calibrate_static.yaml --out out/calib_static
# data: synthetic stand-in for the Instron curves (they are not in the repository): forces from the
# thesis's static stiffness (19.48 N/mm, 1.417 N/mm, 0.1760 N mm/rad) plus 0.03 N Gaussian noise;
# see the header of the CSV for how it was made. Replace it with measured test,displacement_mm,force_N.
specimen: {n_cols: 4, n_rows: 4, angle_deg: 15, spacing_mm: 15, hinge_ratio: 0.15}
tests: {tension: 90, compression: -90, shear: 0}
data: data/static_4x4_synthetic.csv
fit: [k_stretch, k_shear, k_rot]
initial: {k_stretch: 15.0, k_shear: 2.0, k_rot: 0.5}
truth: {k_stretch: 19.48, k_shear: 1.417, k_rot: 0.1760}   # known for the synthetic data: reported as errors

pipeline:
  submaps:
    downsample: grid_mean
    presample_points: 100000000
    mean_noise_m: 0.0

pipeline:
  submaps:
    downsample: grid_mean
    mean_noise_m: 0.15

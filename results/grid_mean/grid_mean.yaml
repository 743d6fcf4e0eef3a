pipeline:
  submaps:
    downsample: grid_mean
    presample_points: 100000000

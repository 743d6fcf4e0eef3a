pipeline:
  submaps:
    downsample: grid_mean

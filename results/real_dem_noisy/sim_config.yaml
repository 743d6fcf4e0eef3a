mbes:
  range_noise_m: 0.1
  range_noise_frac: 0.002

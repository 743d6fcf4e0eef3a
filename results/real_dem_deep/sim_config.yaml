terrain:
  mean_depth_m: 500.0
  dem_rms_m: 1.5
dr:
  heading_bias_deg: 1.0
  heading_rw_deg_per_sqrt_h: 1.5
  velocity_scale_error: 0.01
  velocity_bias_mps:
  - 0.0075
  - -0.005

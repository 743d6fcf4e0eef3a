dr:
  heading_bias_deg: 0.06
  heading_rw_deg_per_sqrt_h: 0.1
  velocity_scale_error: 0.0008
  velocity_bias_mps:
  - 0.0004
  - -0.0002

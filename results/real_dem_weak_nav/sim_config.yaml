dr:
  heading_bias_deg: 2.0
  heading_rw_deg_per_sqrt_h: 3.0
  velocity_scale_error: 0.02
  velocity_bias_mps:
  - 0.015
  - -0.01

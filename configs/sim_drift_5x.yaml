# weak_nav's DR: 5x the demo's drift (sim/presets.py _scaled_drift(_DEMO.dr, 5.0))
dr:
  heading_bias_deg: 2.0
  heading_rw_deg_per_sqrt_h: 3.0
  velocity_scale_error: 0.02
  velocity_bias_mps: [0.015, -0.01]

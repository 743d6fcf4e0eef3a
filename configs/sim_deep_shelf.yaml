# The glacial preset's seabed depth, relief amplitude and DR on top of another preset (e.g. real_dem: real relief
# at 1.5 m RMS, 500 m down, 2.5x the demo's DR drift; the survey keeps its altitude):
#   python -m bathy_lc_ros.evaluation.families --presets real_dem --sim-config configs/sim_deep_shelf.yaml ...
terrain:
  mean_depth_m: 500.0
  dem_rms_m: 1.5
dr:
  heading_bias_deg: 1.0
  heading_rw_deg_per_sqrt_h: 1.5
  velocity_scale_error: 0.01
  velocity_bias_mps: [0.0075, -0.005]

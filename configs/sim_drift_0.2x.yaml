# A navigation-grade INS/DVL: 0.2x the demo's DR drift (sim/presets.py _scaled_drift(_DEMO.dr, 0.2)), far better
# than the detector's default drift model (1 % of distance) assumes: a mis-specified drift model, the other way round
# from weak_nav. On periodic seabed such a DR error is smaller than the crest spacing, the model's gate is not.
#   python -m bathy_lc_ros.evaluation.families --presets sandwaves --sim-config configs/sim_drift_0.2x.yaml ...
dr:
  heading_bias_deg: 0.06
  heading_rw_deg_per_sqrt_h: 0.1
  velocity_scale_error: 0.0008
  velocity_bias_mps: [0.0004, -0.0002]

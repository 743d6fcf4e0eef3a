# noisy_mbes's sonar on top of another preset (e.g. real_dem): twice the demo's MBES range noise (0.10 m + 0.2 % of
# range, times the incidence gain), an older or poorly calibrated multibeam:
#   python -m bathy_lc_ros.evaluation.families --presets real_dem --sim-config configs/sim_noisy_mbes.yaml ...
mbes:
  range_noise_m: 0.1
  range_noise_frac: 0.002

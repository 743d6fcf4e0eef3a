missions:
- demo:1101:fractal,lineations
- demo:1102:ploughmarks,ridges
- demo:1103:boulders,fractal
- demo:1104:lineations,ploughmarks
- demo:1105:ridges,boulders,fractal
- demo:1106:fractal
- demo:1107:lineations,boulders
- demo:1108:ploughmarks,fractal,ridges
- demo:1109:fractal,ploughmarks
- demo:1110:ridges,lineations
- demo:1111:boulders,ploughmarks,lineations
- demo:1112:fractal,ridges,boulders,lineations
heldout_missions:
- sandwaves:1201:sandwaves,fractal:0.1
- sandwaves:1202:sandwaves,fractal:0.1
- flat:1203:plain,fractal:0.05
- flat:1204:plain,fractal:0.05
- low_relief:1205
- low_relief:1206
randomize:
  enabled: true
  depth_m:
  - 40.0
  - 3000.0
  altitude_m:
  - 30.0
  - 100.0
  num_beams:
  - 128
  - 512
  swath_deg:
  - 90.0
  - 150.0
  range_noise_m:
  - 0.02
  - 0.2
  range_noise_frac:
  - 0.0005
  - 0.003
  dropout_prob:
  - 0.0
  - 0.1
  outlier_prob:
  - 0.0
  - 0.03
  roll_amplitude_deg:
  - 0.3
  - 4.0
  regional_slope_deg:
  - 0.0
  - 3.0
  amplitude_scale:
  - 0.4
  - 2.5
  random_directions: true
learning:
  model:
    num_points: 8192
    depth_period_m: 50.0
    norm: batch
    sa1_ratio: 0.2
    sa1_radius_m: 10.0
    sa1_mlp:
    - 32
    - 32
    sa2_ratio: 0.25
    sa2_radius_m: 25.0
    sa2_mlp:
    - 32
    - 64
    global_mlp:
    - 64
    - 64
    fp3_k: 1
    fp3_mlp:
    - 64
    - 64
    fp2_k: 3
    fp2_mlp:
    - 32
    - 32
    fp1_k: 3
    fp1_mlp:
    - 32
    - 32
    - 32
    head_mlp:
    - 32
    - 32
    - 32
    head_dropout: 0.5
    nsample: 64
    psi_mlp:
    - 16
    - 8
    chi_radius_m: 15.0
    chi_nsample: 128
    chi_mlp:
    - 32
    - 32
    keypoint_central_ratio: 0.73
    num_keypoints: 512
  train:
    lr: 0.001
    lr_decay: 0.95
    weight_decay: 0.0
    grad_clip_norm: 10.0
    batch_size: 4
    epochs: 40
    max_steps_per_epoch: 0
    max_val_pairs: 64
    triplets_per_pair: 64
    margin: 1.0
    weight_uniform_mix: 0.1
    negatives_per_anchor: 5
    negative_far_fraction: 0.85
    positive_radius_m: 1.0
    match_radius_m: 2.0
    augment: true
    aug_yaw_deg: 3.0
    aug_dz_m: 0.2
    aug_sigma_m: 0.05
    seed: 0
    num_workers: 0
    num_threads: 1
    device: cpu
    init_weights: ''
  data:
    cloud_radius_m: 100.0
    points_per_cloud: 8192
    presample_points: 16384
    min_raw_points: 8192
    downsample: fps
    num_clouds_train: 90
    num_clouds_val: 30
    max_pairs_train: 60
    max_pairs_val: 16
    negative_pairs_per_positive: 0.0
    iou_min: 0.4
    iou_max: 0.8
    iou_cell_m: 2.0
    centre_jitter_m: 30.0
    val_fraction: 0.2
    split_axis: x
    seed: 0

# Training run of the shipped default weights (bathy_lc_ros/data/default_weights.safetensors).
# bathy-lc train --config configs/train_default.yaml --output runs/train_default
# Sized for a 2-core CPU: ~500 training pairs from 5 simulated missions of different terrain.
missions:
  - demo:1001:fractal,lineations
  - demo:1002:ploughmarks,ridges
  - demo:1003:boulders,fractal,ridges
  - demo:1004:lineations,ploughmarks,boulders
  - demo:1005:fractal,ridges,plain
learning:
  data:
    num_clouds_train: 120
    num_clouds_val: 30
    max_pairs_train: 100
    max_pairs_val: 16
  train:
    epochs: 8
    batch_size: 4
    max_val_pairs: 80

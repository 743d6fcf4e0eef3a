# Domain-randomised training from scratch, with whole terrain families held out (resumable: rerun the same
# command and it continues from runs/domain_rand_scratch/checkpoint).
# bathy-lc train --config configs/train_domain_rand_scratch.yaml --output runs/domain_rand_scratch
# As configs/train_domain_rand.yaml (fine-tuning the shipped weights did not improve the held-out families:
# bathy_lc_ros/data/TRAINING.md), but from a random initialisation, with more missions and epochs.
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
  depth_m: [40.0, 3000.0]
learning:
  data:
    num_clouds_train: 90
    num_clouds_val: 30
    max_pairs_train: 60
    max_pairs_val: 16
  train:
    lr: 0.001
    epochs: 40
    batch_size: 4
    max_val_pairs: 64

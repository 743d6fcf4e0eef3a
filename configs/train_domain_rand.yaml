# Domain-randomised fine-tuning of the shipped weights, with whole terrain families held out.
# bathy-lc train --config configs/train_domain_rand.yaml --output runs/domain_rand
# Every mission draws its own depth (40-3000 m), altitude, beam count, swath, noise, roll, slope, directions
# and relief amplitudes (bathy_lc_ros/sim/randomize.py). Sand waves and the flat plain are never trained on:
# their validation pairs are evaluated every epoch (history.json "heldout"); the best epoch is chosen on
# the training missions' own validation strips only.
missions:
  - demo:1101:fractal,lineations
  - demo:1102:ploughmarks,ridges
  - demo:1103:boulders,fractal
  - demo:1104:lineations,ploughmarks
  - demo:1105:ridges,boulders,fractal
  - demo:1106:fractal
  - demo:1107:lineations,boulders
  - demo:1108:ploughmarks,fractal,ridges
heldout_missions:
  - sandwaves:1201:sandwaves,fractal:0.1
  - sandwaves:1202:sandwaves,fractal:0.1
  - flat:1203:plain,fractal:0.05
  - flat:1204:plain,fractal:0.05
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
    init_weights: default
    lr: 0.0005
    epochs: 6
    batch_size: 4
    max_val_pairs: 64

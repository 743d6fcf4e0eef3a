"""Learned loop-closure front-end (Tan, Torroba, Xie, Folkesson, ICRA 2023), pure PyTorch.

Modules:
  ops / ops_naive  FPS, ball query, gather/group, k-NN interpolation (fast) and their loop twins (tests)
  model            BathyNet = φ (PointNet++ seg.) + ψ (keypoint weights) + χ (15 m patch descriptors)
  weights          safetensors + JSON sidecar save/load (no pickle), clear errors
  embed            SubmapEmbedder: Submap → SubmapFeatures (keypoints, weights, descriptors)
  triplets, losses triplet sampling per positive pair, weighted triplet loss
  dataset          cloud pairs from a georeferenced survey (+ npz cache), PairDataset, synthetic_survey
  train            train(cfg, pairs_train, pairs_val, output_dir, device, resume); CLI; DDP under torchrun
Configs: bathy_lc_ros.config.learning (ModelConfig, TrainConfig, DatasetConfig, LearningConfig).
"""

"""Config sections of the learned front-end (Tan et al. 2023): network, training, dataset generation.

MLP widths list the output channels of each layer; the input width is derived (shown in the help text as
the paper writes it, e.g. SA1 [1+3, 32, 32]). Defaults follow shared/reference/paper-parameters.md (beside the repository).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .base import ConfigError, param


@dataclass(frozen=True)
class ModelConfig:
    num_points: int = param(8192, help="points per cloud fed to the network (N)", min=16)
    depth_period_m: float = param(50.0, help="depth encoding sin(pi / period * d), d = absolute depth", min=1e-3)
    norm: str = param("batch", help="normalisation in the shared MLPs (PyG MLP default: batch)",
                      choices=("batch", "none"))
    sa1_ratio: float = param(0.2, help="SA1 FPS ratio", min=1e-3, max=1.0)
    sa1_radius_m: float = param(10.0, help="SA1 ball radius", min=1e-3)
    sa1_mlp: tuple[int, ...] = param(factory=lambda: (32, 32), help="SA1 MLP [1+3, 32, 32]", min=1)
    sa2_ratio: float = param(0.25, help="SA2 FPS ratio", min=1e-3, max=1.0)
    sa2_radius_m: float = param(25.0, help="SA2 ball radius", min=1e-3)
    sa2_mlp: tuple[int, ...] = param(factory=lambda: (32, 64), help="SA2 MLP [32+3, 32, 64]", min=1)
    global_mlp: tuple[int, ...] = param(factory=lambda: (64, 64), help="global SA MLP [64+3, 64, 64] + max-pool", min=1)
    fp3_k: int = param(1, help="FP3 interpolation neighbours", min=1)
    fp3_mlp: tuple[int, ...] = param(factory=lambda: (64, 64), help="FP3 MLP [64+64, 64, 64]", min=1)
    fp2_k: int = param(3, help="FP2 interpolation neighbours", min=1)
    fp2_mlp: tuple[int, ...] = param(factory=lambda: (32, 32), help="FP2 MLP [64+32, 32, 32]", min=1)
    fp1_k: int = param(3, help="FP1 interpolation neighbours", min=1)
    fp1_mlp: tuple[int, ...] = param(factory=lambda: (32, 32, 32), help="FP1 MLP [32+1, 32, 32, 32]", min=1)
    head_mlp: tuple[int, ...] = param(factory=lambda: (32, 32, 32), help="head MLP [32, 32, 32, 32]; last = Z",
                                      min=1)
    head_dropout: float = param(0.5, help="dropout in the head MLP (no normalisation there)", min=0.0, max=0.99)
    nsample: int = param(64, help="SA ball-query max neighbours", min=1)
    psi_mlp: tuple[int, ...] = param(factory=lambda: (16, 8), help="psi MLP [Z, 16, 8] + Linear(8, 1) + Softplus",
                                     min=1)
    chi_radius_m: float = param(15.0, help="chi (descriptor) patch radius", min=1e-3)
    chi_nsample: int = param(128, help="chi ball-query max neighbours", min=1)
    chi_mlp: tuple[int, ...] = param(factory=lambda: (32, 32), help="chi MLP [Z+3, 32, 32]; last = W", min=1)
    keypoint_central_ratio: float = param(0.73, help="keypoint candidates: this fraction of points nearest the "
                                                     "centre in xy (avoids the boundary)", min=0.01, max=1.0)
    num_keypoints: int = param(512, help="keypoint candidates after FPS over the central points", min=1)

    @property
    def feature_dim(self) -> int:  # Z
        return self.head_mlp[-1]

    @property
    def descriptor_dim(self) -> int:  # W
        return self.chi_mlp[-1]

    def num_sa1(self, n: int | None = None) -> int:
        return max(1, math.ceil((n or self.num_points) * self.sa1_ratio))

    def num_candidates_central(self, n: int | None = None) -> int:
        return max(1, int((n or self.num_points) * self.keypoint_central_ratio))

    def check(self) -> None:
        for name in ("sa1_mlp", "sa2_mlp", "global_mlp", "fp3_mlp", "fp2_mlp", "fp1_mlp", "head_mlp", "psi_mlp",
                     "chi_mlp"):
            if len(getattr(self, name)) < 1:
                raise ConfigError(f"{name}: needs at least one layer")
        if self.num_keypoints > self.num_candidates_central():
            raise ConfigError(f"num_keypoints: {self.num_keypoints} exceeds the {self.num_candidates_central()} "
                              "central candidates")


@dataclass(frozen=True)
class TrainConfig:
    lr: float = param(1e-3, help="Adam learning rate. Paper: 1e-5 (20 epochs x 5752 pairs on a GPU); with a CPU "
                                 "budget of a few hundred steps 1e-5 barely moves the weights, 1e-3 (Adam/PointNet++ "
                                 "default) trains with batch norm", min=1e-8, max=1.0)
    lr_decay: float = param(0.95, help="ExponentialLR gamma per epoch (paper: 5 %/epoch decay)", min=0.0, max=1.0)
    weight_decay: float = param(0.0, help="Adam weight decay", min=0.0)
    grad_clip_norm: float = param(10.0, help="clip the gradient norm (0 = off)", min=0.0)
    batch_size: int = param(4, help="pairs per step (paper: 16); triplet weights are normalised over it", min=1)
    epochs: int = param(20, help="epochs", min=1)
    max_steps_per_epoch: int = param(0, help="cap on steps per epoch (0 = all pairs)", min=0)
    max_val_pairs: int = param(64, help="validation pairs evaluated per epoch (0 = all)", min=0)
    triplets_per_pair: int = param(64, help="anchors M per pair. Paper text: M = 5; its code used every valid "
                                            "anchor among the 512 candidates. chi is cheap, phi dominates: more "
                                            "anchors per phi pass = more signal per CPU second", min=1)
    margin: float = param(1.0, help="triplet margin gamma", min=0.0)
    weight_uniform_mix: float = param(0.1, help="w' = (1-l) w/sum(w) + l/T: floor on each triplet's share so psi "
                                                "cannot starve most anchors (0 = paper)", min=0.0, max=1.0)
    negatives_per_anchor: int = param(5, help="negatives per anchor", min=1)
    negative_far_fraction: float = param(0.85, help="negatives drawn from this fraction of target points "
                                                    "farthest from the anchor", min=0.01, max=1.0)
    positive_radius_m: float = param(1.0, help="positive = nearest target point within this 3-D distance", min=0.0)
    match_radius_m: float = param(2.0, help="validation: a descriptor match is correct within this distance",
                                  min=0.0)
    augment: bool = param(True, help="augment training clouds (yaw, depth offset, per-point noise)")
    aug_yaw_deg: float = param(3.0, help="yaw ~ U(-a, a) about the cloud centroid", min=0.0)
    aug_dz_m: float = param(0.2, help="depth offset ~ U(-a, a), applied to the absolute depth", min=0.0)
    aug_sigma_m: float = param(0.05, help="per-point Gaussian noise sigma", min=0.0)
    seed: int = param(0, help="seed of every RNG in training", min=0)
    num_workers: int = param(0, help="DataLoader workers", min=0)
    num_threads: int = param(1, help="torch CPU threads (1: on a shared 2-core machine 2 threads ran 10x slower)", min=1)
    device: str = param("cpu", help="cpu | cuda | auto (cuda when available)", choices=("cpu", "cuda", "auto"))
    init_weights: str = param("", help="start from these weights (fine-tuning; 'default' = the shipped ones) "
                              "instead of a random initialisation; ignored when resuming from a checkpoint")


@dataclass(frozen=True)
class DatasetConfig:
    cloud_radius_m: float = param(100.0, help="cylinder radius of a cloud in xy", min=1.0)
    points_per_cloud: int = param(8192, help="points after downsampling (N)", min=16)
    presample_points: int = param(16384, help="random subsample before FPS (paper code: 30000)", min=16)
    min_raw_points: int = param(8192, help="skip crops with fewer raw points (paper code warned below 10000)",
                                min=1)
    downsample: str = param("fps", help="random presample then FPS, or random only", choices=("fps", "random"))
    num_clouds_train: int = param(1500, help="clouds cropped from the training area (paper: 1500)", min=1)
    num_clouds_val: int = param(400, help="clouds cropped from the validation area (paper: 400)", min=1)
    max_pairs_train: int = param(6000, help="cap on positive training pairs (paper: 5752)", min=1)
    max_pairs_val: int = param(1600, help="cap on positive validation pairs (paper: 1614)", min=1)
    negative_pairs_per_positive: float = param(0.0, help="no-overlap pairs per positive (evaluation only)",
                                               min=0.0)
    iou_min: float = param(0.4, help="positive pair: IoU of the xy discs-with-data >= this", min=0.0, max=1.0)
    iou_max: float = param(0.8, help="positive pair: IoU <= this", min=0.0, max=1.0)
    iou_cell_m: float = param(2.0, help="grid cell of the xy occupancy used for IoU", min=0.1)
    centre_jitter_m: float = param(30.0, help="cloud centres = random track position + U(disc of this radius)",
                                   min=0.0)
    val_fraction: float = param(0.2, help="fraction of the track's x extent (high-x end) used for validation",
                                min=0.01, max=0.99)
    split_axis: str = param("x", help="axis along which train/validation strips are cut", choices=("x", "y"))
    seed: int = param(0, help="seed of pair generation", min=0)

    def check(self) -> None:
        if self.iou_min > self.iou_max:
            raise ConfigError(f"iou_min: {self.iou_min} > iou_max {self.iou_max}")


@dataclass(frozen=True)
class LearningConfig:
    """Everything a training run used (written next to its results)."""

    model: ModelConfig = param(factory=ModelConfig, help="network")
    train: TrainConfig = param(factory=TrainConfig, help="training")
    data: DatasetConfig = param(factory=DatasetConfig, help="dataset generation")

    def check(self) -> None:
        if self.data.points_per_cloud != self.model.num_points:
            raise ConfigError(f"data.points_per_cloud ({self.data.points_per_cloud}) != model.num_points "
                              f"({self.model.num_points})")

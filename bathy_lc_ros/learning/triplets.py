"""Triplet sampling for one positive pair (paper Sec. IV-B, authors' code ``Matcher.forward``).

Anchors: the keypoint candidates of the source (central 73 % + FPS 512) that lie in the xy overlap (distance to
both cylinder centres < R − r_patch) and have a target point within ``positive_radius_m`` (3-D, true positions);
M of them at random. Positive: that nearest target point. Negatives: ``negatives_per_anchor`` target points
drawn without replacement among the ``negative_far_fraction`` farthest from the anchor and at least
2·r_patch away (so the patches do not overlap).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..config.learning import ModelConfig, TrainConfig
from . import ops
from .model import select_candidates


class Triplets(NamedTuple):
    anchor: np.ndarray  # (M,) int64 index into source points
    positive: np.ndarray  # (M,) int64 index into target points
    negative: np.ndarray  # (M, G) int64 index into target points
    valid: np.ndarray  # (M,) bool; invalid rows are padding (index 0)


def sample_triplets(src_xyz: np.ndarray, tgt_xyz: np.ndarray, src_centre: np.ndarray, tgt_centre: np.ndarray,
                    cloud_radius_m: float, model_cfg: ModelConfig, train_cfg: TrainConfig,
                    rng: np.random.Generator) -> Triplets:
    """src_xyz, tgt_xyz (N, 3) true positions in one common frame; centres (2,) cylinder centres in that frame."""
    src_xyz = np.asarray(src_xyz, dtype=np.float32)
    tgt_xyz = np.asarray(tgt_xyz, dtype=np.float32)
    if src_xyz.ndim != 2 or src_xyz.shape[1] != 3 or tgt_xyz.ndim != 2 or tgt_xyz.shape[1] != 3:
        raise ValueError(f"src_xyz/tgt_xyz must be (N, 3), got {src_xyz.shape} / {tgt_xyz.shape}")
    M, G = train_cfg.triplets_per_pair, train_cfg.negatives_per_anchor
    Nt = len(tgt_xyz)
    src_t = torch.from_numpy(src_xyz)[None]
    cand = select_candidates(src_t, torch.as_tensor(src_centre, dtype=torch.float32)[None], model_cfg)[0].numpy()
    lim = cloud_radius_m - model_cfg.chi_radius_m
    pa = src_xyz[cand]
    inside = (np.linalg.norm(pa[:, :2] - src_centre, axis=1) < lim) & \
             (np.linalg.norm(pa[:, :2] - tgt_centre, axis=1) < lim)
    cand, pa = cand[inside], pa[inside]
    out = Triplets(np.zeros(M, np.int64), np.zeros(M, np.int64), np.zeros((M, G), np.int64), np.zeros(M, bool))
    if len(cand) == 0:
        return out
    d2 = ops.sq_dist(torch.from_numpy(pa)[None], torch.from_numpy(tgt_xyz)[None])[0].numpy()  # (C, Nt)
    pos = d2.argmin(1)
    ok = d2[np.arange(len(cand)), pos] < train_cfg.positive_radius_m ** 2
    cand, pos, d2 = cand[ok], pos[ok], d2[ok]
    if len(cand) == 0:
        return out
    pick = rng.choice(len(cand), size=min(M, len(cand)), replace=False)
    cand, pos, d2 = cand[pick], pos[pick], d2[pick]
    # negatives: eligible = among the far fraction and >= 2 r_patch away; random priorities → top G
    n_far = max(G, int(Nt * train_cfg.negative_far_fraction))
    thr = np.partition(d2, Nt - n_far, axis=1)[:, Nt - n_far:Nt - n_far + 1]  # (m, 1) n_far-th largest
    eligible = (d2 >= thr) & (d2 >= (2 * model_cfg.chi_radius_m) ** 2)
    keep = eligible.sum(1) >= G
    pri = np.where(eligible, rng.random(d2.shape), -1.0)
    neg = np.argpartition(-pri, G - 1, axis=1)[:, :G]
    m = int(keep.sum())
    out.anchor[:m], out.positive[:m], out.negative[:m] = cand[keep], pos[keep], neg[keep]
    out.valid[:m] = True
    return out

"""SubmapEmbedder: Submap → SubmapFeatures (keypoints, weights, descriptors), computed once per submap.

Network frame: points are rotated into odom-aligned axes (the network saw ENU-aligned clouds in training) and
centred on their centroid; the depth feature uses the absolute depth d = −z_odom. Keypoint candidates are the
``keypoint_central_ratio`` points nearest the submap-frame origin in xy (the crop centre), then FPS.
Clouds with N != model_cfg.num_points are resampled: N > n → FPS to n; N < n → all points plus random
duplicates (duplicates do not change max-pooled features). Points are first shuffled with a fixed seed so the
ball query's "first K by index" picks a spatially random subset, not the earliest pings.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..config.learning import ModelConfig
from ..types import Submap, SubmapFeatures
from . import ops
from .model import BathyNet, fuse_batchnorm, make_input, select_candidates
from .weights import DEFAULT_WEIGHTS, load_model

MIN_POINTS = 64


class SubmapEmbedder:
    def __init__(self, weights_path: str | Path | None = None, model: BathyNet | None = None,
                 model_cfg: ModelConfig | None = None, device: str = "cpu", num_threads: int | None = None,
                 seed: int = 0):
        """Either ``model`` (in memory) or ``weights_path`` (None → the packaged default weights)."""
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))
        self.device = torch.device(device)
        if model is None:
            model, self.metadata = load_model(weights_path or DEFAULT_WEIGHTS, model_cfg, self.device)
        else:
            self.metadata = {}
        self.model = fuse_batchnorm(model.to(self.device).eval())  # inference only: BN folded into Linear
        self.cfg = self.model.cfg
        self.seed = seed

    def _prepare(self, pts: np.ndarray) -> np.ndarray:
        """Seeded shuffle + resample to cfg.num_points → indices into pts."""
        n, N = self.cfg.num_points, len(pts)
        rng = np.random.default_rng(self.seed)
        perm = rng.permutation(N)
        if N == n:
            return perm
        if N > n:
            x = torch.from_numpy(np.ascontiguousarray(pts[perm], dtype=np.float32))[None]
            return perm[ops.farthest_point_sample(x, n, start_idx=0)[0].numpy()]
        return np.concatenate([perm, rng.choice(N, n - N, replace=True)])

    @torch.no_grad()
    def __call__(self, submap: Submap) -> SubmapFeatures:
        pts = np.asarray(submap.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"submap {submap.id}: points must be (N, 3), got {pts.shape}")
        if len(pts) < MIN_POINTS:
            raise ValueError(f"submap {submap.id}: {len(pts)} points, need at least {MIN_POINTS}")
        if not np.isfinite(pts).all():
            raise ValueError(f"submap {submap.id}: points contain NaN/inf")
        T = np.asarray(submap.T_odom_submap, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"submap {submap.id}: T_odom_submap must be 4x4, got {T.shape}")
        sel = self._prepare(pts)
        p = pts[sel]
        rot = (p - p.mean(0)) @ T[:3, :3].T  # odom-aligned, centred
        depth = -(p @ T[2, :3] + T[2, 3])  # d = −z_odom
        centre = (-p.mean(0)) @ T[:3, :3].T  # submap origin in the network frame
        xyz = torch.from_numpy(rot.astype(np.float32))[None].to(self.device)
        inp = make_input(xyz, torch.from_numpy(depth.astype(np.float32))[None].to(self.device),
                         self.cfg.depth_period_m)
        cand = select_candidates(xyz, torch.from_numpy(centre[:2].astype(np.float32))[None].to(self.device),
                                 self.cfg)
        out = self.model.embed_at(inp, cand)
        k = cand[0].cpu().numpy()
        return SubmapFeatures(keypoints=p[k].astype(np.float32),
                              weights=out.weights[0].cpu().numpy().astype(np.float32),
                              descriptors=out.descriptors[0].cpu().numpy().astype(np.float32))

"""The network of Tan et al. 2023: phi (PointNet++ segmentation), psi (keypoint weights), chi (descriptors).

Input (B, N, 4): xyz relative to the cloud centroid (metres, ENU-aligned axes) ⊕ sin(pi/50 · absolute depth).
Layer sizes from :class:`ModelConfig`; the structure mirrors the authors' PyG code (PointNetConv = shared MLP
on [x_j ⊕ (p_j − p_i)] + max; PyG ``MLP``: Linear→Norm→ReLU per hidden layer, plain last layer).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config.learning import ModelConfig
from . import ops


class ModelOutput(NamedTuple):
    features: Tensor  # (B, N, Z) zeta
    weights: Tensor  # (B, N) keypoint saliency w >= 0
    descriptors: Tensor  # (B, N, W) xi, L2-normalised


class MLP(nn.Module):
    """Shared MLP over the last dim: [Linear → (BatchNorm) → ReLU → (Dropout)] per hidden layer; plain last."""

    def __init__(self, widths: list[int], norm: str = "batch", dropout: float = 0.0):
        super().__init__()
        layers: list[nn.Module] = []
        for i in range(len(widths) - 1):
            layers.append(nn.Linear(widths[i], widths[i + 1]))
            if i < len(widths) - 2:
                if norm == "batch":
                    layers.append(nn.BatchNorm1d(widths[i + 1]))
                layers.append(nn.ReLU())
                if dropout > 0:
                    layers.append(nn.Dropout(dropout))
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        shape = x.shape
        return self.net(x.reshape(-1, shape[-1])).reshape(*shape[:-1], -1)


class SetAbstraction(nn.Module):
    """FPS → ball query → PointNet (MLP on [feature ⊕ relative xyz], max over neighbours)."""

    def __init__(self, ratio: float, radius: float, nsample: int, widths: list[int], norm: str):
        super().__init__()
        self.ratio, self.radius, self.nsample = ratio, radius, nsample
        self.mlp = MLP(widths, norm)

    def forward(self, xyz: Tensor, feat: Tensor) -> tuple[Tensor, Tensor]:
        S = max(1, math.ceil(xyz.shape[1] * self.ratio - 1e-9))  # as torch_cluster.fps
        idx = ops.farthest_point_sample(xyz.detach(), S, start_idx=0)
        centers = ops.gather_points(xyz, idx)
        nbr = ops.ball_query(xyz.detach(), centers.detach(), self.radius, self.nsample).idx
        out = self.mlp(ops.group_points(xyz, feat, centers, nbr)).max(dim=2).values
        return centers, out


class FeaturePropagation(nn.Module):
    def __init__(self, k: int, widths: list[int], norm: str):
        super().__init__()
        self.k = k
        self.mlp = MLP(widths, norm)

    def forward(self, xyz_src: Tensor, feat_src: Tensor, xyz_dst: Tensor, skip: Tensor | None) -> Tensor:
        x = ops.interpolate_knn(xyz_dst, xyz_src, feat_src, self.k)
        if skip is not None:
            x = torch.cat([x, skip], dim=-1)
        return self.mlp(x)


class FeatureExtractor(nn.Module):
    """phi: 3 set abstractions (SA1, SA2, global) + 3 feature propagations with skip links + head → ζ (B, N, Z)."""

    def __init__(self, cfg: ModelConfig, in_feat: int = 1):
        super().__init__()
        c = cfg
        self.sa1 = SetAbstraction(c.sa1_ratio, c.sa1_radius_m, c.nsample, [in_feat + 3, *c.sa1_mlp], c.norm)
        self.sa2 = SetAbstraction(c.sa2_ratio, c.sa2_radius_m, c.nsample, [c.sa1_mlp[-1] + 3, *c.sa2_mlp], c.norm)
        self.glob = MLP([c.sa2_mlp[-1] + 3, *c.global_mlp], c.norm)
        self.fp3 = FeaturePropagation(c.fp3_k, [c.global_mlp[-1] + c.sa2_mlp[-1], *c.fp3_mlp], c.norm)
        self.fp2 = FeaturePropagation(c.fp2_k, [c.fp3_mlp[-1] + c.sa1_mlp[-1], *c.fp2_mlp], c.norm)
        self.fp1 = FeaturePropagation(c.fp1_k, [c.fp2_mlp[-1] + in_feat, *c.fp1_mlp], c.norm)
        self.head = MLP([c.fp1_mlp[-1], *c.head_mlp], norm="none", dropout=c.head_dropout)

    def forward(self, xyz: Tensor, feat: Tensor) -> Tensor:
        xyz1, f1 = self.sa1(xyz, feat)
        xyz2, f2 = self.sa2(xyz1, f1)
        g = self.glob(torch.cat([f2, xyz2], dim=-1)).max(dim=1, keepdim=True).values  # (B, 1, C)
        xyz3 = xyz2.new_zeros(xyz2.shape[0], 1, 3)
        f2 = self.fp3(xyz3, g, xyz2, f2)
        f1 = self.fp2(xyz2, f2, xyz1, f1)
        f0 = self.fp1(xyz1, f1, xyz, feat)
        return self.head(f0)


class KeypointDetector(nn.Module):
    """psi: ζ (..., Z) → w (...) = Softplus(Linear(8, 1)(MLP[Z, 16, 8](ζ)))."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.mlp = MLP([cfg.feature_dim, *cfg.psi_mlp], cfg.norm)
        self.out = nn.Linear(cfg.psi_mlp[-1], 1)

    def forward(self, zeta: Tensor) -> Tensor:
        return F.softplus(self.out(self.mlp(zeta))).squeeze(-1)


class DescriptorEmbedder(nn.Module):
    """chi: max over the 15 m ball of MLP[ζ_j ⊕ (p_j − p_i)] (35-D in), L2-normalised → ξ (W)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.radius, self.nsample = cfg.chi_radius_m, cfg.chi_nsample
        self.mlp = MLP([cfg.feature_dim + 3, *cfg.chi_mlp], cfg.norm)

    def forward(self, xyz: Tensor, zeta: Tensor, cloud_idx: Tensor, point_idx: Tensor) -> Tensor:
        """xyz (B, N, 3), zeta (B, N, Z); queries = (cloud_idx (T,), point_idx (T,)) → (T, W)."""
        T = point_idx.shape[0]
        if cloud_idx.shape != point_idx.shape or point_idx.dim() != 1:
            raise ValueError(f"cloud_idx {tuple(cloud_idx.shape)} and point_idx {tuple(point_idx.shape)} must be "
                             "equal 1-D")
        groups = []
        order = []
        for b in torch.unique(cloud_idx).tolist():  # ball query per cloud, one MLP call for all queries
            sel = (cloud_idx == b).nonzero().squeeze(1)
            centers = xyz[b, point_idx[sel]][None]  # (1, t, 3)
            nbr = ops.ball_query(xyz[b:b + 1].detach(), centers.detach(), self.radius, self.nsample).idx
            groups.append(ops.group_points(xyz[b:b + 1], zeta[b:b + 1], centers, nbr)[0])  # (t, K, Z+3)
            order.append(sel)
        if not groups:
            return zeta.new_zeros(0, self.mlp.net[-1].out_features)
        x = self.mlp(torch.cat(groups)).max(dim=1).values
        out = torch.empty_like(x)
        out[torch.cat(order)] = x
        return F.normalize(out, dim=-1) if T else out


class BathyNet(nn.Module):
    """f: P (B, N, 4) → (ζ, w, ξ). Use :meth:`embed_at` to compute ξ only at query points."""

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ModelConfig()
        self.phi = FeatureExtractor(self.cfg)
        self.psi = KeypointDetector(self.cfg)
        self.chi = DescriptorEmbedder(self.cfg)

    @staticmethod
    def _split(points: Tensor) -> tuple[Tensor, Tensor]:
        if points.dim() != 3 or points.shape[-1] != 4 or points.shape[1] < 1:
            raise ValueError(f"points: expected (B, N, 4) = xyz_rel ⊕ depth encoding, got {tuple(points.shape)}")
        if not torch.isfinite(points).all():
            raise ValueError("points contain NaN/inf")
        return points[..., :3], points[..., 3:]

    def features(self, points: Tensor) -> Tensor:
        """phi: (B, N, 4) → ζ (B, N, Z)."""
        xyz, f = self._split(points)
        return self.phi(xyz, f)

    def descriptors_at(self, points: Tensor, zeta: Tensor, query_idx: Tensor) -> Tensor:
        """chi at query_idx (B, Q) → (B, Q, W)."""
        B, Q = query_idx.shape
        cloud = torch.arange(B, device=query_idx.device).repeat_interleave(Q)
        return self.chi(points[..., :3], zeta, cloud, query_idx.reshape(-1)).reshape(B, Q, -1)

    def embed_at(self, points: Tensor, query_idx: Tensor) -> ModelOutput:
        """phi/psi once, chi only at query_idx (B, Q) → ModelOutput with (B, Q, ·) tensors."""
        zeta = self.features(points)
        zq = ops.gather_points(zeta, query_idx)
        return ModelOutput(zq, self.psi(zq), self.descriptors_at(points, zeta, query_idx))

    def forward(self, points: Tensor) -> ModelOutput:
        """(B, N, 4) → ζ (B, N, Z), w (B, N), ξ (B, N, W) at every point (costly: chi over all N)."""
        zeta = self.features(points)
        B, N = points.shape[:2]
        idx = torch.arange(N, device=points.device).expand(B, N)
        return ModelOutput(zeta, self.psi(zeta), self.descriptors_at(points, zeta, idx))


@torch.no_grad()
def fuse_batchnorm(model: nn.Module) -> nn.Module:
    """Inference copy of ``model`` (eval mode) with every Linear → BatchNorm1d pair of its MLPs folded into one
    Linear: W' = γ/σ · W, b' = γ/σ · (b − μ) + β with σ = sqrt(var + eps). Same outputs up to float rounding."""
    import copy

    fused = copy.deepcopy(model).eval()
    for mlp in fused.modules():
        if not isinstance(mlp, MLP):
            continue
        layers = list(mlp.net)
        out: list[nn.Module] = []
        for layer in layers:
            if isinstance(layer, nn.BatchNorm1d) and out and isinstance(out[-1], nn.Linear):
                lin = out[-1]
                scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)
                lin.weight.mul_(scale[:, None])
                lin.bias.copy_(scale * (lin.bias - layer.running_mean) + layer.bias)
                continue
            out.append(layer)
        mlp.net = nn.Sequential(*out)
    return fused


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def depth_encoding(depth: Tensor, period_m: float) -> Tensor:
    """sin(pi / period · d) for absolute depth d = −z_world (metres)."""
    return torch.sin(torch.pi / period_m * depth)


def make_input(xyz_rel: Tensor, depth: Tensor, period_m: float) -> Tensor:
    """xyz_rel (..., N, 3), depth (..., N) → (..., N, 4)."""
    return torch.cat([xyz_rel, depth_encoding(depth, period_m)[..., None]], dim=-1)


@torch.no_grad()
def select_candidates(xyz_rel: Tensor, centre_xy: Tensor, cfg: ModelConfig) -> Tensor:
    """Keypoint candidates: the central fraction of points by xy distance to centre_xy, then FPS.

    xyz_rel (B, N, 3), centre_xy (B, 2) in the same frame → indices (B, K) into N (K = num_keypoints,
    capped at the central count).
    """
    B, N, _ = xyz_rel.shape
    n_c = cfg.num_candidates_central(N)
    d = (xyz_rel[..., :2] - centre_xy[:, None, :]).norm(dim=-1)
    central = d.topk(n_c, dim=1, largest=False, sorted=True).indices  # (B, n_c)
    k = min(cfg.num_keypoints, n_c)
    sub = ops.farthest_point_sample(ops.gather_points(xyz_rel, central), k, start_idx=0)
    return central.gather(1, sub)

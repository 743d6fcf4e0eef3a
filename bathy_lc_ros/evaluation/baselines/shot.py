"""SHOT descriptors (Tombari, Salti & Di Stefano 2010, "Unique signatures of histograms for local surface
description"), vectorised over keypoints.

Local reference frame (LRF) at keypoint p with support radius R: the weighted covariance
M = 1 / sum(R - d_i) * sum (R - d_i) (p_i - p)(p_i - p)^T over the support points (d_i = |p_i - p|); its
eigenvectors by decreasing eigenvalue are x+, y, z+. Sign disambiguation: x = x+ if at least half of the
support points have (p_i - p) . x+ >= 0, else -x+; likewise z; y = z x x. (Option ``z_towards_normals``:
orient z with the mean support normal instead, which is stable on near-planar seabed where the point count
rule is a coin toss.)

Signature: the support sphere is split into 32 volumes, 8 azimuth x 2 elevation x 2 radial (inner shell
r < R/2), and each volume holds an 11-bin histogram of cos(theta_i) = n_i . z over [-1, 1], where n_i is the
support point's normal. Each point's vote is spread by quadrilinear interpolation over the neighbouring
cosine bin, azimuth sector (circular), elevation half and radial shell. The 352-D vector is L2-normalised.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from . import estimate_normals, radius_pairs

N_AZIMUTH, N_ELEVATION, N_RADIAL, N_COS = 8, 2, 2, 11
DIM = N_AZIMUTH * N_ELEVATION * N_RADIAL * N_COS  # 352


class ShotDescriptors(NamedTuple):
    descriptors: np.ndarray  # (K, 352) float, unit norm where valid, zero otherwise
    valid: np.ndarray  # (K,) bool: enough support points
    frames: np.ndarray  # (K, 3, 3) LRF rows (x, y, z)


def _segment_sum(values: np.ndarray, seg: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of ``values`` (M, ...) by segment id (M,) into (n, ...)."""
    out = np.zeros((n,) + values.shape[1:])
    np.add.at(out, seg, values)
    return out


def shot_lrf(P: np.ndarray, keypoints: np.ndarray, qi: np.ndarray, pj: np.ndarray, radius: float,
             normals: np.ndarray | None = None, z_towards_normals: bool = False) -> np.ndarray:
    """SHOT local reference frames (K, 3, 3) (rows x, y, z) from support pairs (qi keypoint, pj point)."""
    K = len(keypoints)
    X = P[pj] - keypoints[qi]
    d = np.linalg.norm(X, axis=1)
    w = np.maximum(radius - d, 0.0)
    M = _segment_sum(w[:, None, None] * X[:, :, None] * X[:, None, :], qi, K)
    wsum = np.bincount(qi, weights=w, minlength=K)
    M = M / np.maximum(wsum, 1e-12)[:, None, None] + 1e-12 * np.eye(3)
    _, V = np.linalg.eigh(M)  # ascending
    x, z = V[:, :, 2].copy(), V[:, :, 0].copy()

    def disambiguate(a: np.ndarray) -> np.ndarray:
        s = np.einsum("mi,mi->m", X, a[qi])
        pos = np.bincount(qi, weights=(s >= 0).astype(float), minlength=K)
        neg = np.bincount(qi, weights=(s < 0).astype(float), minlength=K)
        return np.where((pos >= neg)[:, None], a, -a)

    x = disambiguate(x)
    if z_towards_normals and normals is not None:
        nm = _segment_sum(normals[pj], qi, K)
        z = np.where((np.einsum("ki,ki->k", z, nm) < 0)[:, None], -z, z)
    else:
        z = disambiguate(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _lin(pos: np.ndarray, n: int, circular: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation between bins whose centres sit at k + 0.5 on a continuous position in [0, n].

    → (bin0, bin1, w0, w1). Outside the first/last centre (non-circular) the whole vote stays in the end bin.
    """
    c = pos - 0.5
    b0 = np.floor(c).astype(np.int64)
    f = c - b0
    b1 = b0 + 1
    if circular:
        return b0 % n, b1 % n, 1.0 - f, f
    lo, hi = b0 < 0, b1 > n - 1
    w0, w1 = 1.0 - f, f.copy()
    w0 = np.where(lo, 0.0, w0)
    w1 = np.where(lo, 1.0, w1)
    w0 = np.where(hi, 1.0, w0)
    w1 = np.where(hi, 0.0, w1)
    return np.clip(b0, 0, n - 1), np.clip(b1, 0, n - 1), w0, w1


def shot_descriptors(P, keypoints, radius: float = 15.0, normals: np.ndarray | None = None,
                     min_neighbors: int = 10, normal_neighbors: int = 15, up=(0.0, 0.0, 1.0),
                     z_towards_normals: bool = True, tree: cKDTree | None = None) -> ShotDescriptors:
    """SHOT descriptors (K, 352) of keypoints (K, 3) on the cloud P (N, 3); normals (N, 3) estimated if None."""
    P = np.asarray(P, dtype=float)
    KP = np.asarray(keypoints, dtype=float).reshape(-1, 3)
    K = len(KP)
    if K == 0 or len(P) == 0:
        return ShotDescriptors(np.zeros((K, DIM)), np.zeros(K, bool), np.tile(np.eye(3), (K, 1, 1)))
    tree = tree if tree is not None else cKDTree(P)
    if normals is None:
        normals = estimate_normals(P, normal_neighbors, up, tree)
    normals = np.asarray(normals, dtype=float)
    qi, pj = radius_pairs(tree, KP, radius)
    X = P[pj] - KP[qi]
    d = np.linalg.norm(X, axis=1)
    keep = d > 1e-9 * max(radius, 1.0)  # the keypoint itself has no direction
    qi, pj, X, d = qi[keep], pj[keep], X[keep], d[keep]
    counts = np.bincount(qi, minlength=K)
    valid = counts >= max(min_neighbors, 3)
    frames = shot_lrf(P, KP, qi, pj, radius, normals, z_towards_normals)
    L = np.einsum("mij,mj->mi", frames[qi], X)  # local coordinates
    cosv = np.clip(np.einsum("mi,mi->m", normals[pj], frames[qi, 2]), -1.0, 1.0)
    az = np.mod(np.arctan2(L[:, 1], L[:, 0]), 2 * np.pi)
    el = np.arcsin(np.clip(L[:, 2] / d, -1.0, 1.0))
    c0, c1, cw0, cw1 = _lin((cosv + 1.0) / 2.0 * N_COS, N_COS, circular=False)
    a0, a1, aw0, aw1 = _lin(az / (2 * np.pi) * N_AZIMUTH, N_AZIMUTH, circular=True)
    e0, e1, ew0, ew1 = _lin((el + np.pi / 2) / np.pi * N_ELEVATION, N_ELEVATION, circular=False)
    r0, r1, rw0, rw1 = _lin(np.minimum(d / radius, 1.0) * N_RADIAL, N_RADIAL, circular=False)
    hist = np.zeros(K * DIM)
    base = qi * DIM
    for a, aw in ((a0, aw0), (a1, aw1)):
        for e, ew in ((e0, ew0), (e1, ew1)):
            for r, rw in ((r0, rw0), (r1, rw1)):
                vol = (a * N_ELEVATION + e) * N_RADIAL + r
                for c, cw in ((c0, cw0), (c1, cw1)):
                    w = aw * ew * rw * cw
                    hist += np.bincount(base + vol * N_COS + c, weights=w, minlength=K * DIM)
    D = hist.reshape(K, DIM)
    D[~valid] = 0.0
    nrm = np.linalg.norm(D, axis=1, keepdims=True)
    D = np.where(nrm > 0, D / np.maximum(nrm, 1e-300), 0.0)
    valid &= nrm[:, 0] > 0
    return ShotDescriptors(D, valid, frames)


def shot_from_config(P, keypoints, cfg, normals=None, up=(0.0, 0.0, 1.0)) -> ShotDescriptors:
    """Descriptors with the settings of a :class:`~bathy_lc_ros.config.evaluation.ShotConfig`."""
    return shot_descriptors(P, keypoints, cfg.support_radius_m, normals, cfg.min_neighbors, cfg.normal_neighbors,
                            up)

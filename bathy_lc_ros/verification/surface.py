"""A submap's seabed as a local-plane surface: k-d tree, per-point normals and planarity (PCA of k neighbours).

Point-to-plane residuals against it resolve errors far below the point spacing (~1.5 m in an 8192-point submap):
a source point is compared with the plane through its nearest target point, not with the point itself.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree


class Surface(NamedTuple):
    points: np.ndarray  # (N, 3) float64, the submap's frame
    normals: np.ndarray  # (N, 3) unit, z >= 0 (seabed faces up)
    planarity: np.ndarray  # (N,) 1 - lambda_min / lambda_mid in [0, 1]: 1 = a clean plane, 0 = no plane
    tree: cKDTree
    spacing_m: float  # median nearest-neighbour distance


def build_surface(points: np.ndarray, k: int = 12) -> Surface:
    """Normals and planarity from the ``k`` nearest neighbours of every point (batched 3x3 eigh)."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < max(k, 4):
        raise ValueError(f"points must be (N >= {max(k, 4)}, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("points contain NaN or inf")
    tree = cKDTree(P)
    d, idx = tree.query(P, k=k)
    lam, n = _pca_planes(P[idx])
    planarity = 1.0 - lam[:, 0] / np.maximum(lam[:, 1], 1e-12)
    return Surface(P, n, np.clip(planarity, 0.0, 1.0), tree, float(np.median(d[:, 1])))


def _pca_planes(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local planes of neighbourhoods ``N`` (M, k, 3): the covariance eigenvalues (M, 3, ascending) and the unit
    normals (M, 3), z >= 0 (seabed faces up)."""
    Q = N - N.mean(axis=1, keepdims=True)
    lam, V = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q) / N.shape[1])
    n = V[:, :, 0]
    n *= np.where(n[:, 2:3] < 0, -1.0, 1.0)
    return lam, n


class Residuals(NamedTuple):
    """Point-to-plane residuals of query points against a surface (nearest neighbour within ``max_dist``)."""

    r: np.ndarray  # (M,) signed distance along the normal, for the matched points
    matched: np.ndarray  # (N,) bool: the query point has a surface point within max_dist
    index: np.ndarray  # (M,) index of the surface point used
    normals: np.ndarray  # (M, 3)


def point_to_plane(surface: Surface, Q: np.ndarray, max_dist: float) -> Residuals:
    """Residuals of points ``Q`` (N, 3), already in the surface's frame."""
    Q = np.asarray(Q, dtype=float)
    d, idx = surface.tree.query(Q, k=1, distance_upper_bound=max_dist)
    ok = np.isfinite(d)
    i = idx[ok]
    n = surface.normals[i]
    r = np.einsum("ni,ni->n", Q[ok] - surface.points[i], n)
    return Residuals(r, ok, i, n)


def tangent_normals(surface: Surface, index: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals at the surface points ``index`` (M,) from ``k`` neighbours, and the variance of their tilt that the
    points' own noise causes (M,), summed over the two tangent directions: sigma^2 / k * (1 / lambda_mid +
    1 / lambda_max) for a plane fit to k points of in-plane spreads lambda_mid, lambda_max. The noise variance
    sigma^2 comes from a local quadric (k >= 10, :func:`_quadric_noise`): a plane's lambda_min reads the relief's
    curvature as noise (sand-wave submaps: 0.20 m vs 0.135 m at k = 12, 0.35 m vs 0.20 m at k = 32; plain low relief
    0.165 vs 0.163) and, by the plane's 3 degrees of freedom, under-reads the noise by k / (k - 3). On a noisy,
    low-relief seabed the noise is most of a 12-neighbour normal's tilt."""
    idx = np.asarray(index, dtype=np.int64)
    if len(idx) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    k = int(min(max(k, 4), len(surface.points)))  # k > 3: a plane and its noise
    _, nb = surface.tree.query(surface.points[idx], k=k)
    N = surface.points[nb]
    lam, n = _pca_planes(N)
    sigma2 = _quadric_noise(N, n) if k >= 10 else lam[:, 0] * k / (k - 3)
    tilt_var = sigma2 / k * (1.0 / np.maximum(lam[:, 1], 1e-12) + 1.0 / np.maximum(lam[:, 2], 1e-12))
    return n, tilt_var


def _quadric_noise(N: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Noise variance (M,) of neighbourhoods ``N`` (M, k, 3) about local quadrics: heights along the normals ``n``
    (M, 3) fitted by a + b u + c v + d u^2 + e u v + f v^2 in the tangent plane; residual sum of squares / (k - 6).
    Unlike a plane's lambda_min it does not read the relief's curvature within the neighbourhood as noise."""
    k = N.shape[1]
    a = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    Q = N - N.mean(axis=1, keepdims=True)
    u, v, w = (np.einsum("nki,ni->nk", Q, e) for e in (a, b, n))
    X = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=2)  # (M, k, 6)
    XtX = np.einsum("nki,nkj->nij", X, X) + 1e-9 * np.eye(6)
    Xtw = np.einsum("nki,nk->ni", X, w)
    beta = np.linalg.solve(XtX, Xtw[:, :, None])[:, :, 0]
    rss = np.einsum("nk,nk->n", w, w) - np.einsum("ni,ni->n", beta, Xtw)
    return np.maximum(rss, 0.0) / (k - 6)

"""Harris 3D interest points on point clouds (vectorised).

``sipiran`` (Sipiran & Bustos 2011, "Harris 3D: a robust extension of the Harris operator for interest point
detection on 3D meshes"): for each point take its k nearest neighbours, centre them on their centroid, rotate
into the PCA frame (normal = smallest-eigenvalue direction as z), move the query point to the origin, normalise
the patch to unit radius and fit the quadratic ``z = p1/2 x^2 + p2 x y + p3/2 y^2 + p4 x + p5 y + p6``. With
Gaussian-integrated derivatives the Harris matrix is E = [[A, C], [C, B]] with
A = p4^2 + 2 p1^2 + 2 p2^2, B = p5^2 + 2 p2^2 + 2 p3^2, C = p4 p5 + 2 p1 p2 + 2 p2 p3, and the response
h = det(E) - k tr(E)^2. Isotropic curvature (an apex, a corner) gives h > 0, a crease/ridge h < 0, a plane 0.

``normals`` (PCL's HarrisKeypoint3D, HARRIS): M = mean of n n^T over the neighbours' normals,
h = det(M) - k tr(M)^2.

Keypoints are the points whose response is the maximum within ``nms_radius`` (and, for ``sipiran``, above
``min_response``), strongest first.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from . import estimate_normals, radius_pairs


class HarrisKeypoints(NamedTuple):
    indices: np.ndarray  # (K,) int64 into the cloud, strongest first
    responses: np.ndarray  # (K,) float
    all_responses: np.ndarray  # (N,) response of every point


def _local_frames(X: np.ndarray) -> np.ndarray:
    """Rows (x, y, z) of the PCA frames of centred patches X (N, k, 3); z = smallest eigenvalue (normal)."""
    C = np.einsum("nki,nkj->nij", X, X)
    _, V = np.linalg.eigh(C)  # ascending
    x, y = V[:, :, 2], V[:, :, 1]
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def harris_response_sipiran(P: np.ndarray, num_neighbors: int = 30, k: float = 0.04,
                            tree: cKDTree | None = None) -> np.ndarray:
    """Sipiran & Bustos (2011) Harris response of every point of P (N, 3) → (N,)."""
    P = np.asarray(P, dtype=float)
    n = len(P)
    if n < 6:
        return np.zeros(n)
    kk = int(min(num_neighbors, n))
    tree = tree if tree is not None else cKDTree(P)
    _, idx = tree.query(P, kk)
    Q = P[idx.reshape(n, kk)]  # (N, k, 3)
    R = _local_frames(Q - Q.mean(axis=1, keepdims=True))
    L = np.einsum("nij,nkj->nki", R, Q - P[:, None, :])  # query point at the origin, PCA axes
    scale = np.maximum(np.max(np.linalg.norm(L[..., :2], axis=2), axis=1), 1e-9)  # unit-radius patch
    L = L / scale[:, None, None]
    x, y, z = L[..., 0], L[..., 1], L[..., 2]
    D = np.stack([0.5 * x * x, x * y, 0.5 * y * y, x, y, np.ones_like(x)], axis=2)  # (N, k, 6)
    AtA = np.einsum("nki,nkj->nij", D, D) + 1e-9 * np.eye(6)
    Atz = np.einsum("nki,nk->ni", D, z)
    p = np.linalg.solve(AtA, Atz[..., None])[..., 0]
    p1, p2, p3, p4, p5 = (p[:, i] for i in range(5))
    A = p4**2 + 2 * p1**2 + 2 * p2**2
    B = p5**2 + 2 * p2**2 + 2 * p3**2
    C = p4 * p5 + 2 * p1 * p2 + 2 * p2 * p3
    return A * B - C * C - k * (A + B) ** 2


def harris_response_normals(P: np.ndarray, normals: np.ndarray, num_neighbors: int = 30, k: float = 0.04,
                            tree: cKDTree | None = None) -> np.ndarray:
    """PCL HarrisKeypoint3D (HARRIS) response: det(M) - k tr(M)^2, M = mean n n^T over the neighbours."""
    P = np.asarray(P, dtype=float)
    n = len(P)
    if n == 0:
        return np.zeros(0)
    kk = int(min(num_neighbors, n))
    tree = tree if tree is not None else cKDTree(P)
    _, idx = tree.query(P, kk)
    N = np.asarray(normals, dtype=float)[idx.reshape(n, kk)]
    M = np.einsum("nki,nkj->nij", N, N) / kk
    return np.linalg.det(M) - k * np.trace(M, axis1=1, axis2=2) ** 2


def non_max_suppression(P: np.ndarray, response: np.ndarray, radius: float, tree: cKDTree | None = None
                        ) -> np.ndarray:
    """Mask (N,) of points whose response is >= every other response within ``radius`` (ties: lowest index)."""
    P = np.asarray(P, dtype=float)
    h = np.asarray(response, dtype=float)
    if radius <= 0 or len(P) == 0:
        return np.ones(len(P), dtype=bool)
    tree = tree if tree is not None else cKDTree(P)
    qi, pj = radius_pairs(tree, P, radius)
    other = qi != pj
    qi, pj = qi[other], pj[other]
    beaten = (h[pj] > h[qi]) | ((h[pj] == h[qi]) & (pj < qi))
    mask = np.ones(len(P), dtype=bool)
    mask[qi[beaten]] = False
    return mask


def harris3d_keypoints(P, method: str = "sipiran", num_neighbors: int = 30, k: float = 0.04,
                       nms_radius: float = 8.0, max_keypoints: int = 256, min_response: float = 0.0,
                       normals: np.ndarray | None = None, normal_neighbors: int = 15,
                       up=(0.0, 0.0, 1.0)) -> HarrisKeypoints:
    """Harris 3D keypoints of a cloud (N, 3): response maxima above ``min_response``, strongest first."""
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {P.shape}")
    tree = cKDTree(P) if len(P) else None
    if method == "sipiran":
        h = harris_response_sipiran(P, num_neighbors, k, tree)
    elif method == "normals":
        if normals is None:
            normals = estimate_normals(P, normal_neighbors, up, tree)
        h = harris_response_normals(P, normals, num_neighbors, k, tree)
    else:
        raise ValueError(f"unknown Harris 3D method {method!r} (sipiran or normals)")
    if len(P) == 0:
        return HarrisKeypoints(np.zeros(0, np.int64), np.zeros(0), h)
    keep = non_max_suppression(P, h, nms_radius, tree)
    if method == "sipiran":  # h > 0: isotropic curvature; the normals response is negative almost everywhere
        keep &= h > min_response
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(-h[idx], kind="stable")][:max_keypoints]
    return HarrisKeypoints(idx.astype(np.int64), h[idx], h)


def harris3d_from_config(P, cfg, up=(0.0, 0.0, 1.0)) -> HarrisKeypoints:
    """Keypoints with the settings of a :class:`~bathy_lc_ros.config.evaluation.HarrisConfig`."""
    return harris3d_keypoints(P, cfg.method, cfg.num_neighbors, cfg.k, cfg.nms_radius_m, cfg.max_keypoints,
                              cfg.min_response, normal_neighbors=cfg.normal_neighbors, up=up)

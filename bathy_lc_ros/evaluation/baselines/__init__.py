"""Baselines of the evaluation: Suresh et al. (2020) Harris 3D + SHOT + bag of words (the paper's baseline),
FPFH + RANSAC (open3d), and DR only (the floor, no module needed).

Implemented from the papers in vectorised numpy/scipy (PCL is not available):
:mod:`.harris3d` (Sipiran & Bustos 2011; PCL's normal-covariance variant), :mod:`.shot` (Tombari et al. 2010),
:mod:`.bow` (k-means vocabulary, cosine similarity of word histograms), :mod:`.fpfh` (open3d features + RANSAC).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def estimate_normals(P, k: int = 15, up=(0.0, 0.0, 1.0), tree: cKDTree | None = None) -> np.ndarray:
    """Unit normals (N, 3) of a cloud (N, 3): smallest-eigenvalue eigenvector of the covariance of the k nearest
    neighbours, oriented so that ``n . up >= 0`` (seabed normals point up; rotate ``up`` with the cloud)."""
    P = np.asarray(P, dtype=float)
    n = len(P)
    if n == 0:
        return np.zeros((0, 3))
    k = int(min(max(k, 3), n))
    tree = tree if tree is not None else cKDTree(P)
    _, idx = tree.query(P, k)
    Q = P[idx.reshape(n, k)]
    X = Q - Q.mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", X, X) / k
    _, V = np.linalg.eigh(C)
    N = V[:, :, 0]
    up = np.asarray(up, dtype=float).reshape(3)
    N = np.where((N @ up)[:, None] < 0, -N, N)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)


def radius_pairs(tree: cKDTree, queries: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All (query index, point index) pairs within ``radius`` (3D), as two flat int64 arrays, query-sorted."""
    q = np.asarray(queries, dtype=float).reshape(-1, 3)
    if len(q) == 0 or tree.n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    sd = cKDTree(q).sparse_distance_matrix(tree, radius, output_type="ndarray")
    order = np.lexsort((sd["j"], sd["i"]))
    qi, pj = sd["i"][order].astype(np.int64), sd["j"][order].astype(np.int64)
    return qi, pj

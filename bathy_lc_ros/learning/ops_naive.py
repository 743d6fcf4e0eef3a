"""Loop twins of :mod:`ops` (the specification; slow, for tests only). Inputs/outputs are numpy arrays."""
from __future__ import annotations

import numpy as np


def _d2(a, b) -> float:
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return (dx * dx + dy * dy) + dz * dz


def farthest_point_sample(xyz: np.ndarray, n_samples: int, start_idx: int = 0) -> np.ndarray:
    """xyz (B, N, 3) → (B, S) int64."""
    B, N, _ = xyz.shape
    out = np.zeros((B, n_samples), dtype=np.int64)
    for b in range(B):
        dist = [float("inf")] * N
        far = start_idx
        for i in range(n_samples):
            out[b, i] = far
            for j in range(N):
                dist[j] = min(dist[j], _d2(xyz[b, j], xyz[b, far]))
            far = max(range(N), key=lambda j: (dist[j], -j))  # first max
    return out


def ball_query(xyz: np.ndarray, centers: np.ndarray, radius: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """→ (idx (B, S, k), count (B, S))."""
    B, N, _ = xyz.shape
    S = centers.shape[1]
    idx = np.zeros((B, S, k), dtype=np.int64)
    cnt = np.zeros((B, S), dtype=np.int64)
    for b in range(B):
        for s in range(S):
            found = [j for j in range(N) if _d2(xyz[b, j], centers[b, s]) < radius * radius][:k]
            cnt[b, s] = len(found)
            if not found:
                found = [min(range(N), key=lambda j: (_d2(xyz[b, j], centers[b, s]), j))]
            idx[b, s] = found + [found[0]] * (k - len(found))
    return idx, cnt


def gather_points(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    B = x.shape[0]
    return np.stack([x[b][idx[b]] for b in range(B)])


def knn(query: np.ndarray, ref: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    B, N, _ = query.shape
    S = ref.shape[1]
    idx = np.zeros((B, N, k), dtype=np.int64)
    d2 = np.zeros((B, N, k))
    for b in range(B):
        for n in range(N):
            order = sorted(range(S), key=lambda j: (_d2(query[b, n], ref[b, j]), j))[:k]
            idx[b, n] = order
            d2[b, n] = [_d2(query[b, n], ref[b, j]) for j in order]
    return idx, d2


def interpolate_knn(xyz_dst, xyz_src, feat_src, k: int = 3, eps: float = 1e-16) -> np.ndarray:
    B, N, _ = xyz_dst.shape
    k = min(k, xyz_src.shape[1])
    idx, d2 = knn(xyz_dst, xyz_src, k)
    out = np.zeros((B, N, feat_src.shape[-1]))
    for b in range(B):
        for n in range(N):
            w = [1.0 / max(d, eps) for d in d2[b, n]]
            tot = sum(w)
            for j, wj in zip(idx[b, n], w):
                out[b, n] += feat_src[b, j] * (wj / tot)
    return out

"""Keypoint selection and descriptor matching (Tan et al. 2023, Sec. IV-B).

Keypoints above a weight quantile, brute-force mutual nearest neighbours on Euclidean descriptor distance,
a distance threshold, then a gate on the absolute-depth difference of the matched keypoints.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..types import SubmapFeatures


class Matches(NamedTuple):
    """Matched keypoints, sorted by ascending descriptor distance. Indices index the full keypoint arrays."""

    source_idx: np.ndarray  # (M,) int64
    target_idx: np.ndarray  # (M,) int64
    distances: np.ndarray  # (M,) float64

    @property
    def num_matches(self) -> int:
        return int(self.source_idx.shape[0])


def empty_matches() -> Matches:
    return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))


def check_features(f: SubmapFeatures, name: str = "features") -> None:
    """Raise ValueError unless keypoints (K, 3), weights (K,), descriptors (K, W) are consistent and finite."""
    kp, w, d = (np.asarray(a) for a in f)
    if kp.ndim != 2 or kp.shape[1] != 3:
        raise ValueError(f"{name}.keypoints must be (K, 3), got {kp.shape}")
    k = kp.shape[0]
    if w.shape != (k,):
        raise ValueError(f"{name}.weights must be ({k},), got {w.shape}")
    if d.ndim != 2 or d.shape[0] != k:
        raise ValueError(f"{name}.descriptors must be ({k}, W), got {d.shape}")
    for arr, what in ((kp, "keypoints"), (w, "weights"), (d, "descriptors")):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}.{what} contain NaN or inf")


def weight_threshold(weights_source: np.ndarray, weights_target: np.ndarray, quantile: float) -> float:
    """The pair's keypoint-weight threshold: the lower of the two clouds' ``quantile`` quantiles."""
    if not 0.0 <= quantile <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {quantile}")
    qs = [float(np.quantile(w, quantile)) for w in (weights_source, weights_target) if len(w)]
    return min(qs) if qs else float("inf")


def select_keypoints(weights: np.ndarray, threshold: float) -> np.ndarray:
    """Indices (K',) of keypoints with weight >= threshold."""
    return np.flatnonzero(np.asarray(weights) >= threshold)


def absolute_depths(keypoints: np.ndarray, T_odom_submap: np.ndarray) -> np.ndarray:
    """Absolute depth -(T_odom_submap @ p).z of keypoints (K, 3) in the submap frame → (K,)."""
    T = np.asarray(T_odom_submap, dtype=float)
    return -(np.asarray(keypoints, dtype=float) @ T[2, :3] + T[2, 3])


def mutual_nn(desc_source: np.ndarray, desc_target: np.ndarray, max_distance: float,
              cross_check: bool = True) -> Matches:
    """Brute-force (mutual) nearest neighbours on Euclidean distance, keeping distance <= max_distance.

    desc_source (Ks, W), desc_target (Kt, W) → Matches (indices into the given arrays), sorted by distance.
    """
    a, b = np.asarray(desc_source, dtype=float), np.asarray(desc_target, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"descriptor arrays must be (Ks, W) and (Kt, W), got {a.shape} and {b.shape}")
    if len(a) == 0 or len(b) == 0:
        return empty_matches()
    d2 = np.sum(a * a, 1)[:, None] + np.sum(b * b, 1)[None, :] - 2.0 * a @ b.T
    d = np.sqrt(np.maximum(d2, 0.0))
    j = np.argmin(d, axis=1)  # best target for each source (first index on ties)
    i = np.arange(len(a))
    if cross_check:
        keep = np.argmin(d, axis=0)[j] == i
        i, j = i[keep], j[keep]
    dist = d[i, j]
    keep = dist <= max_distance
    i, j, dist = i[keep], j[keep], dist[keep]
    order = np.lexsort((i, dist))
    return Matches(i[order].astype(np.int64), j[order].astype(np.int64), dist[order])


def mutual_nn_naive(desc_source, desc_target, max_distance: float, cross_check: bool = True) -> Matches:
    """Reference twin of :func:`mutual_nn` (python loops)."""
    a, b = np.asarray(desc_source, dtype=float), np.asarray(desc_target, dtype=float)
    out = []
    for i in range(len(a)):
        dists = [float(np.linalg.norm(a[i] - b[j])) for j in range(len(b))]
        if not dists:
            break
        j = int(np.argmin(dists))
        if cross_check:
            back = [float(np.linalg.norm(a[k] - b[j])) for k in range(len(a))]
            if int(np.argmin(back)) != i:
                continue
        if dists[j] <= max_distance:
            out.append((dists[j], i, j))
    out.sort()
    if not out:
        return empty_matches()
    d, i, j = zip(*out)
    return Matches(np.array(i, np.int64), np.array(j, np.int64), np.array(d))


def match_features(source: SubmapFeatures, target: SubmapFeatures, T_odom_source: np.ndarray,
                   T_odom_target: np.ndarray, weight_quantile: float = 0.7, descriptor_threshold: float = 0.1,
                   depth_gate_m: float = 2.0, cross_check: bool = True) -> Matches:
    """Full matching of two submaps' features: weight selection, mutual NN + threshold, depth gate.

    Returns Matches whose indices index ``source.keypoints`` / ``target.keypoints``, sorted by distance.
    """
    check_features(source, "source")
    check_features(target, "target")
    if source.descriptors.shape[1] != target.descriptors.shape[1]:
        raise ValueError(f"descriptor widths differ: {source.descriptors.shape[1]} vs {target.descriptors.shape[1]}")
    thr = weight_threshold(source.weights, target.weights, weight_quantile)
    si, ti = select_keypoints(source.weights, thr), select_keypoints(target.weights, thr)
    m = mutual_nn(source.descriptors[si], target.descriptors[ti], descriptor_threshold, cross_check)
    s_idx, t_idx = si[m.source_idx], ti[m.target_idx]
    dz = np.abs(absolute_depths(source.keypoints[s_idx], T_odom_source)
                - absolute_depths(target.keypoints[t_idx], T_odom_target))
    keep = dz <= depth_gate_m
    return Matches(s_idx[keep], t_idx[keep], m.distances[keep])

"""How well a registered source submap fits its target: one comparable score per hypothesis.

``fit_score`` transforms the source into the target frame and takes point-to-plane residuals over the overlap
(source points with a target point within ``max_dist``); ``cost`` is the mean truncated squared residual
(min(r^2, tau^2)), so a pose that moves part of the cloud off the surface pays for it, and hypotheses with
different overlaps compare fairly. ``rms`` is the plain RMS of the untruncated inliers (|r| < tau).
Unlike per-cell mean heights, it tells a 0.5 m horizontal error on sloping seabed from none.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..geometry import transform_points
from .surface import Surface, point_to_plane


class FitScore(NamedTuple):
    cost: float  # mean min(r^2, tau^2) over the overlapping points, m^2 (nan: no overlap)
    rms: float  # RMS of the inlier residuals (|r| < tau), m
    inlier_fraction: float  # of the overlapping points
    overlap: int  # source points with a target point within max_dist
    centroid: np.ndarray  # (3,) mean of the overlapping source points, source frame (nan: no overlap)


def fit_score(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray, tau: float = 1.0,
              max_dist: float = 3.0) -> FitScore:
    """Score of T_target_source for source points (N, 3, source frame) against the target surface."""
    Q = transform_points(np.asarray(T_target_source, dtype=float), np.asarray(source_points, dtype=float))
    res = point_to_plane(surface, Q, max_dist)
    n = len(res.r)
    if n == 0:
        return FitScore(float("nan"), float("nan"), 0.0, 0, np.full(3, np.nan))
    r2 = res.r ** 2
    inl = r2 < tau * tau
    rms = float(np.sqrt(r2[inl].mean())) if inl.any() else float("nan")
    c = np.asarray(source_points, dtype=float)[res.matched].mean(axis=0)
    return FitScore(float(np.minimum(r2, tau * tau).mean()), rms, float(inl.mean()), n, c)


class FitDifference(NamedTuple):
    mean: float  # m^2: mean over the common overlap of min(r_b^2, tau^2) - min(r_a^2, tau^2) (> 0: b fits worse)
    se: float  # m^2: its cluster-robust standard error (xy cells of cluster_m, source frame)
    n: int  # source points overlapping the target at both poses

    @property
    def z(self) -> float:
        """mean / se: how many standard errors pose b fits worse than pose a (nan: no common overlap)."""
        return self.mean / self.se if self.n and self.se > 0 else float("nan")


def fit_difference(surface: Surface, source_points: np.ndarray, T_a: np.ndarray, T_b: np.ndarray, tau: float = 1.0,
                   max_dist: float = 3.0, cluster_m: float = 10.0) -> FitDifference:
    """Paired comparison of two poses of one source (N, 3, source frame) against one target surface: per source
    point the truncated squared point-to-plane residual at ``T_b`` minus that at ``T_a``, over the points that
    overlap at both. Residuals within an xy cell of ``cluster_m`` may be correlated (a smooth misfit), cells are
    taken as independent: the standard error sums each cell's deviation first. On a noisy, low-relief seabed the
    cost of every pose is mostly sensor noise, so a ratio of costs says little; this says whether b is worse
    beyond chance."""
    P = np.asarray(source_points, dtype=float)
    return paired_difference(truncated_squares(surface, P, T_a, tau, max_dist),
                             truncated_squares(surface, P, T_b, tau, max_dist), P, cluster_m)


def truncated_squares(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray, tau: float = 1.0,
                      max_dist: float = 3.0) -> np.ndarray:
    """(N,) min(r^2, tau^2) per source point at ``T_target_source``, nan where it has no target point within
    ``max_dist``: one side of :func:`fit_difference`, reusable against several poses."""
    P = np.asarray(source_points, dtype=float)
    res = point_to_plane(surface, transform_points(np.asarray(T_target_source, dtype=float), P), max_dist)
    e = np.full(len(P), np.nan)
    e[res.matched] = np.minimum(res.r ** 2, tau * tau)
    return e


def paired_difference(e_a: np.ndarray, e_b: np.ndarray, source_points: np.ndarray,
                      cluster_m: float = 10.0) -> FitDifference:
    """:func:`fit_difference` from the two poses' :func:`truncated_squares` (N,) of the same source points."""
    P = np.asarray(source_points, dtype=float)
    both = np.isfinite(e_a) & np.isfinite(e_b)
    n = int(both.sum())
    if n < 2:
        return FitDifference(float("nan"), float("nan"), n)
    d = e_b[both] - e_a[both]
    mean = float(d.mean())
    if cluster_m > 0:
        _, cell = np.unique(np.floor(P[both, :2] / cluster_m).astype(np.int64), axis=0, return_inverse=True)
        dev = np.bincount(cell.reshape(-1), weights=d - mean)
    else:
        dev = d - mean
    return FitDifference(mean, float(np.sqrt(np.sum(dev ** 2))) / n, n)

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

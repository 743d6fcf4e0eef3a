"""Distortion-aware refinement: a rigid pose plus the DR distortion both submaps share, by point-to-plane Gauss-Newton.

A submap is built with DR poses over its window, so a DR course bias b (e.g. a DVL-to-INS yaw misalignment: the
velocity is integrated along a direction b off the heading, while the attitude is right) shears it, and a DVL
scale error k stretches it, both along the track: a point at along-track x, lateral y maps to
(x (1 + k), y + b x) in the submap frame (x forward, y left). Two submaps from different headings are sheared
differently in the world, so no rigid pose fits them: the best rigid fit is off by about b in yaw, which a lever
arm turns into metres at the submap origin. b and k are the same for every submap of a mission (the same
vehicle), so the refinement undoes them in both submaps' frames, estimates them with a Gaussian prior, and returns
the rigid pose between the undistorted submaps: the relative pose of the true centre-ping frames.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import make_T, so3_exp, transform_points


class Refined(NamedTuple):
    T_target_source: np.ndarray  # (4, 4) between the undistorted submaps
    shear: float  # b, rad
    stretch: float  # k
    rms: float  # inlier point-to-plane RMS at the solution, m
    inliers: int
    iterations: int
    distortion_cov: np.ndarray | None = None  # (2, 2) of (b, k) from the data alone (the pose marginalised, no
    # prior; rms^2 scaled), None where the pair does not observe them (e.g. two submaps of parallel tracks)


def undistort(P: np.ndarray, shear: float, stretch: float) -> np.ndarray:
    """Submap points (N, 3) with the along-track shear b and stretch k removed: (x / (1 + k), y - b x / (1 + k))."""
    P = np.array(P, dtype=float, copy=True)
    x = P[:, 0] / (1.0 + stretch)
    P[:, 1] -= shear * x
    P[:, 0] = x
    return P


def refine_with_distortion(target_points: np.ndarray, target_normals: np.ndarray, source_points: np.ndarray,
                           T_init: np.ndarray, *, sigma_shear: float = 0.02, sigma_stretch: float = 0.01,
                           tau: float = 1.0, max_dist: float = 3.0, iterations: int = 12,
                           sigma_n: float = 0.1) -> Refined:
    """Gauss-Newton over (xi (6, right perturbation), b, k) from T_init; residuals truncated at ``tau``, neighbours
    re-associated every iteration; priors b ~ N(0, sigma_shear^2), k ~ N(0, sigma_stretch^2) in units of the
    residual noise ``sigma_n``. Normals are those of the distorted target (the distortion is a small rotation)."""
    Pt0 = np.asarray(target_points, dtype=float)
    Nt = np.asarray(target_normals, dtype=float)
    Ps0 = np.asarray(source_points, dtype=float)
    T = np.asarray(T_init, dtype=float).copy()
    b = k = 0.0
    w_prior = np.array([1.0 / sigma_shear ** 2, 1.0 / sigma_stretch ** 2]) * sigma_n ** 2
    rms, n_in, it = float("nan"), 0, 0
    H_data = None  # the data Hessian of the last iteration (its (b, k) covariance is computed once, at the end)
    for it in range(1, iterations + 1):
        Pt, Ps = undistort(Pt0, b, k), undistort(Ps0, b, k)
        tree = cKDTree(Pt)
        Q = transform_points(T, Ps)
        d, idx = tree.query(Q, k=1, distance_upper_bound=max_dist)
        ok = np.isfinite(d)
        i = idx[ok]
        n = Nt[i]
        r = np.einsum("ni,ni->n", Q[ok] - Pt[i], n)
        keep = np.abs(r) < tau
        r, n, i = r[keep], n[keep], i[keep]
        p = Ps[ok][keep]
        n_in = len(r)
        if n_in < 12:
            break
        rms = float(np.sqrt(np.mean(r ** 2)))
        m = n @ T[:3, :3]  # R^T n
        xp = Ps0[ok][keep][:, 0] / (1.0 + k)  # along-track coordinates (undistorted)
        xq = Pt0[i, 0] / (1.0 + k)
        # d(undistort)/db = (0, -x, 0); d/dk = (-x, b x, 0) to first order at x / (1 + k)
        dps_db, dpt_db = -xp[:, None] * np.array([0.0, 1.0, 0.0]), -xq[:, None] * np.array([0.0, 1.0, 0.0])
        dps_dk = np.column_stack([-xp, b * xp, np.zeros_like(xp)])
        dpt_dk = np.column_stack([-xq, b * xq, np.zeros_like(xq)])
        J = np.empty((n_in, 8))
        J[:, :3] = m
        J[:, 3:6] = np.cross(p, m)
        J[:, 6] = np.einsum("ni,ni->n", m, dps_db) - np.einsum("ni,ni->n", n, dpt_db)
        J[:, 7] = np.einsum("ni,ni->n", m, dps_dk) - np.einsum("ni,ni->n", n, dpt_dk)
        H = J.T @ J
        H_data = H.copy()
        g = J.T @ r
        H[6, 6] += w_prior[0]
        H[7, 7] += w_prior[1]
        g[6] += w_prior[0] * b
        g[7] += w_prior[1] * k
        try:
            step = -np.linalg.solve(H + 1e-9 * np.eye(8), g)
        except np.linalg.LinAlgError:
            break
        T = T @ make_T(so3_exp(step[3:6]), step[:3])
        b += step[6]
        k += step[7]
        if np.linalg.norm(step[:3]) < 1e-3 and np.linalg.norm(step[3:6]) < 1e-5:
            break
    cov_bk = None if H_data is None else _data_covariance(H_data, rms)
    return Refined(T, float(b), float(k), rms, n_in, it, cov_bk)


def _data_covariance(H: np.ndarray, rms: float, max_cond: float = 1e8) -> np.ndarray | None:
    """(2, 2) covariance of (b, k) from the data Hessian ``H`` (8, 8; pose first) with the pose marginalised: the
    inverse of its Schur complement, times the residual variance. None when ill-conditioned (unobserved)."""
    A, B, C = H[:6, :6], H[:6, 6:], H[6:, 6:]
    try:
        S = C - B.T @ np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        return None
    w = np.linalg.eigvalsh(S)
    if not np.isfinite(rms) or w[0] <= 0.0 or w[-1] > max_cond * w[0]:
        return None
    return np.linalg.inv(S) * rms ** 2

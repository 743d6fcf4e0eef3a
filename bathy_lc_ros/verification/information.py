"""The information a registration carries, its honest covariance, and the directions it does not constrain.

At the final pose, every overlapping source point gives one point-to-plane residual r = n . (T exp(xi) p - q); its
Jacobian for a right perturbation xi = (x y z rotX rotY rotZ) in the source frame is [m, p x m] with m = R^T n.
The information is H = sum J^T J / sigma_n^2, sigma_n^2 estimated from the residuals; the covariance is
``scale * H^-1`` where ``scale`` (>= 1) accounts for what the independent-residual model ignores (neighbouring
points share one surface estimate), plus a model-error term: both submaps are distorted by the DR drift within
their windows, so even a perfect rigid fit is off by about that distortion, at the overlap (a yaw error there
becomes a translation error at the submap origin, with the overlap's lever arm). Both are calibrated by NEES on
simulated missions with ground truth (``VerificationConfig.covariance_scale``, ``model_error_*``).

Degeneracy: with rotations about the overlap's centroid scaled by its RMS radius, a direction's *effective slope*
sqrt(lambda / lambda_max) says how much the seabed's relief constrains it compared with the best-constrained
direction (the vertical, on any seabed). Flat seabed: x, y and yaw have effective slopes near 0; a trench or a
pipeline: its axis. Weak directions get a variance of ``inflate_sigma`` squared, so a back-end cannot be pulled
along them; a registration with no horizontal direction left is degenerate.

The horizontal information comes from the normals' tilt; a normal estimated from a few noisy points tilts by
noise too (on low relief that is most of a 12-neighbour normal's tilt), which reads as relief. With ``info_k`` the
normals come from that many neighbours and the expected part their noise adds to J^T J is taken out (errors in
variables: :func:`normal_noise_information`, the noise from local quadrics, the distortion columns included): the
effective slopes then match those of the exact normals whatever the noise (test-checked at k = 12 and 32); off by
default (docs/verification.md, Known limit).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..geometry import adjoint, make_T, skew, transform_points
from .surface import Surface, point_to_plane, tangent_normals


class ConstraintInformation(NamedTuple):
    covariance: np.ndarray  # (6, 6) x y z rotX rotY rotZ, right perturbation in the source frame, inflated
    information: np.ndarray  # (6, 6) inverse of the un-inflated covariance
    sigma_n: float  # point-to-plane residual noise, m
    num_residuals: int
    effective_slopes: np.ndarray  # (6,) per eigen-direction (ascending), sqrt(lambda / lambda_max)
    weak_directions: np.ndarray  # (6, k) unit eigenvectors (scaled, about the overlap centroid: metres, rad x L)
    lever_arm_m: float  # RMS horizontal radius of the overlap about its centroid, used to scale rotations
    horizontal_sigmas_m: np.ndarray  # (2,) ascending: sqrt of the eigenvalues of the (inflated) x-y block
    data_covariance: np.ndarray | None = None  # (6, 6) rigid pose, the data alone: independent residuals, no
    # distortion estimated, no model error, floor, scaling or inflation (its weakest direction is the seabed's)


class ResidualTerms(NamedTuple):
    r: np.ndarray  # (M,) point-to-plane residuals of the inliers, m
    J: np.ndarray  # (M, 6 or 8) their Jacobians
    P: np.ndarray  # (M, 3) the source points used (source frame)
    m: np.ndarray  # (M, 3) the normals in the Jacobians, in the source frame (R^T n)
    tilt_var: np.ndarray | None  # (M,) noise variance of those normals' tilt (info_k > 0), else None
    A: np.ndarray  # (M, 3, 6 or 8) each Jacobian as a linear map of its normal: J_i = m_i^T A_i


def residual_jacobians(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray,
                       max_dist: float, tau: float, distortion: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point-to-plane residuals r (M,), Jacobians J (M, 6) and the source points used (M, 3), inliers only.
    ``distortion``: two more Jacobian columns, for the along-track shear b and stretch k of both submaps
    (verification/refine.py), evaluated at b = k = 0 (the points are already undistorted)."""
    t = residual_terms(surface, source_points, T_target_source, max_dist, tau, distortion)
    return t.r, t.J, t.P


def jacobian_maps(P: np.ndarray, R: np.ndarray | None = None, xq: np.ndarray | None = None) -> np.ndarray:
    """(M, 3, 6) maps A_i with [m, p x m] = m^T A_i (A = [I, [p]x^T]); with the target rotation ``R`` (3, 3) and the
    matched target points' along-track x ``xq`` (M,): (M, 3, 8), the shear and stretch columns
    -x_p m_y + x_q n_y and -x_p m_x + x_q n_x (n = R m) as well."""
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    X = skew(P)  # [p]x, so that p x v = X v
    A = np.concatenate([np.broadcast_to(np.eye(3), X.shape), np.transpose(X, (0, 2, 1))], axis=2)
    if R is None:
        return A
    e = np.eye(3)
    shear = -P[:, :1] * e[1] + xq[:, None] * R[1]  # (M, 3)
    stretch = -P[:, :1] * e[0] + xq[:, None] * R[0]
    return np.concatenate([A, shear[:, :, None], stretch[:, :, None]], axis=2)


def residual_terms(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray, max_dist: float,
                   tau: float, distortion: bool = False, info_k: int = 0) -> ResidualTerms:
    """:func:`residual_jacobians` with its normals; ``info_k`` > 0: the Jacobians use normals from ``info_k``
    neighbours (surface.tangent_normals) and carry their tilt noise variance (residuals keep the surface's)."""
    T = np.asarray(T_target_source, dtype=float)
    P = np.asarray(source_points, dtype=float)
    res = point_to_plane(surface, transform_points(T, P), max_dist)
    P = P[res.matched]
    keep = np.abs(res.r) < tau
    n, tilt_var = res.normals[keep], None
    if info_k > 0:
        n, tilt_var = tangent_normals(surface, res.index[keep], info_k)
    m = n @ T[:3, :3]  # R^T n, as rows
    P = P[keep]
    A = jacobian_maps(P, T[:3, :3], surface.points[res.index[keep], 0]) if distortion else jacobian_maps(P)
    J = np.einsum("ni,nic->nc", m, A)
    return ResidualTerms(res.r[keep], J, P, m, tilt_var, A)


def normal_noise_information(A: np.ndarray, m: np.ndarray, tilt_var: np.ndarray) -> np.ndarray:
    """(C, C) expected part of sum J^T J that the normals' own noise adds (errors in variables): per point, a tilt
    dm of variance tilt_var / 2 in each tangent direction, E[dm dm^T] = tilt_var / 2 (I - m m^T), enters the
    Jacobian J = m^T A (``A``: (M, 3, C), :func:`jacobian_maps`) as dm^T A. Subtracted from J^T J it leaves what the
    seabed's relief constrains."""
    A, m = np.asarray(A, dtype=float), np.asarray(m, dtype=float)
    w = 0.5 * np.asarray(tilt_var, dtype=float)
    G = w[:, None, None] * (np.eye(3)[None] - m[:, :, None] * m[:, None, :])  # (M, 3, 3)
    return np.einsum("nic,nij,njd->cd", A, G, A)


def _clip_whitened(A: np.ndarray, X: np.ndarray, floor: float, information: bool) -> np.ndarray:
    """X with its eigenvalues in A's whitened coordinates (W^T A W = I, W = A^-1/2) clipped at ``floor``, mapped
    back as an information (A^1/2 . A^1/2) or as a covariance (A^-1/2 . A^-1/2)."""
    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    lam = np.maximum(lam, lam.max() * 1e-14)
    Wh = V / np.sqrt(lam)  # A^-1/2
    mu, U = np.linalg.eigh(Wh.T @ (0.5 * (X + X.T)) @ Wh)
    B = ((V * np.sqrt(lam)) if information else Wh) @ U
    return (B * np.maximum(mu, floor)) @ B.T


def _less(A: np.ndarray, N: np.ndarray, floor: float = 1e-3) -> np.ndarray:
    """A - N kept positive definite: in A's whitened coordinates its eigenvalues are clipped at ``floor``, so no
    direction keeps less than that fraction of its information (one that was all noise is left nearly
    unconstrained, for the weak-direction logic to see; A's directions span metres and metre-radians alike)."""
    return _clip_whitened(A, A - N, floor, information=True)


def cluster_meat(r: np.ndarray, J: np.ndarray, P: np.ndarray, cluster_m: float) -> np.ndarray:
    """sum over xy cells of (sum_i J_i r_i)(sum_i J_i r_i)^T: residuals of one cell may be correlated (a smooth
    misfit: depth drift, tide, roll, sound speed), residuals of different cells are taken as independent."""
    ij = np.floor(P[:, :2] / cluster_m).astype(np.int64)
    _, cell = np.unique(ij, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    U = np.zeros((int(cell.max()) + 1, J.shape[1]))
    np.add.at(U, cell, J * r[:, None])
    return U.T @ U


def sandwich(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """A^-1 M A^-1 (cluster-robust covariance), never below A^-1: in A-whitened coordinates the meat's eigenvalues
    are clipped at 1 (residuals smaller than the noise model by chance do not make the estimate more certain)."""
    return _clip_whitened(A, M, 1.0, information=False)


def model_error_covariance(centroid: np.ndarray, sigma_trans_m: float, sigma_z_m: float, sigma_yaw_deg: float,
                           sigma_rp_deg: float) -> np.ndarray:
    """(6, 6) covariance, source frame, of the error a rigid fit makes because both submaps are distorted by DR
    drift within their windows: independent errors at the overlap centroid (source frame), moved to the submap
    origin with the adjoint (a yaw error about the overlap grows into a translation error at the origin)."""
    r = [math.radians(sigma_rp_deg)] * 2 + [math.radians(sigma_yaw_deg)]
    Sc = np.diag(np.array([sigma_trans_m, sigma_trans_m, sigma_z_m, *r]) ** 2)
    A = adjoint(make_T(t=np.asarray(centroid, dtype=float)))
    return A @ Sc @ A.T


def constraint_information(surface: Surface, source_points: np.ndarray, T_target_source: np.ndarray, *,
                           max_dist: float = 3.0, tau: float = 1.0, scale: float = 1.0,
                           min_effective_slope: float = 0.03, inflate_sigma_m: float = 100.0,
                           weak_sigma_scale: float = 0.0, inflate_below_slope: float = 0.0,
                           weak_ramp_slope: float = 0.0,
                           floor_trans_m: float = 0.0, floor_rot_deg: float = 0.0,
                           model_error: tuple[float, float, float, float] | None = None,
                           distortion_sigmas: tuple[float, float] | None = None,
                           cluster_m: float = 0.0, info_k: int = 0) -> ConstraintInformation | None:
    """Covariance and degeneracy of a registration at its final pose; None with fewer than 12 residuals.
    ``model_error``: (sigma_trans_m, sigma_z_m, sigma_yaw_deg, sigma_rp_deg) of :func:`model_error_covariance`.
    ``distortion_sigmas``: (shear rad, stretch) priors of a distortion-aware refinement: the pose information is
    then the marginal over the two distortion parameters (the pose is less certain when they are estimated too).
    ``cluster_m`` > 0: the cluster-robust (sandwich) covariance over xy cells of that size, so a misfit that is
    smooth over the overlap (vertical errors turn into horizontal ones over low slopes) is not averaged away.
    Weak directions (effective slope < ``min_effective_slope``) get ``inflate_sigma_m``; with ``weak_sigma_scale``
    > 0 only those below ``inflate_below_slope`` do, and a registration with weak directions above it keeps its
    data covariance scaled by ``weak_sigma_scale`` (sigma) as a whole: low relief still constrains the pose, the
    information is only less trustworthy there. ``weak_ramp_slope`` > ``min_effective_slope``: a registration whose
    weakest direction lies between the two is scaled too, from ``weak_sigma_scale`` at ``min_effective_slope`` down to
    1 at ``weak_ramp_slope`` (log-linear), so the covariance does not jump at the threshold. ``info_k`` > 0: the
    Jacobians' normals from that many neighbours, and the information their own noise adds taken out
    (:func:`normal_noise_information`); 0: the surface's normals as they are."""
    t = residual_terms(surface, source_points, T_target_source, max_dist, tau, distortion_sigmas is not None, info_k)
    r, J, P = t.r, t.J, t.P
    n = len(r)
    if n < 12:
        return None
    sigma2 = float(r @ r) / (n - J.shape[1])
    sigma2 = max(sigma2, 1e-8)
    JtJ = J.T @ J
    if t.tilt_var is not None:  # the noise part, distortion columns included
        JtJ = _less(JtJ, normal_noise_information(t.A, t.m, t.tilt_var))
    H = JtJ / sigma2
    # degeneracy from the data alone (rigid part): how the relief constrains each direction, with rotations about
    # the overlap's centroid c and scaled by its RMS radius L (a small overlap is not a degenerate seabed)
    c = P.mean(axis=0)
    Jc = np.hstack([J[:, :3], np.cross(P - c, J[:, :3])])
    L = float(np.sqrt(np.mean(np.sum((P[:, :2] - c[:2]) ** 2, axis=1)))) or 1.0
    D = np.array([1.0, 1.0, 1.0, L, L, L])  # scaled coordinates: rotations times the lever arm (metres)
    JctJc = Jc.T @ Jc
    if t.tilt_var is not None:
        JctJc = _less(JctJc, normal_noise_information(jacobian_maps(P - c), t.m, t.tilt_var))
    Hs = JctJc / np.outer(D, D)
    lam, V = np.linalg.eigh(0.5 * (Hs + Hs.T))
    lam = np.maximum(lam, lam.max() * 1e-14)
    slopes = np.sqrt(lam / lam.max())
    weak = slopes < min_effective_slope
    hard = weak & (slopes < inflate_below_slope) if weak_sigma_scale > 0 else weak
    k2 = weak_sigma_scale ** 2 if (weak & ~hard).any() else 1.0
    if weak_sigma_scale > 1.0 and not weak.any() and weak_ramp_slope > min_effective_slope > 0:
        f = math.log(weak_ramp_slope / slopes[0]) / math.log(weak_ramp_slope / min_effective_slope)
        k2 = weak_sigma_scale ** (2.0 * min(max(f, 0.0), 1.0))
    # a weak direction (scaled, about c) in the pose's coordinates (about the source origin): Ad(translation c)
    Vw = adjoint(make_T(t=c)) @ (V[:, hard] / D[:, None])
    prior = np.zeros((J.shape[1], J.shape[1]))
    if distortion_sigmas is not None:  # the shear and stretch are estimated too, with their priors
        prior[6, 6], prior[7, 7] = 1.0 / distortion_sigmas[0] ** 2, 1.0 / distortion_sigmas[1] ** 2
    H = H + prior
    if cluster_m > 0:
        M = cluster_meat(r, J, P, cluster_m) / sigma2 ** 2 + prior
        full = sandwich(H, M)
    else:
        full = np.linalg.inv(0.5 * (H + H.T))
    cov_data = scale * full[:6, :6]  # the pose block: the distortion parameters marginalised out
    extra = np.diag(np.array([floor_trans_m] * 3 + [math.radians(floor_rot_deg)] * 3) ** 2)
    if model_error is not None:
        extra = extra + model_error_covariance(c, *model_error)
    cov = k2 * (cov_data + extra) + inflate_sigma_m ** 2 * (Vw @ Vw.T)
    cov = 0.5 * (cov + cov.T)
    info = np.linalg.inv(0.5 * (cov_data + cov_data.T) + extra)
    hxy = np.sqrt(np.maximum(np.linalg.eigvalsh(cov[:2, :2]), 0.0))
    rigid = np.linalg.inv(0.5 * (JtJ[:6, :6] + JtJ[:6, :6].T)) * sigma2
    return ConstraintInformation(cov, 0.5 * (info + info.T), math.sqrt(sigma2), n, slopes, V[:, weak], L, hxy,
                                 0.5 * (rigid + rigid.T))

"""DR uncertainty: the drift model (config/drift.py) as segment covariances and their accumulation along a track.

Conventions: tangent vectors ordered (x y z rotX rotY rotZ); a DR segment from pose k-1 to pose k is perturbed on
the right, in the frame of pose k (``T_k = T_{k-1} dT exp(xi)``), as a gtsam BetweenFactor's noise. Accumulated
in the odom frame (left perturbations, ``exp(Ad(T_k) xi) T_k``) the covariances of independent segments add up, so
a prefix sum answers "how uncertain is T_i^-1 T_j under DR" in O(1) for any pair of poses on the track.
"""
from __future__ import annotations

import math

import numpy as np

from ..config.drift import DriftConfig
from ..geometry import adjoint, inv


class DriftModel:
    """Per-distance DR noise of :class:`DriftConfig` (a random walk: variance proportional to distance)."""

    def __init__(self, cfg: DriftConfig | None = None):
        self.cfg = cfg = cfg or DriftConfig()
        ref = cfg.reference_distance_m
        rates = [cfg.horizontal_fraction * ref, cfg.horizontal_fraction * ref, cfg.vertical_fraction * ref,
                 math.radians(cfg.roll_pitch_deg), math.radians(cfg.roll_pitch_deg), math.radians(cfg.yaw_deg)]
        self.variance_per_m = np.array(rates) ** 2 / ref  # (6,) variance added per metre travelled
        self.floor = np.array([cfg.min_sigma_trans_m] * 3 + [math.radians(cfg.min_sigma_rot_deg)] * 3) ** 2

    def segment_covariance(self, distance_m: float) -> np.ndarray:
        """(6, 6) diagonal covariance of one DR segment of ``distance_m`` (floored)."""
        return np.diag(np.maximum(self.variance_per_m * max(float(distance_m), 0.0), self.floor))

    def sigma_xy(self, distance_m: float) -> float:
        """Per-axis horizontal 1-sigma after ``distance_m`` of straight travel (yaw lever arm ignored)."""
        return float(math.sqrt(self.variance_per_m[0] * max(float(distance_m), 0.0) + self.floor[0]))


class DriftTrack:
    """The DR uncertainty along a track of poses added in travel order (submaps), by id.

    ``relative_covariance(i, j)``: (6, 6) covariance of T_i^-1 T_j under DR, as a right perturbation in the frame
    of pose j (the convention of a loop closure's covariance with target i and source j).
    """

    def __init__(self, model: DriftModel):
        self.model = model
        self._S: dict[int, np.ndarray] = {}  # id -> prefix sum of odom-frame segment covariances
        self._T: dict[int, np.ndarray] = {}
        self._last: tuple[int, np.ndarray, float | None] | None = None

    def __contains__(self, pose_id: int) -> bool:
        return pose_id in self._S

    def add(self, pose_id: int, T_odom: np.ndarray, travelled_m: float | None = None,
            segment_cov_odom: np.ndarray | None = None) -> None:
        """Append the next pose; the segment length is the travel since the previous pose (or their distance).
        ``segment_cov_odom``: the segment's (6, 6) odom-frame covariance instead of the drift model's (a prior
        map's fixed poses, the unknown offset between two missions' frames)."""
        T_odom = np.asarray(T_odom, dtype=float)
        if self._last is None:
            S = np.zeros((6, 6))
        elif segment_cov_odom is not None:
            S = self._S[self._last[0]] + np.asarray(segment_cov_odom, dtype=float)
        else:
            pid, T_prev, trav_prev = self._last
            if travelled_m is not None and trav_prev is not None:
                dist = float(travelled_m) - trav_prev
            else:
                dist = float(np.linalg.norm(T_odom[:3, 3] - T_prev[:3, 3]))
            A = adjoint(T_odom)
            S = self._S[pid] + A @ self.model.segment_covariance(dist) @ A.T
        self._S[pose_id], self._T[pose_id] = S, T_odom
        self._last = (pose_id, T_odom, None if travelled_m is None else float(travelled_m))

    def pose(self, pose_id: int) -> np.ndarray:
        """(4, 4) odom-frame pose of ``pose_id`` as added."""
        if pose_id not in self._T:
            raise KeyError(f"pose {pose_id} is not on the track")
        return self._T[pose_id]

    def relative_covariance(self, i: int, j: int) -> np.ndarray:
        """(6, 6) DR covariance of T_i^-1 T_j, right perturbation in j's frame (either order of addition)."""
        if i not in self._S or j not in self._S:
            raise KeyError(f"pose {i if i not in self._S else j} is not on the track")
        D = self._S[j] - self._S[i]
        if np.trace(D[:3, :3]) < 0:  # j was added before i: the segments between them are the same
            D = -D
        A = adjoint(inv(self._T[j]))
        C = A @ D @ A.T
        return 0.5 * (C + C.T)



HORIZONTAL = (0, 1, 5)  # x, y, yaw of a (6,) tangent vector: what DR drifts in (depth, roll, pitch are measured)


class DriftScale:
    """DR's real quality, learned from the loop closures accepted so far: the factor on the drift model's
    covariance that makes their DR residuals (x, y, yaw) chi-square distributed, the median of
    ``delta^T C^-1 delta`` over its median under the model (2.37, 3 dof). A robust median, so one wrong closure
    moves it little; 1 until ``min_closures`` are in, then held within [min_sigma, max_sigma]^2. A drift model
    set for a worse navigation suite than the vehicle's gives < 1 (a tighter DR gate: fewer DR-plausible wrong
    poses on periodic seabed), one set for a better suite > 1 (correct closures no longer dr_implausible)."""

    def __init__(self, min_closures: int = 5, min_sigma: float = 0.5, max_sigma: float = 3.0):
        if not (0 < min_sigma <= 1.0 <= max_sigma and min_closures >= 1):
            raise ValueError(f"need min_closures >= 1 and 0 < min_sigma <= 1 <= max_sigma, got {min_closures}, "
                             f"{min_sigma}, {max_sigma}")
        self.min_closures, self.min_sigma, self.max_sigma = int(min_closures), float(min_sigma), float(max_sigma)
        self.d2: list[float] = []  # per closure: horizontal DR residual under the (unscaled) model

    def add(self, delta: np.ndarray, C_dr: np.ndarray) -> float:
        """One accepted closure: its (6,) residual from the DR relative pose and the model's (6, 6) DR covariance
        of the pair (both right perturbations in the source frame) -> its horizontal d2."""
        h = list(HORIZONTAL)
        d2 = mahalanobis2(np.asarray(delta, dtype=float)[h], np.asarray(C_dr, dtype=float)[np.ix_(h, h)])
        if not math.isfinite(d2):
            raise ValueError(f"DR residual or covariance is not finite: d2 = {d2}")
        self.d2.append(d2)
        return d2

    @property
    def variance_scale(self) -> float:
        """The factor on the drift model's covariance (1 until min_closures closures are in)."""
        if len(self.d2) < self.min_closures:
            return 1.0
        k2 = float(np.median(self.d2)) / chi2_threshold(len(HORIZONTAL), 0.5)
        return float(np.clip(k2, self.min_sigma ** 2, self.max_sigma ** 2))

    @property
    def sigma_scale(self) -> float:
        return math.sqrt(self.variance_scale)


def dr_evidence(deltas: np.ndarray, C_closure: np.ndarray) -> float:
    """How clearly closures show DR to be off: the median over closures of their DR residual's Mahalanobis^2 under
    their own covariance alone, over its chi-square median (about 1 when DR is as right as the closures can tell).
    deltas: (M, d); C_closure: (M, d, d)."""
    D, B = np.asarray(deltas, dtype=float), np.asarray(C_closure, dtype=float)
    if D.ndim != 2 or len(D) == 0 or B.shape != (len(D), D.shape[1], D.shape[1]):
        raise ValueError(f"dr_evidence: need deltas (M, d) with M >= 1 and C_closure (M, d, d), got {D.shape} and "
                         f"{B.shape}")
    x = np.linalg.solve(B, D[..., None])[..., 0]
    return float(np.median(np.einsum("mi,mi->m", D, x))) / chi2_threshold(D.shape[1], 0.5)


def fit_dr_scales(deltas: np.ndarray, C_walk: np.ndarray, C_bias: np.ndarray, C_closure: np.ndarray,
                  min_sigma: float, max_sigma: float, steps: int = 25, level: float = 0.999) -> tuple[float, float]:
    """Sigma factors (k_walk, k_bias) on the two parts of a DR error model, its random walk (variance growing with
    the distance between the poses) and its bias prior (growing with the square of their time apart): the
    maximum-likelihood pair for closures' DR residuals ``delta ~ N(0, k_walk^2 C_walk + k_bias^2 C_bias +
    C_closure)``, on a log grid of ``steps`` per factor within [min_sigma, max_sigma]. Robust: closures beyond the
    chi-square ``level`` quantile at the fit are left out and the pair fitted again (twice; at least half are kept).

    deltas: (M, d); C_walk, C_bias, C_closure: (M, d, d), same frame and components (C_bias all zero: no bias
    modelled, k_bias is 1 clipped to the bounds). → (k_walk, k_bias)."""
    D = np.asarray(deltas, dtype=float)
    if D.ndim != 2 or len(D) == 0:
        raise ValueError(f"deltas: need (M, d) with M >= 1, got shape {D.shape}")
    shape = (len(D), D.shape[1], D.shape[1])
    A, Ab, B = (np.asarray(x, dtype=float) for x in (C_walk, C_bias, C_closure))
    if A.shape != shape or Ab.shape != shape or B.shape != shape:
        raise ValueError(f"C_walk {A.shape}, C_bias {Ab.shape} and C_closure {B.shape} must all be {shape}")
    if not (0.0 < min_sigma <= max_sigma):
        raise ValueError(f"need 0 < min_sigma <= max_sigma, got {min_sigma}, {max_sigma}")
    ks = np.geomspace(min_sigma, max_sigma, steps) if max_sigma > min_sigma else np.array([min_sigma])
    kbs = ks if np.any(Ab) else np.array([min(max(1.0, min_sigma), max_sigma)])

    KW, KB = (g.ravel() for g in np.meshgrid(ks, kbs, indexing="ij"))  # the grid, k_walk major

    def d2_at(kw, kb, m) -> tuple[np.ndarray, np.ndarray]:
        """Mahalanobis² (..., M') and log-determinants at factors ``kw``, ``kb`` (scalars or (G, 1, 1, 1))."""
        C = kw * kw * A[m] + kb * kb * Ab[m] + B[m]
        x = np.linalg.solve(C, np.broadcast_to(D[m][..., None], C.shape[:-1] + (1,)))[..., 0]
        return np.einsum("...mi,...mi->...m", D[m], x), np.linalg.slogdet(C)[1]

    def fit(m) -> tuple[float, float]:
        d2, logdet = d2_at(KW[:, None, None, None], KB[:, None, None, None], m)
        g = int(np.argmin(logdet.sum(axis=1) + d2.sum(axis=1)))  # the first of equal ones, k_walk major
        return float(KW[g]), float(KB[g])

    keep = np.ones(len(D), dtype=bool)
    k = fit(keep)
    gate = chi2_threshold(D.shape[1], level)
    for _ in range(2):
        inliers = d2_at(*k, slice(None))[0] <= gate
        if inliers.sum() < 0.5 * len(D) or np.array_equal(inliers, keep):
            break
        keep = inliers
        k = fit(keep)
    return k


def mahalanobis2(delta: np.ndarray, cov: np.ndarray) -> float:
    """delta^T cov^-1 delta for a (6,) residual and a (6, 6) covariance (pseudo-inverse if singular)."""
    delta = np.asarray(delta, dtype=float)
    try:
        return float(delta @ np.linalg.solve(cov, delta))
    except np.linalg.LinAlgError:
        return float(delta @ np.linalg.pinv(cov) @ delta)


def horizontal_sigma(cov: np.ndarray) -> float:
    """The larger horizontal 1-sigma (m) of a (6, 6) pose covariance (x y first)."""
    return float(math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(cov, dtype=float)[:2, :2]).max()), 0.0)))


def chi2_threshold(dof: int, level: float) -> float:
    """Chi-square quantile (scipy) for a gate at confidence ``level``."""
    from scipy.stats import chi2

    return float(chi2.ppf(level, dof))

"""The relative pose of two submaps through a verified loop closure nearby: a prior far tighter than DR's.

Once a closure (target a, source b) verified, the pose of any source s near b in the track relative to a target t
near a is known through it: DR from t to a, the closure, DR from b to s. Its uncertainty is the closure's plus that of
the two short DR legs, metres where the DR of a whole loop is uncertain by tens. Against it, a rival pose one sand
wave or a few lineations away is implausible, where under DR's prior it made the pair ambiguous.

A leg's DR covariance is the drift model's times leg / reference_distance_m: its error grows with the length (the
model's fraction of it), as the bias-dominated DR of a real vehicle does, not as the random walk's square root,
which over a 100 m leg is several times the error DR makes there. That is the model's shape; its size is checked:
each new anchor is first predicted through the earlier ones, and their residuals set the legs' sigma factor (DR five
times worse than its model gives legs five times wider, and the chained prior is then rarely used).

Conventions as verification/drift.py: ``T_target_source``, covariances as right perturbations in the source frame,
tangent vectors ordered (x y z rotX rotY rotZ).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..geometry import adjoint, inv, se3_delta
from .drift import HORIZONTAL, DriftTrack, chi2_threshold, fit_dr_scales, horizontal_sigma, mahalanobis2


class ChainedPrior(NamedTuple):
    T_target_source: np.ndarray  # (4, 4) the chained relative pose
    covariance: np.ndarray  # (6, 6) its covariance, right perturbation in the source frame
    anchor: tuple[int, int]  # (target id, source id) of the closure it goes through


def chain_pose(T_t_a: np.ndarray, C_t_a: np.ndarray, T_a_b: np.ndarray, C_a_b: np.ndarray, T_b_s: np.ndarray,
               C_b_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T_t_s = T_t_a T_a_b T_b_s with independent right-perturbation covariances C_x_y (6, 6), each in the frame of
    its second pose → (T_t_s (4, 4), its (6, 6) covariance in s's frame). First order:
    ``A e^a B e^b C e^c = ABC e^(Ad(inv(BC)) a) e^(Ad(inv(C)) b) e^c``."""
    T, C_legs, C_mid = chain_pose_shares(T_t_a, C_t_a, T_a_b, C_a_b, T_b_s, C_b_s)
    return T, C_legs + C_mid


def chain_pose_shares(T_t_a, C_t_a, T_a_b, C_a_b, T_b_s, C_b_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`chain_pose` with its covariance in two shares, (T_t_s, outer legs' (C_t_a, C_b_s), the middle
    C_a_b's), both (6, 6) in s's frame: first order, they add up."""
    J_a = adjoint(inv(T_a_b @ T_b_s))
    J_b = adjoint(inv(T_b_s))
    C_legs = J_a @ C_t_a @ J_a.T + np.asarray(C_b_s, dtype=float)
    C_mid = J_b @ C_a_b @ J_b.T
    return T_t_a @ T_a_b @ T_b_s, 0.5 * (C_legs + C_legs.T), 0.5 * (C_mid + C_mid.T)


class ClosureChain:
    """The anchors (closures verified under DR's prior alone) and the tightest prior through one of them.

    ``add(...)`` an anchor; ``prior(target_id, source_id, target_travel_m, source_travel_m)`` → :class:`ChainedPrior`
    or None when no anchor lies within ``max_leg_m`` of travel of both ends, or fewer than ``min_checks`` anchors
    have been checked yet. Poses and DR covariances come from ``track`` (every id must be on it).

    The legs are checked, not trusted: each anchor after the first is predicted by the chained prior through the
    earlier ones before it is added, and its residual (x, y, yaw) enters a maximum-likelihood fit of the legs' sigma
    factor ``leg_sigma_scale`` (verification/drift.py fit_dr_scales, within 1 .. ``max_leg_sigma``; never tighter
    than the drift model): DR worse than its model widens the legs, and the chained prior is then rarely tight
    enough to be used. Once ``min_checks`` (and at least one) are in, an anchor its prediction rejects (beyond the
    0.999 chi-square quantile at the scale before it) is not added: it contradicts a closure verified before it, and
    one of the two is wrong (its residual still enters the fit, which leaves such outliers out itself)."""

    def __init__(self, track: DriftTrack, max_leg_m: float, min_checks: int = 0, max_leg_sigma: float = 10.0):
        if not max_leg_m > 0:
            raise ValueError(f"max_leg_m must be > 0, got {max_leg_m}")
        if min_checks < 0 or not max_leg_sigma >= 1.0:
            raise ValueError(f"need min_checks >= 0 and max_leg_sigma >= 1, got {min_checks}, {max_leg_sigma}")
        self.track, self.max_leg_m = track, float(max_leg_m)
        self.min_checks, self.max_leg_sigma = int(min_checks), float(max_leg_sigma)
        self._anchors: list[tuple[int, int, float, float, np.ndarray, np.ndarray]] = []
        # per checked anchor, horizontal (x y yaw): residual (3,), legs' covariance (3, 3), closures' (3, 3)
        self._checks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.leg_sigma_scale = 1.0
        self.refused = 0  # anchors left out: their chained prediction rejected them

    def __len__(self) -> int:
        return len(self._anchors)

    @property
    def checks(self) -> int:
        return len(self._checks)

    def add(self, target_id: int, source_id: int, T_target_source: np.ndarray, covariance: np.ndarray,
            target_travel_m: float, source_travel_m: float) -> bool:
        """A closure verified under DR's prior → True if it is now an anchor, False if its chained prediction
        through the earlier anchors rejected it (``refused``)."""
        T, C = np.asarray(T_target_source, dtype=float), np.asarray(covariance, dtype=float)
        if T.shape != (4, 4) or C.shape != (6, 6) or not (np.all(np.isfinite(T)) and np.all(np.isfinite(C))):
            raise ValueError(f"anchor {target_id}<-{source_id}: need a finite (4, 4) pose and (6, 6) covariance, "
                             f"got {T.shape} and {C.shape}")
        best = self._best(target_id, source_id, target_travel_m, source_travel_m)
        if best is not None:
            T_pred, C_legs, C_anchor, _ = best
            h = np.ix_(HORIZONTAL, HORIZONTAL)
            delta = se3_delta(T_pred, T)[list(HORIZONTAL)]
            C_rest = C_anchor[h] + C[h]
            # judged at the scale the checks before it gave (once there are min_checks, and one), then one more check
            judged = len(self._checks) >= max(self.min_checks, 1)
            d2 = mahalanobis2(delta, self.leg_sigma_scale ** 2 * C_legs[h] + C_rest)
            self._checks.append((delta, C_legs[h], C_rest))
            D, A, B = (np.array(x) for x in zip(*self._checks))
            self.leg_sigma_scale = fit_dr_scales(D, A, np.zeros_like(A), B, 1.0, self.max_leg_sigma)[0]
            if judged and d2 > chi2_threshold(len(HORIZONTAL), 0.999):
                self.refused += 1
                return False
        self._anchors.append((int(target_id), int(source_id), float(target_travel_m), float(source_travel_m), T, C))
        return True

    def _best(self, target_id: int, source_id: int, target_travel_m: float, source_travel_m: float):
        """Through the anchor whose chained prior is tightest at the current legs' scale → (T_target_source, the
        legs' share of its covariance at the drift model, the anchor's share, anchor) or None."""
        tr, best = self.track, None
        ref, k2 = tr.model.cfg.reference_distance_m, self.leg_sigma_scale ** 2
        for a, b, ta, tb, T_ab, C_ab in self._anchors:
            leg_t, leg_s = abs(ta - target_travel_m), abs(tb - source_travel_m)
            if leg_t > self.max_leg_m or leg_s > self.max_leg_m or (a, b) == (target_id, source_id):
                continue
            T_t_a = inv(tr.pose(target_id)) @ tr.pose(a)
            T_b_s = inv(tr.pose(b)) @ tr.pose(source_id)
            # a leg's DR error grows with its length (a course bias, a scale error, a current), not as the random
            # walk's square root: the drift model's fraction of the leg, tighter below reference_distance_m
            C_ta, C_bs = tr.relative_covariance(target_id, a) * (leg_t / ref), \
                tr.relative_covariance(b, source_id) * (leg_s / ref)
            T, C_legs, C_anchor = chain_pose_shares(T_t_a, C_ta, T_ab, C_ab, T_b_s, C_bs)
            sigma = horizontal_sigma(k2 * C_legs + C_anchor)
            if best is None or sigma < best[0]:
                best = (sigma, (T, C_legs, C_anchor, (a, b)))
        return None if best is None else best[1]

    def prior(self, target_id: int, source_id: int, target_travel_m: float,
              source_travel_m: float) -> ChainedPrior | None:
        """The chained prior of T_target_source with the smallest horizontal sigma, the legs at the checked scale;
        None before ``min_checks`` anchors were checked."""
        if len(self._checks) < self.min_checks:
            return None
        best = self._best(target_id, source_id, target_travel_m, source_travel_m)
        if best is None:
            return None
        T, C_legs, C_anchor, anchor = best
        return ChainedPrior(T, self.leg_sigma_scale ** 2 * C_legs + C_anchor, anchor)

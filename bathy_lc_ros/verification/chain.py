"""The relative pose of two submaps through a verified loop closure nearby: a prior far tighter than DR's.

Once a closure (target a, source b) verified, the pose of any source s near b in the track relative to a target t
near a is known through it: DR from t to a, the closure, DR from b to s. Its uncertainty is the closure's plus that of
the two short DR legs, metres where the DR of a whole loop is uncertain by tens. Against it, a rival pose one sand
wave or a few lineations away is implausible, where under DR's prior it made the pair ambiguous.

A leg's DR covariance is the drift model's times leg / reference_distance_m: its error grows with the length (the
model's fraction of it), as the bias-dominated DR of a real vehicle does, not as the random walk's square root,
which over a 100 m leg is several times the error DR makes there.

Conventions as verification/drift.py: ``T_target_source``, covariances as right perturbations in the source frame,
tangent vectors ordered (x y z rotX rotY rotZ).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..geometry import adjoint, inv
from .drift import DriftTrack, horizontal_sigma


class ChainedPrior(NamedTuple):
    T_target_source: np.ndarray  # (4, 4) the chained relative pose
    covariance: np.ndarray  # (6, 6) its covariance, right perturbation in the source frame
    anchor: tuple[int, int]  # (target id, source id) of the closure it goes through


def chain_pose(T_t_a: np.ndarray, C_t_a: np.ndarray, T_a_b: np.ndarray, C_a_b: np.ndarray, T_b_s: np.ndarray,
               C_b_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T_t_s = T_t_a T_a_b T_b_s with independent right-perturbation covariances C_x_y (6, 6), each in the frame of
    its second pose → (T_t_s (4, 4), its (6, 6) covariance in s's frame). First order:
    ``A e^a B e^b C e^c = ABC e^(Ad(inv(BC)) a) e^(Ad(inv(C)) b) e^c``."""
    J_a = adjoint(inv(T_a_b @ T_b_s))
    J_b = adjoint(inv(T_b_s))
    C = J_a @ C_t_a @ J_a.T + J_b @ C_a_b @ J_b.T + np.asarray(C_b_s, dtype=float)
    return T_t_a @ T_a_b @ T_b_s, 0.5 * (C + C.T)


class ClosureChain:
    """The anchors (closures verified under DR's prior alone) and the tightest prior through one of them.

    ``add(closure, target_travel_m, source_travel_m)``; ``prior(target_id, source_id, target_travel_m,
    source_travel_m, dr_variance_scale)`` → :class:`ChainedPrior` or None when no anchor lies within
    ``max_leg_m`` of travel of both. Poses and DR covariances come from ``track`` (every id must be on it)."""

    def __init__(self, track: DriftTrack, max_leg_m: float):
        if not max_leg_m > 0:
            raise ValueError(f"max_leg_m must be > 0, got {max_leg_m}")
        self.track, self.max_leg_m = track, float(max_leg_m)
        self._anchors: list[tuple[int, int, float, float, np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self._anchors)

    def add(self, target_id: int, source_id: int, T_target_source: np.ndarray, covariance: np.ndarray,
            target_travel_m: float, source_travel_m: float) -> None:
        T, C = np.asarray(T_target_source, dtype=float), np.asarray(covariance, dtype=float)
        if T.shape != (4, 4) or C.shape != (6, 6) or not (np.all(np.isfinite(T)) and np.all(np.isfinite(C))):
            raise ValueError(f"anchor {target_id}<-{source_id}: need a finite (4, 4) pose and (6, 6) covariance, "
                             f"got {T.shape} and {C.shape}")
        self._anchors.append((int(target_id), int(source_id), float(target_travel_m), float(source_travel_m), T, C))

    def prior(self, target_id: int, source_id: int, target_travel_m: float, source_travel_m: float,
              dr_variance_scale: float = 1.0) -> ChainedPrior | None:
        """The chained prior of T_target_source with the smallest horizontal sigma; the DR legs' covariances (linear in
        their length, see the module) times ``dr_variance_scale`` (what the closures so far showed of DR's quality)."""
        tr, best = self.track, None
        ref = tr.model.cfg.reference_distance_m
        for a, b, ta, tb, T_ab, C_ab in self._anchors:
            leg_t, leg_s = abs(ta - target_travel_m), abs(tb - source_travel_m)
            if leg_t > self.max_leg_m or leg_s > self.max_leg_m:
                continue
            T_t_a = inv(tr.pose(target_id)) @ tr.pose(a)
            T_b_s = inv(tr.pose(b)) @ tr.pose(source_id)
            # a leg's DR error grows with its length (a course bias, a scale error, a current), not as the random
            # walk's square root: the drift model's fraction of the leg, tighter below reference_distance_m
            T, C = chain_pose(T_t_a, tr.relative_covariance(target_id, a) * (dr_variance_scale * leg_t / ref), T_ab,
                              C_ab, T_b_s, tr.relative_covariance(b, source_id) * (dr_variance_scale * leg_s / ref))
            sigma = horizontal_sigma(C)
            if best is None or sigma < best[0]:
                best = (sigma, ChainedPrior(T, C, (a, b)))
        return None if best is None else best[1]

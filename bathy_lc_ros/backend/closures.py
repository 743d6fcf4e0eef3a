"""Loop-closure selection, the closure half of :class:`~bathy_lc_ros.backend.graph.PoseGraph` (a mixin on its
iSAM2 state).

Which closures are in the graph (a closure that passes validation enters the *pool*; nothing leaves it except
through :meth:`PoseGraph.remove_loop_closure` or an iSAM2 failure):

1. **PCM** (pcm.py): the closure factors are the maximum clique of the pool's pairwise-consistency graph. A
   closure outside it is ``pcm_inconsistent`` and stays in the pool: when later closures make its group the
   largest, the clique switches, the factors of the closures that left are removed from iSAM2 and those that
   joined are added.
2. **Gate**: a clique member goes into the graph only if its T_target_source agrees with the current estimate
   of inv(T_map_target) T_map_source under the joint marginal of the two poses plus the closure's covariance
   (chi2(6, gate_level)); otherwise it is ``inconsistent_with_graph``, stays in the pool *and in the clique*,
   and is gated again whenever the set of closure factors has changed.

Order independence: the gate only ever sees a graph made of the DR chain and closures of the *same* clique as the
candidate (pairwise consistent with it): the factors of closures that left the clique are removed before the
joiners are gated, and a closure the gate holds back still counts for PCM. So a wrong group that arrives first
cannot use the gate to keep the correct closures out: the correct ones accumulate in the pool (rejected by PCM,
not by the gate), and once their group is the larger clique the wrong factors are removed first and the correct
closures are gated against DR + the closures consistent with them, as if the wrong group had never arrived. The
gate adds what pairwise tests cannot see: a closure contradicting the *joint* estimate of many closures (e.g. one
wrong closure between submaps whose DR link is long, so that no pair of closures forms a short cycle with it).
At the end of every call: clique members not in the graph fail the gate against the graph as it is.

The gate applies only where the estimate knows more than DR about the relative pose (``gate_informed_ratio``):
with closures nearby the graph's relative-pose variance is far below the DR-only one. A relative pose known from
DR alone is the detector's DR gate's business (same drift model) and PCM's; gating it here too would, with a
drift model more optimistic than the vehicle, hold out every closure of a region for good.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import gtsam
import numpy as np

from .. import geometry as geo
from ..types import LoopClosure
from ..verification.drift import HORIZONTAL, mahalanobis2
from .convert import _PERM2, check_covariance, check_T, to_gtsam_cov
from .convert import key as _key, pose3 as _pose3
from .dr_bias import (bias_key, bias_relative_covariance, distortion_bias_factor, distortion_drift_gain,
                      distortion_error_key)
from .pcm import Key, PoolEntry

log = logging.getLogger("bathy_lc_ros.backend")


class ClosureChanges(NamedTuple):
    """Closures (source_id, target_id) whose factors entered / left the graph during the last call."""

    added: tuple[Key, ...] = ()
    removed: tuple[Key, ...] = ()


@dataclass
class _Closure:
    lc: LoopClosure
    T: np.ndarray  # validated T_target_source
    cov: np.ndarray  # floored covariance (what the factor and the tests use)
    factor: gtsam.NonlinearFactor  # the relative pose (BetweenFactorPose3)
    extra: tuple = ()  # factors that stand and fall with it: its DR-distortion measurement of the bias
    gated_at: int = -1  # graph version of the last gate evaluation
    gate_m2: float = float("nan")

    @property
    def factors(self) -> tuple:
        return (self.factor, *self.extra)


class ClosureSelection:
    """add_loop_closure / remove_loop_closure / closure_status / last_changes over PoseGraph's state (_isam,
    _estimate, _kept, _closures, _pairs, _pool, _status, _version, ...), set up in PoseGraph.__init__."""

    def _reject(self, lc, reason: str, detail: str, pair: Key | None = None) -> bool:
        self._rejected[reason] += 1
        if pair is not None and pair not in self._closures:
            self._status[pair] = reason
        log.warning("loop closure %s -> %s rejected (%s): %s", getattr(lc, "source_id", "?"),
                    getattr(lc, "target_id", "?"), reason, detail)
        return False

    def _floored(self, cov: np.ndarray) -> np.ndarray:
        c = self.config
        floor = np.r_[np.full(3, c.min_closure_sigma_trans_m), np.full(3, np.radians(c.min_closure_sigma_rot_deg))]
        return cov + np.diag(np.maximum(floor ** 2 - np.diag(cov), 0.0))  # PSD addition keeps it PD

    def _distortion_factors(self, lc: LoopClosure) -> tuple:
        """The closure's DR-distortion measurement (course bias, scale error) as a factor on this mission's bias:
        () without one, with the bias off or a Gauss-Markov bias, onto a prior map or within one (another run)."""
        c = self.config
        d, C = lc.distortion, lc.distortion_covariance
        if not self._distortion_measures_bias() or lc.target_map or d is None or C is None:
            return ()
        d, C = np.asarray(d, dtype=float), np.asarray(C, dtype=float)
        if d.shape != (2,) or C.shape != (2, 2) or not (np.all(np.isfinite(d)) and np.all(np.isfinite(C))) \
                or not np.allclose(C, C.T) or np.linalg.eigvalsh(C)[0] <= 0.0:
            log.warning("loop closure %s -> %s: unusable distortion %s / %s; its bias measurement is left out",
                        lc.source_id, lc.target_id, d, C)
            return ()
        i_s, i_t = self._index[lc.source_id], self._index[lc.target_id]
        if min(i_s, i_t) < self._first:  # a joint prior map's own closure: another run's DR, another bias
            return ()
        course_only = c.distortion_bias == "course"
        n_s, n_t = self._nodes[i_s], self._nodes[i_t]
        gain = distortion_drift_gain(self._heading(n_s), self._speed(i_s), self._heading(n_t), self._speed(i_t))
        if gain is None:
            log.info("loop closure %s -> %s: submaps near anti-parallel (or no speed); its distortion is not used "
                     "as a bias measurement", lc.source_id, lc.target_id)
            return ()
        noise = gtsam.noiseModel.Isotropic.Sigma(1, math.sqrt(C[0, 0])) if course_only \
            else gtsam.noiseModel.Gaussian.Covariance(C)
        key_e = distortion_error_key(0) if self._distortion_error_sigmas() is not None else None
        return (distortion_bias_factor(bias_key(0), d, self._robust(noise), course_only, gain, key_e),)

    def _distortion_measures_bias(self) -> bool:
        """Closures' distortion is a measurement of this mission's DR bias: ``distortion_bias`` on, with a constant
        ``dr_bias`` (not a Gauss-Markov one)."""
        c = self.config
        return c.distortion_bias != "off" and c.dr_bias and c.dr_bias_correlation_s <= 0.0

    @staticmethod
    def _heading(node) -> float:
        """DR heading (ENU yaw, rad) of a submap node's frame."""
        T = node.T_odom_submap
        return float(np.arctan2(T[1, 0], T[0, 0]))

    def _speed(self, i: int) -> float:
        """DR speed (m/s) at mission node ``i``: DR distance over time to its neighbours in the mission."""
        lo, hi = max(i - 1, self._first), min(i + 1, len(self._nodes) - 1)
        a, b = self._nodes[lo], self._nodes[hi]
        dt = (b.stamp_ns - a.stamp_ns) * 1e-9
        if dt <= 0.0:
            return float("nan")
        if a.travelled_m is not None and b.travelled_m is not None:
            return (b.travelled_m - a.travelled_m) / dt
        return float(np.linalg.norm(b.T_odom_submap[:3, 3] - a.T_odom_submap[:3, 3])) / dt

    def _robust(self, gauss: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        c = self.config
        if c.robust_kernel == "cauchy":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(c.robust_param), gauss)
        if c.robust_kernel == "huber":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(c.robust_param), gauss)
        return gauss

    def _closure_noise(self, cov: np.ndarray) -> gtsam.noiseModel.Base:
        return self._robust(gtsam.noiseModel.Gaussian.Covariance(to_gtsam_cov(cov)))

    def add_loop_closure(self, lc: LoopClosure) -> bool:
        """Offer a closure (BetweenFactor(target, source, T_target_source)); True when it is in the graph after
        the call. See :attr:`last_changes` for other closures the call added or removed.

        Rejected for good (logged, counted): unknown submap, source == target, a pair already offered (the first
        one stays), a non-rigid/non-finite transform, a non-finite / asymmetric / non-positive-definite
        covariance, an iSAM2 failure (the factor is dropped and the graph rebuilt without it). Otherwise the
        closure joins the pool; whether it is in the graph now (and later) is PCM's and the gate's decision.
        """
        if not isinstance(lc, LoopClosure):
            raise ValueError(f"expected a LoopClosure, got {type(lc).__name__}")
        self._last = ClosureChanges()
        src, tgt = lc.source_id, lc.target_id
        pair = (src, tgt) if all(isinstance(x, (int, np.integer)) for x in (src, tgt)) else None
        for sid in (src, tgt):
            if sid not in self._index:
                return self._reject(lc, "unknown_submap", f"submap {sid} has not been added", pair)
        pair = (int(src), int(tgt))
        if src == tgt:
            return self._reject(lc, "self_loop", "source and target are the same submap", pair)
        if frozenset(pair) in self._pairs:
            return self._reject(lc, "duplicate", "this pair already has a closure (first one kept)")
        try:
            T_target_source = check_T(lc.T_target_source, "T_target_source")
        except ValueError as exc:
            return self._reject(lc, "bad_pose", str(exc), pair)
        cov, why = check_covariance(lc.covariance)
        if cov is None:
            return self._reject(lc, "bad_covariance", why, pair)
        for sid, stamp in ((src, lc.source_stamp_ns), (tgt, lc.target_stamp_ns)):
            if stamp != self._nodes[self._index[sid]].stamp_ns:
                log.warning("loop closure %s -> %s: stamp %s of submap %s differs from the graph's %s",
                            src, tgt, stamp, sid, self._nodes[self._index[sid]].stamp_ns)
        cov = self._floored(cov)
        factor = gtsam.BetweenFactorPose3(_key(tgt), _key(src), _pose3(T_target_source), self._closure_noise(cov))
        self._closures[pair] = _Closure(lc, T_target_source, cov, factor, self._distortion_factors(lc))
        self._pairs[frozenset(pair)] = pair
        self._status.pop(pair, None)
        before = set(self._kept)
        n = len(self._nodes)
        self._pool.add(PoolEntry(pair, self._index[src], self._index[tgt], T_target_source, cov),
                       self._T_odom[:n], self._S[:n], set(self._kept))
        self._reconcile(before)
        if self._relearn_dr_scale():  # DR's learned quality moved: the held-out closures are gated again
            self._reconcile(before)
        if pair not in self._kept and pair in self._closures:
            log.info("loop closure %s -> %s held out (%s)", src, tgt, self._state(pair))
        return pair in self._kept

    def remove_loop_closure(self, source_id: int, target_id: int, reason: str) -> bool:
        """Take a closure out of the graph and the pool for good (e.g. a map self-check rolling back the newest
        closures); its status becomes ``removed:<reason>``. True if the pair was in the pool. The pair may be
        offered again later. Closures the removal lets into the graph are in :attr:`last_changes`."""
        if not isinstance(reason, str) or not reason.strip():
            raise ValueError(f"remove_loop_closure: reason must be a non-empty string, got {reason!r}")
        self._last = ClosureChanges()
        pair = self._pairs.get(frozenset((source_id, target_id)))
        if pair is None:
            return False
        before = set(self._kept)
        if pair in self._kept:
            self._remove_factors([pair])
        self._drop(pair, f"removed:{reason}")
        self._removed[f"removed:{reason}"] += 1
        log.info("loop closure %s -> %s removed (%s)", *pair, reason)
        self._reconcile(before)
        if self._relearn_dr_scale():
            self._reconcile(before)
        return True

    def _drop(self, pair: Key, status: str) -> None:
        """Out of the pool (the clique may change: the caller reconciles)."""
        self._pool.remove(pair, set(self._kept))
        del self._closures[pair]
        del self._pairs[frozenset(pair)]
        self._status[pair] = status

    def _factors_of(self, pair: Key) -> tuple:
        """The factors a closure puts into the graph: its relative pose, and its distortion measurement of the DR
        bias once enough closures in the graph measure it (``distortion_bias_min_closures``)."""
        rec = self._closures[pair]
        return rec.factors if self._distortion_active else (rec.factor,)

    def _distortion_count(self) -> int:
        """Closures in the graph that carry a distortion measurement of the bias (in force or not)."""
        return sum(bool(self._closures[k].extra) for k in self._kept)

    def _sync_distortion(self) -> None:
        """Bring the closures' distortion measurements of the bias into the graph, or take them out, when the
        number of closures in the graph that carry one crosses ``distortion_bias_min_closures``: a mission-wide
        course bias is inferred from them, and a few (often one place, seen by neighbouring sources) cannot tell
        it from a local heading excursion or the relief's bias there. Rebuilds iSAM2 on a change."""
        n = self._distortion_count()
        want = n >= self.config.distortion_bias_min_closures
        if want != self._distortion_active:
            log.info("DR bias: the distortion measurements of %d closure(s) %s the graph", n,
                     "enter" if want else "leave")
            self._distortion_active = want
            self._graph_cache = None
            self._version += 1
            self._rebuild()

    def _reconcile(self, before: set[Key]) -> None:
        """Make the graph's closure factors = the clique members that pass the gate (module docstring)."""
        while True:
            clique = self._pool.clique
            leavers = [k for k in self._kept if k not in clique]
            if leavers:
                log.warning("PCM: %d closure(s) leave the graph, a larger consistent set replaced them: %s",
                            len(leavers), leavers)
                self._remove_factors(leavers)
            todo = sorted(k for k in clique if k not in self._kept and self._closures[k].gated_at != self._version)
            if not todo:
                break
            passed = []
            for k in todo:
                rec = self._closures[k]
                rec.gated_at = self._version
                if self.config.gate:
                    m2 = self._gate_m2(k)
                    rec.gate_m2 = float("nan") if m2 is None else m2
                    if m2 is not None and m2 > self._gate_threshold:
                        log.info("gate: closure %s -> %s contradicts the current estimate (Mahalanobis² %.1f > "
                                 "%.1f)", *k, rec.gate_m2, self._gate_threshold)
                        continue
                passed.append(k)
            if not passed:
                break
            for k in self._add_factors(passed):
                self._drop(k, "update_failed")
        self._sync_distortion()
        after = set(self._kept)
        self._last = ClosureChanges(tuple(k for k in self._kept if k not in before),
                                    tuple(sorted(before - after)))

    def _gate_m2(self, pair: Key) -> float | None:
        """Mahalanobis² of the closure against the current estimate of its relative pose (joint marginal of the
        two poses, propagated to T_target^-1 T_source as a right perturbation in the source frame, + the closure
        covariance). None (not gated) where the estimate knows that relative pose from DR alone: the closures in
        the graph have not brought its translation variance below ``gate_informed_ratio`` of the DR one. That
        case is the detector's DR gate (same drift model) and PCM's; gating it here as well would, with a drift
        model more optimistic than the vehicle, hold out every closure of a region for good (held closures are
        reconsidered when the graph's closures change, and none would ever get in). Also None if the marginals
        fail (logged)."""
        src, tgt = pair
        rec = self._closures[pair]
        kt, ks = _key(tgt), _key(src)
        try:
            P = self._isam.jointMarginalCovariance([kt, ks]).fullMatrix()[np.ix_(_PERM2, _PERM2)]
        except RuntimeError as exc:
            log.warning("gate: marginals of %s, %s failed (%s); closure %s -> %s not gated", tgt, src,
                        str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__, src, tgt)
            return None
        T_t, T_s = self._estimate.atPose3(kt).matrix(), self._estimate.atPose3(ks).matrix()
        R = geo.inv(T_t) @ T_s
        J = np.hstack([-geo.adjoint(geo.inv(R)), np.eye(6)])  # (X_t e^dt)^-1 X_s e^ds = R e^(ds - Ad(R^-1) dt)
        cov_rel = J @ P @ J.T
        ours = self._index[tgt] >= self._first  # both in this mission: DR as the graph has it (learned scales)
        dr = self._track.relative_covariance(tgt, src)
        if ours:  # the graph's DR factors: the learned scale on x, y, yaw, and with the bias on only
            d = np.ones(6)  # dr_residual_fraction of the walk's x, y (the yaw walk's share scaled too: below the
            d[list(HORIZONTAL)] = self._dr_k[0]  # graph's, so the gate applies only where closures informed it)
            if self.config.dr_bias:
                d[:2] *= self.config.dr_residual_fraction
            dr = dr * np.outer(d, d)
        if self.config.dr_bias:  # what the graph knows of this relative pose without closures includes the bias prior
            nt, ns = self._nodes[self._index[tgt]], self._nodes[self._index[src]]
            dr = dr + bias_relative_covariance(nt.T_odom_submap, ns.T_odom_submap, (ns.stamp_ns - nt.stamp_ns) * 1e-9,
                                               self._bias_sigmas_of(0) if ours else self._bias_sigmas)
        ratio = self.config.gate_informed_ratio
        if ratio < 1.0 and np.trace(cov_rel[:3, :3]) > ratio * np.trace(dr[:3, :3]):
            return None
        return mahalanobis2(geo.se3_delta(R, rec.T), cov_rel + rec.cov)

    def _remove_factors(self, pairs: list[Key]) -> None:
        idx = [i for k in pairs for i in self._kept.pop(k)]
        self._graph_cache = None
        self._version += 1
        # on failure _update rebuilds from self._graph, which no longer has them: removed either way
        self._update(gtsam.NonlinearFactorGraph(), gtsam.Values(), self.config.iterations_per_closure, remove=idx)

    def _add_factors(self, pairs: list[Key]) -> list[Key]:
        """Add the closures' factors in one update (one at a time if that fails) → those iSAM2 refused."""
        g = gtsam.NonlinearFactorGraph()
        for k in pairs:
            for f in self._factors_of(k):
                g.add(f)
        result = self._update(g, gtsam.Values(), self.config.iterations_per_closure)
        if result is None:
            if len(pairs) == 1:
                self._rejected["update_failed"] += 1
                log.warning("loop closure %s -> %s rejected (update_failed): iSAM2 update failed; factor dropped",
                            *pairs[0])
                return list(pairs)
            return [k for p in pairs for k in self._add_factors([p])]
        idx = iter(result.getNewFactorsIndices())
        for k in pairs:
            self._kept[k] = tuple(int(next(idx)) for _ in self._factors_of(k))
        self._graph_cache = None
        self._version += 1
        return []

    # ------------------------------------------------------------------ status
    def _state(self, pair: Key) -> str:
        if pair in self._kept:
            return "kept"
        if pair in self._closures:
            return "inconsistent_with_graph" if pair in self._pool.clique else "pcm_inconsistent"
        return self._status[pair]

    def closure_status(self) -> dict[Key, str]:
        """(source_id, target_id) -> ``kept``, ``pcm_inconsistent`` (in the pool, outside the maximum clique),
        ``inconsistent_with_graph`` (in the clique, held out by the gate), ``removed:<reason>``, or the reason a
        closure was refused (unknown_submap, self_loop, bad_pose, bad_covariance, update_failed). Duplicates
        do not change the first closure's entry."""
        out = {k: v for k, v in self._status.items()}
        out.update({k: self._state(k) for k in self._closures})
        return out

    def loop_closure(self, source_id: int, target_id: int) -> LoopClosure | None:
        """The pooled closure of that pair (in the graph or held out), None if none."""
        pair = self._pairs.get(frozenset((source_id, target_id)))
        return None if pair is None else self._closures[pair].lc

    @property
    def last_changes(self) -> ClosureChanges:
        """Closures whose factors the last call (add_loop_closure / remove_loop_closure / add_submap) added to or
        removed from the graph, e.g. an earlier accepted closure dropped when a larger consistent set appeared."""
        return self._last

"""Loop-closure detector: candidates → matching → multi-hypothesis registration → verification (detection/verify.py).

ROS-free and torch-free: the network is injected as ``embed(submap) -> SubmapFeatures`` and is called once
per submap (the result is cached on ``submap.features``). Everything is computed in submap frames:
``T_target_source`` maps source-submap points into the target-submap frame; the DR prior is
inv(T_odom_target) @ T_odom_source.
"""
from __future__ import annotations

import dataclasses
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from ..config.detection import DetectionConfig
from ..config.drift import DriftConfig
from ..geometry import inv, is_rigid, se3_delta
from ..types import LoopClosure, Submap, SubmapFeatures
from .candidates import CentreIndex
from ..verification.surface import Surface, build_surface
from .matching import check_features, match_features
from .prior_map import PriorMapSearch
from ..verification.chain import ClosureChain
from ..verification.drift import DriftScale, horizontal_sigma
from .verify import PairVerifier

STAGES = ("embed", "candidates", "matching", "coarse", "gicp", "refine", "verification", "total")
REJECT_REASONS = ("too_few_matches", "not_best", "ransac_failed", "implausible_coarse", "gicp_not_converged",
                  "dr_implausible", "too_few_overlap_cells", "no_improvement", "degenerate", "unresolved",
                  "ambiguous", "low_pair_score")


@dataclass
class DetectorStats:
    """Counters and per-stage wall times (seconds) of a detector."""

    submaps_added: int = 0
    candidates_tested: int = 0  # candidates whose features were matched
    candidates_accepted: int = 0  # with >= min_matches
    dr_fallback_registrations: int = 0  # registered in the fallback (nearest DR first) after no candidate verified
    retarget_registrations: int = 0  # registered because a closure predicted they overlap its source better
    chain_registrations: int = 0  # verified again under a prior chained through a nearby closure (chain_prior)
    chain_closures: int = 0  # of the closures, verified only under that chained prior
    chain_refused_anchors: int = 0  # closures not chained through: the prior chained through earlier ones refused them
    chain_dr_implausible: int = 0  # verified under a chained prior, but outside DR's own gate: not kept
    chain_unanchored: int = 0  # closures inside DR's gate only with the distortion allowance: not chained through
    chain_leg_sigma_scale: float = 1.0  # the chained prior's legs: the sigma factor its checks gave (1: the model)
    closures: int = 0  # loop closures returned
    prior_candidates_tested: int = 0  # prior-map candidates whose features were matched
    prior_closures: int = 0  # of the closures, onto a prior map
    dr_sigma_scale: float = 1.0  # the learned DR scale in use (verification.dr_scale_learning; 1: the model)
    rejected: Counter = field(default_factory=Counter)  # reason (REJECT_REASONS) → count
    time_s: dict = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))  # totals
    last_time_s: dict = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))  # last add_submap

    def _add(self, stage: str, dt: float) -> None:
        self.time_s[stage] += dt
        self.last_time_s[stage] += dt


class CandidateOutcome(NamedTuple):
    """What happened to one candidate during the last ``add_submap`` (for evaluation and debugging)."""

    target_id: int
    num_matches: int
    status: str  # 'closure' or a REJECT_REASONS entry
    consistency_rms_before: float = float("nan")  # closures: the paper's gridded-height RMS; rejections: the
    consistency_rms_after: float = float("nan")  # point-to-plane fit RMS of the verification (nan: not reached)
    score: float = float("nan")  # matching.mode none: the pair_score of the candidate (nan: none)


class LoopClosureDetector:
    """Streams submaps in; returns the loop closures each new submap (source) makes with earlier ones (target)."""

    def __init__(self, config: DetectionConfig, embed: Callable[[Submap], SubmapFeatures] | None,
                 drift: DriftConfig | None = None,
                 pair_score: Callable[[Submap, Submap], tuple[float, bool]] | None = None, prior_map=None):
        """``embed``: the network (unused with ``matching.mode`` none: may be None). ``pair_score(source,
        target) -> (score, accepted)``: with mode none, gates each candidate (highest score registered first).
        ``prior_map``: PriorMapConfig for :meth:`add_prior_map` (the offset bound, the anchoring rule)."""
        from ..verification.drift import DriftModel, DriftTrack

        self.config = config
        self.pair_score = pair_score
        self.drift = DriftModel(drift)
        self.track = DriftTrack(self.drift)  # DR uncertainty between any two submaps
        v = config.verification
        self.dr_scale = (DriftScale(v.dr_scale_min_closures, v.dr_scale_min_sigma, v.dr_scale_max_sigma)
                         if v.dr_scale_learning else None)  # DR's real quality, from the closures accepted
        self.embed = embed
        self.stats = DetectorStats()
        self.last_outcomes: list[CandidateOutcome] = []
        self.last_verdicts: list = []  # verify.Verdict of each registered candidate of the last add_submap
        self._verifier = PairVerifier(config, drift=drift)
        self._surfaces: dict[int, Surface] = {}
        self._submaps: dict[int, Submap] = {}
        self._index = CentreIndex(config.candidates.grid_cell_m)
        self._recent: deque[int] = deque(maxlen=max(config.candidates.exclude_last_k, 1))
        self._min_travelled = float("inf")
        self.prior = PriorMapSearch(self.track, prior_map, self._verifier.gate)
        # closures verified under DR's prior: a tighter prior for the pairs near them (verification/chain.py)
        self.chain = ClosureChain(self.track, v.chain_max_leg_m, v.chain_min_checks,
                                  v.chain_max_leg_sigma) if v.chain_prior else None

    def __len__(self) -> int:
        return len(self._submaps)

    def submap(self, submap_id: int) -> Submap:
        return self._submaps[submap_id]

    # ------------------------------------------------------------------ stages
    def _features(self, s: Submap) -> SubmapFeatures:
        if s.features is None:
            s.features = self.embed(s)
            if not isinstance(s.features, SubmapFeatures):
                s.features = SubmapFeatures(*s.features)
        check_features(s.features, f"submap {s.id} features")
        return s.features

    def candidates(self, s: Submap) -> list[int]:
        """Earlier submaps within the DR-drift-grown xy radius, minus the temporally adjacent ones."""
        c = self.config.candidates
        if not self._submaps:
            return []

        def grow(travel: float) -> float:
            sigma = self.drift.sigma_xy(travel) * max(1.0, self.stats.dr_sigma_scale)  # never narrower than the model
            return min(c.search_radius_max_m, c.search_radius_base_m + c.search_sigmas * sigma)

        xy = s.T_odom_submap[:2, 3]
        excluded = set(self._recent) if c.exclude_last_k > 0 else set()
        out = []
        for tid in self._index.query(xy, grow(s.travelled_m - self._min_travelled), excluded):
            t = self._submaps[tid]
            travel = s.travelled_m - t.travelled_m
            if travel < c.exclude_travel_m:
                continue
            if np.hypot(*(t.T_odom_submap[:2, 3] - xy)) <= grow(travel):
                out.append(tid)
        return out

    def _surface(self, t: Submap) -> Surface:
        """The target's local-plane surface (cached for the most recent targets)."""
        surf = self._surfaces.pop(t.id, None)
        if surf is None:
            surf = build_surface(np.asarray(t.points, dtype=float))
        self._surfaces[t.id] = surf
        while len(self._surfaces) > 64:
            self._surfaces.pop(next(iter(self._surfaces)))
        return surf

    def add_prior_map(self, pm) -> None:
        """An earlier mission's submaps (:class:`~bathy_lc_ros.ingest.prior_map.PriorMap`) to close loops onto,
        before the first submap of this one; with learned matching each needs its features (cached or embedded
        here once)."""
        if self._submaps:
            raise ValueError("prior maps are added before the first submap")
        if self.config.matching.mode == "learned":
            for t in pm.submaps:
                self._features(t)
        self.prior.add_map(pm)

    def _register(self, s: Submap, t: Submap, m, n_matches: int, out: list[LoopClosure],
                  score: float = float("nan"), C_dr: np.ndarray | None = None,
                  max_sigma_m: float = float("inf"), extra_inits=()) -> None:
        t0 = time.perf_counter()
        within = C_dr is None  # within the mission (else onto a prior map, C_dr given)
        if within:  # the drift model, scaled by what the closures so far showed
            C_dr = self.track.relative_covariance(t.id, s.id) * self.stats.dr_sigma_scale ** 2
        surface = self._surface(t)
        self.stats._add("verification", time.perf_counter() - t0)
        before = dict(self._verifier.time_s)
        v = self._verifier.verify(s, t, m, n_matches, C_dr, surface, extra_inits)
        chained = None
        if v.closure is None and within and self.chain is not None:
            chained = self._verify_chained(s, t, m, n_matches, C_dr, surface, extra_inits)
            v = chained or v
        for k, dt in self._verifier.time_s.items():
            self.stats._add(k, dt - before.get(k, 0.0))
        self.last_verdicts.append(v)
        if v.closure is None:
            return self._reject(t.id, n_matches, v.status, v.rms_before, v.rms_after, score)
        if horizontal_sigma(v.closure.covariance) > max_sigma_m:
            return self._reject(t.id, n_matches, "degenerate", v.rms_before, v.rms_after, score)
        if chained is not None:
            self.stats.chain_closures += 1
        elif within and self.chain is not None and self._rigidly_plausible(s, t, v, C_dr):
            self.chain.add(t.id, s.id, v.closure.T_target_source, v.closure.covariance, t.travelled_m, s.travelled_m)
            self.stats.chain_leg_sigma_scale, self.stats.chain_refused_anchors = (self.chain.leg_sigma_scale,
                                                                                  self.chain.refused)
        out.append(v.closure)
        self.stats.closures += 1
        self.last_outcomes.append(CandidateOutcome(t.id, n_matches, "closure", v.closure.consistency_rms_before,
                                                   v.closure.consistency_rms_after, score))

    def _verify_chained(self, s: Submap, t: Submap, m, n_matches: int, C_dr: np.ndarray, surface: Surface,
                        extra_inits):
        """The pair verified again under the prior chained through a verified closure nearby (chain_prior), when
        there is one at most chain_max_sigma_fraction of DR's sigma ``C_dr``: its Verdict if that is a closure,
        else None."""
        cp = self.chain.prior(t.id, s.id, t.travelled_m, s.travelled_m)
        frac = self.config.verification.chain_max_sigma_fraction
        if cp is None or horizontal_sigma(cp.covariance) > frac * horizontal_sigma(C_dr):
            return None
        self.stats.chain_registrations += 1
        v = self._verifier.verify(s, t, m, n_matches, cp.covariance, surface, extra_inits,
                                  T_prior=cp.T_target_source, prior_origin="chain")
        if v.closure is None:
            return None
        # the chain narrows DR's prior, it does not replace it: a pose DR's own gate cannot explain means the closure
        # chained through is wrong (glacial+rand seed 6: an anchor 11 m / 3.5 deg off carried a chained closure 27 m
        # off, at 3.4 times DR's gate)
        centroid = v.best.fit.centroid if v.best is not None else None
        if min(self._verifier.dr_gate_d2(_T_dr(s, t), v.closure.T_target_source, C_dr, centroid)) > self._verifier.gate:
            self.stats.chain_dr_implausible += 1
            return None
        return v

    def _rigidly_plausible(self, s: Submap, t: Submap, v, C_dr: np.ndarray) -> bool:
        """A closure may anchor the chained prior (chain_prior) only inside DR's rigid gate: one that DR explains
        only with the distortion allowance leans on a distortion the data did not measure, and a chained prior carries
        its yaw error along the legs' lever arm (glacial+rand seed 6: two such anchors, 7.5 and 11.4 m off)."""
        ok = self._verifier.dr_gate_d2(_T_dr(s, t), v.closure.T_target_source, C_dr)[0] <= self._verifier.gate
        if not ok:
            self.stats.chain_unanchored += 1
        return ok

    def _learn_dr_scale(self, s: Submap, closures: list[LoopClosure]) -> None:
        """Each closure of ``s`` within the mission tells how far DR really was off (verification.dr_scale_learning)."""
        if self.dr_scale is None:
            return
        for lc in closures:
            t = self._submaps[lc.target_id]
            T_dr = _T_dr(s, t)
            self.dr_scale.add(se3_delta(T_dr, lc.T_target_source), self.track.relative_covariance(t.id, s.id))
        self.stats.dr_sigma_scale = self.dr_scale.sigma_scale

    def _demote(self, target_id: int) -> None:
        """A verified closure not kept (a stronger one of the same source was): its outcome becomes not_best."""
        k = max(i for i, o in enumerate(self.last_outcomes) if o.target_id == target_id and o.status == "closure")
        self.last_outcomes[k] = self.last_outcomes[k]._replace(status="not_best")
        self.stats.closures -= 1
        self.stats.rejected["not_best"] += 1

    def _reject(self, target_id: int, n: int, reason: str, before: float = float("nan"),
                after: float = float("nan"), score: float = float("nan")) -> None:
        self.stats.rejected[reason] += 1
        self.last_outcomes.append(CandidateOutcome(target_id, n, reason, before, after, score))

    # ------------------------------------------------------------------ API
    def add_submap(self, submap: Submap) -> list[LoopClosure]:
        """Embed (once), test against earlier submaps, index it; → the accepted loop closures (source = it)."""
        _check_submap(submap)
        if submap.id in self._submaps:
            raise ValueError(f"submap id {submap.id} was already added")
        if submap.id not in self.track:
            self.track.add(submap.id, submap.T_odom_submap, submap.travelled_m)
        cfg, st = self.config, self.stats
        st.last_time_s = dict.fromkeys(STAGES, 0.0)
        self.last_outcomes, self.last_verdicts = [], []
        t_start = time.perf_counter()
        learned = cfg.matching.mode == "learned"
        t0 = time.perf_counter()
        fs = self._features(submap) if learned else None
        st._add("embed", time.perf_counter() - t0)

        t0 = time.perf_counter()
        cand = self.candidates(submap)
        st._add("candidates", time.perf_counter() - t0)

        t0 = time.perf_counter()
        mc = cfg.matching
        accepted, few = [], []  # few: (matches, target id) below min_matches
        for tid in cand:
            t = self._submaps[tid]
            st.candidates_tested += 1
            if not learned:  # no front-end: GICP from DR decides (optionally gated by pair_score)
                score, ok = self.pair_score(submap, t) if self.pair_score is not None else (0.0, True)
                if ok:
                    accepted.append((score, tid, None))
                else:
                    self._reject(tid, 0, "low_pair_score", score=float(score))
                continue
            m = match_features(fs, t.features, submap.T_odom_submap, t.T_odom_submap, mc.weight_quantile,
                               mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check)
            if m.num_matches >= mc.min_matches:
                accepted.append((m.num_matches, tid, m))
            else:
                few.append((m.num_matches, tid))
        st.candidates_accepted += len(accepted)
        # in order of evidence: match count (or pair score), then the smaller DR distance (smaller DR uncertainty)
        xy = submap.T_odom_submap[:2, 3]
        dr_dist = lambda tid: float(np.hypot(*(self._submaps[tid].T_odom_submap[:2, 3] - xy)))
        accepted.sort(key=lambda a: (-a[0], dr_dist(a[1]), a[1]))
        few.sort(key=lambda a: (dr_dist(a[1]), a[1]))
        st._add("matching", time.perf_counter() - t0)

        closures: list[LoopClosure] = []
        self._register_ranked(submap, self._submaps, accepted, few, closures, learned=learned)
        self._learn_dr_scale(submap, closures)
        if self.prior.maps:
            closures += self._prior_closures(submap, fs)

        self._submaps[submap.id] = submap
        self._index.add(submap.id, submap.T_odom_submap[:2, 3])
        self._recent.append(submap.id)
        self._min_travelled = min(self._min_travelled, submap.travelled_m)
        st.submaps_added += 1
        st._add("total", time.perf_counter() - t_start)
        return closures

    def _register_ranked(self, s: Submap, targets: dict[int, Submap], accepted: list, few: list,
                         closures: list[LoopClosure], learned: bool = True, **kw) -> None:
        """Register ``accepted`` ((match count or pair score, target id, matches), best first) until enough verify
        (with ``prefer_strong``, while all that did are weak it goes on and keeps the strongest) or
        ``max_registrations`` were tried; when none verified, the first ``dr_fallback_registrations`` of the
        candidates not tried yet, nearest DR centre first (``few``: (match count, target id) below min_matches,
        registered by GICP from the prior alone; untried accepted ones keep their matches): what the descriptors
        ranked wrong or missed. The rest are rejected as not_best / too_few_matches. ``kw``: to :meth:`_register`."""
        mc = self.config.matching
        limit = mc.max_closures_per_source if mc.keep_multiple else 1
        weak = self.config.verification.weak_closure_sigma_m
        n0 = len(closures)
        pool = []  # not tried: (reason if rejected, match count or score, target id, matches)
        for k, (n, tid, m) in enumerate(accepted):
            n, score = (n, float("nan")) if learned else (0, float(n))
            found = closures[n0:]
            all_weak = all(horizontal_sigma(c.covariance) > weak for c in found)
            enough = len(found) >= limit and not (mc.prefer_strong and all_weak)
            if enough or k >= mc.max_registrations:
                pool.append(("not_best", n, score, tid, m))
                continue
            self._register(s, targets[tid], m, n, closures, score, **kw)
        if len(closures) - n0 > limit:  # all weak: the strongest stay
            found = sorted(closures[n0:], key=lambda c: horizontal_sigma(c.covariance))
            closures[n0:] = found[:limit]
            for lc in found[limit:]:
                self._demote(lc.target_id)
        pool += [("too_few_matches", n, float("nan"), tid, None) for n, tid in few]
        if learned and not closures and mc.dr_fallback_registrations > 0:
            xy = s.T_odom_submap[:2, 3]
            pool.sort(key=lambda c: (float(np.hypot(*(targets[c[3]].T_odom_submap[:2, 3] - xy))), c[3]))
            tried = 0
            for _reason, n, score, tid, m in pool[:mc.dr_fallback_registrations]:
                if closures:
                    break
                tried += 1
                self.stats.dr_fallback_registrations += 1
                self._register(s, targets[tid], m, n, closures, score, **kw)
            pool = pool[tried:]
        if mc.retarget_min_gain_m > 0 and limit == 1 and len(closures) - n0 == 1:
            self._retarget(s, targets, closures, pool, **kw)
        for reason, n, score, tid, _m in pool:
            self._reject(tid, n, reason, score=score)

    def _retarget(self, s: Submap, targets: dict[int, Submap], closures: list[LoopClosure], pool: list, **kw) -> None:
        """The closure found (closures[-1]) places ``s`` in its target's frame; chained through the DR between that
        target and an untried one of ``pool`` (near in travel: their relative DR is good), it predicts where ``s``
        lies in each. The one whose centre it predicts nearest, if by ``retarget_min_gain_m`` nearer than the
        closure's own, overlaps ``s`` more: it is registered too (its own hypotheses plus the chained pose) and the
        smaller horizontal sigma of the two stays. Its pool entry is removed (tried)."""
        mc = self.config.matching
        c = closures[-1]
        t = targets[c.target_id]
        best = None  # (predicted centre distance, pool index, T_target_source)
        for i, (_reason, _n, _score, tid, _m) in enumerate(pool):
            tp = targets[tid]
            if abs(tp.travelled_m - t.travelled_m) > mc.retarget_max_travel_m:
                continue
            T_tp_s = inv(tp.T_odom_submap) @ t.T_odom_submap @ c.T_target_source
            d = float(np.hypot(*T_tp_s[:2, 3]))
            if best is None or d < best[0]:
                best = (d, i, T_tp_s)
        if best is None or best[0] > float(np.hypot(*c.T_target_source[:2, 3])) - mc.retarget_min_gain_m:
            return
        _reason, n, score, tid, m = pool.pop(best[1])
        self.stats.retarget_registrations += 1
        k = len(closures)
        self._register(s, targets[tid], m, n, closures, score, extra_inits=[("chained", best[2])], **kw)
        if len(closures) > k:
            new = closures[-1]
            loser = c if horizontal_sigma(new.covariance) <= horizontal_sigma(c.covariance) else new
            del closures[k if loser is new else k - 1]
            self._demote(loser.target_id)

    def _prior_closures(self, s: Submap, fs) -> list[LoopClosure]:
        """Closures of ``s`` onto the prior maps: ``s`` placed in their frame by the relocalisation estimate
        (before it: DR, uncertain by the offset bound), candidates within its uncertainty, the same matching and
        verification as within the mission."""
        st, mc = self.stats, self.config.matching
        T_map_s, C = self.prior.predict(s)
        s_map = dataclasses.replace(s, T_odom_submap=T_map_s)  # shares points and features
        t0 = time.perf_counter()
        cand = self.prior.candidates(T_map_s, C, self.config.candidates)
        scored, few = [], []
        for tid in cand:
            t = self.prior.submaps[tid]
            st.prior_candidates_tested += 1
            if fs is None:
                scored.append((0, tid, None))
                continue
            m = match_features(fs, t.features, T_map_s, t.T_odom_submap, mc.weight_quantile, mc.descriptor_threshold,
                               mc.depth_gate_m, mc.cross_check)
            if m.num_matches >= mc.min_matches:
                scored.append((m.num_matches, tid, m))
            else:
                few.append((m.num_matches, tid))
        xy = T_map_s[:2, 3]
        dist = lambda tid: float(np.hypot(*(self.prior.submaps[tid].T_odom_submap[:2, 3] - xy)))  # noqa: E731
        scored.sort(key=lambda a: (-a[0], dist(a[1]), a[1]))
        few.sort(key=lambda a: (dist(a[1]), a[1]))
        st._add("matching", time.perf_counter() - t0)
        out: list[LoopClosure] = []
        self._register_ranked(s_map, self.prior.submaps, scored, few, out, C_dr=C,
                              max_sigma_m=self.prior.config.max_sigma_m)
        out = [dataclasses.replace(lc, target_map=self.prior.name_of(lc.target_id)) for lc in out]
        st.prior_closures += len(out)
        self.prior.closures_found(s, out)
        return out


def _T_dr(s: Submap, t: Submap) -> np.ndarray:
    """DR's relative pose T_target_source of a pair (odom frame)."""
    return inv(t.T_odom_submap) @ s.T_odom_submap


def _check_submap(s: Submap) -> None:
    P = np.asarray(s.points)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 10:
        raise ValueError(f"submap {s.id}: points must be (N >= 10, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"submap {s.id}: points contain NaN or inf")
    if not is_rigid(s.T_odom_submap, tol=1e-4):
        raise ValueError(f"submap {s.id}: T_odom_submap is not a finite rigid (4, 4) transform")
    if not np.isfinite(s.travelled_m):
        raise ValueError(f"submap {s.id}: travelled_m is not finite")

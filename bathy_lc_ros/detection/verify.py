"""Multi-hypothesis registration and verification of one candidate pair (source = newer submap, target = earlier).

Hypotheses: the distinct RANSAC poses from the learned matches and the DR relative pose, each refined by GICP;
when none of them verifies (and DR is uncertain enough to search), also the best peaks of a terrain-correlation
search over the DR uncertainty (shifts and turns), where DR is far off and the learned matches are wrong.
The accepted pose is the best-fitting one (point-to-plane fit cost, verification/fit.py) among those that converge
and pass the DR-uncertainty gate; it must then
1. fit better than DR does (``no_improvement``) over enough overlap (``too_few_overlap_cells``);
2. constrain at least one horizontal direction (``degenerate``); weak directions get an inflated covariance;
   and, with ``resolution_min_z`` > 0, fit worse beyond chance when moved a few metres along its weakest one
   (``unresolved``);
3. have no distinct alternative that fits nearly as well, i.e. within ``ambiguity_cost_ratio`` and not worse beyond
   chance (``ambiguity_min_z``) (``ambiguous``): the other hypotheses, plus GICP from
   the minima of the terrain-correlation landscape (periodic seabed: one wavelength away; along a crest); a
   weak closure (horizontal sigma above ``weak_closure_sigma_m``) or one found by a correlation search must
   beat every such minimum by ``weak_landscape_ratio``. When such an alternative fits better than the best
   hypothesis, it becomes the best and is verified in turn.
Everything is in submap frames: ``T_target_source`` maps source points into the target frame.
"""
from __future__ import annotations

import math
import time
from typing import Callable, NamedTuple

import numpy as np

from ..config.detection import DetectionConfig
from ..config.drift import DriftConfig
from ..geometry import inv, make_T, se3_delta, transform_points
from ..types import LoopClosure, Submap
from ..verification.drift import chi2_threshold, horizontal_sigma, mahalanobis2
from ..verification.fit import FitScore, fit_difference, fit_score
from ..verification.information import ConstraintInformation, constraint_information, model_error_covariance
from ..verification.landscape import correlation_search, local_minima, shift_landscape, turn_about
from ..verification.refine import refine_with_distortion, undistort
from ..verification.resolution import shift_resolution, weakest_horizontal_direction
from ..verification.surface import Surface, build_surface
from .consistency import pair_consistency
from .registration import GicpPair, PreparedClouds, Registration, ransac_hypotheses, rotation_angle_deg, svd_align


# a first verdict that a basin the learned and DR hypotheses missed could change: retried from correlation peaks
RETRY_WITH_CORRELATION = frozenset({"ransac_failed", "implausible_coarse", "gicp_not_converged", "dr_implausible",
                                    "too_few_overlap_cells", "no_improvement", "degenerate"})


class Hypothesis(NamedTuple):
    origin: str  # 'ransac<k>', 'dr', 'correlation<k>', 'landscape<k>', 'fine'; '<origin>+fine': its fine stage
    T_init: np.ndarray
    reg: Registration
    fit: FitScore
    dr_d2: float  # Mahalanobis^2 of the refined pose against the DR relative pose
    dr_d2_distorted: float = float("nan")  # the same with the rigid fit's distortion error (dr_gate_distortion)


class Verdict(NamedTuple):
    status: str  # 'closure' or a rejection reason
    closure: LoopClosure | None
    best: Hypothesis | None
    hypotheses: list[Hypothesis]
    info: ConstraintInformation | None
    rms_before: float = float("nan")
    rms_after: float = float("nan")
    rival: Hypothesis | None = None  # the alternative that made it ambiguous
    landscape_ratio: float = float("nan")  # best plausible distinct landscape minimum / the cost at the best pose


def _stands_out(d: np.ndarray, cov: np.ndarray | None, min_m2: float) -> bool:
    """Do the measured (shear, stretch) ``d`` differ from none by more than ``min_m2`` (Mahalanobis^2 under ``cov``,
    None = not observed)? ``min_m2`` 0: always."""
    if min_m2 <= 0:
        return True
    return cov is not None and mahalanobis2(d, cov) > min_m2


def _close(A: np.ndarray, B: np.ndarray, m: float = 1.0, deg: float = 1.0) -> bool:
    return bool(np.linalg.norm(A[:3, 3] - B[:3, 3]) < m and rotation_angle_deg(A, B) < deg)


def _searched_start(h: Hypothesis) -> bool:
    """A landscape hypothesis started from a turned landscape or refined at the fine radius (the ambiguity test's
    wider search)."""
    return h.origin.startswith("landscape_turned") or (h.origin.startswith("landscape") and h.origin.endswith("+fine"))


class PairVerifier:
    """``verify(source, target, matches, n_matches, C_dr, surface_t)`` → :class:`Verdict`; stage times added to
    ``time_s`` (a dict: coarse, gicp, verification)."""

    def __init__(self, cfg: DetectionConfig, time_s: dict | None = None, drift: DriftConfig | None = None):
        self.cfg = cfg
        v = cfg.verification
        self.gate = chi2_threshold(6, v.dr_gate_level)
        frac = (drift or DriftConfig()).horizontal_fraction
        self.distortion_sigmas = (max(v.distortion_prior_factor * frac, 1e-6),
                                  max(0.5 * v.distortion_prior_factor * frac, 1e-6))
        f = frac * v.distortion_factor
        # (sigma_trans, sigma_z, sigma_yaw_deg, sigma_roll_pitch_deg) at the overlap centroid
        self.model_error = (f * v.distortion_length_m, 0.1 * f * v.distortion_length_m, math.degrees(f),
                            0.1 * math.degrees(f))
        # the DR gate's distortion allowance, the same terms: the shear prior as a yaw, the stretch over the length
        shear, stretch = self.distortion_sigmas
        self._allowance = (stretch * v.distortion_length_m, 0.0, math.degrees(shear), 0.0)
        # a pose only that allowance let through carries it in its model error
        self._rigid_model_error = tuple(math.hypot(a, b) for a, b in zip(self.model_error, self._allowance))
        self.time_s = time_s if time_s is not None else {}
        self._pair, self._distorted = None, False  # per pair: GICP's prepared clouds, the gate in use
        self._pair_points = None  # per pair: the (source, target) submaps' points arrays
        self._fine_tried = (None, None)  # per pair: (a best pose, its fine stage: _fine_stage)
        self._clouds = PreparedClouds(cfg.registration)  # each submap prepared for GICP once, whatever the pairs

    def _t(self, key: str, t0: float) -> None:
        self.time_s[key] = self.time_s.get(key, 0.0) + time.perf_counter() - t0

    # ------------------------------------------------------------------ hypotheses
    def _coarse(self, s: Submap, t: Submap, m, T_prior: np.ndarray, prior_origin: str = "dr"
                ) -> tuple[list[tuple[str, np.ndarray]], str]:
        cfg, v = self.cfg, self.cfg.verification
        inits: list[tuple[str, np.ndarray]] = []
        status = "ransac_failed"
        if m is not None and m.num_matches >= 3:
            t0 = time.perf_counter()
            rng = np.random.default_rng([cfg.seed, s.id & 0xFFFFFFFF, t.id & 0xFFFFFFFF])
            Ks, Kt = s.features.keypoints[m.source_idx], t.features.keypoints[m.target_idx]
            for k, h in enumerate(ransac_hypotheses(Ks, Kt, cfg.registration, rng, v.ransac_hypotheses)):
                best = np.flatnonzero(h.inlier_mask)[: cfg.registration.svd_max_matches]  # the paper's SVD
                T = svd_align(Ks[best], Kt[best])
                if rotation_angle_deg(T, T_prior) > cfg.registration.max_rotation_from_prior_deg:
                    status = "implausible_coarse"
                    continue
                inits.append((f"ransac{k}", T))
            self._t("coarse", t0)
        if v.try_dr_prior:
            inits.append((prior_origin, T_prior))
        return inits, status

    def _refine(self, origin: str, T_init: np.ndarray, Ps: np.ndarray, Pt: np.ndarray, Pfit: np.ndarray,
                surface: Surface, T_prior: np.ndarray, C_dr: np.ndarray, max_corr_m: float | None = None) -> Hypothesis:
        """GICP from ``T_init`` (``max_corr_m``: its correspondence distance instead of the configured one)."""
        t0 = time.perf_counter()
        if self._pair is None:
            # the submaps' own arrays (set per pair: the cache's keys), or those given when called on its own
            src, tgt = self._pair_points if self._pair_points is not None else (Ps, Pt)
            self._pair = GicpPair.prepared(self._clouds.get(src), self._clouds.get(tgt), self.cfg.registration)
        reg = self._pair.align(T_init, max_corr_m, full=False)  # the fit is scored below
        # not converged = still moving after max_iterations (a stuck or mm-oscillating GICP already stopped as settled,
        # registration._sg_align_chunked): slow, or creeping along a weak direction; it settles, or it keeps moving
        if not reg.converged:
            more = self._pair.align(reg.T_target_source, max_corr_m, full=False)
            settled = _close(more.T_target_source, reg.T_target_source, 0.3, 0.3)
            reg = more._replace(converged=bool(more.converged or settled))
        self._t("gicp", t0)
        v = self.cfg.verification
        fit = fit_score(surface, Pfit, reg.T_target_source, v.fit_tau_m, v.fit_max_dist_m)
        return Hypothesis(origin, T_init, reg, fit, *self.dr_gate_d2(T_prior, reg.T_target_source, C_dr, fit.centroid))

    def dr_gate_d2(self, T_dr: np.ndarray, T_target_source: np.ndarray, C_dr: np.ndarray,
                   centroid: np.ndarray | None = None) -> tuple[float, float]:
        """Mahalanobis^2 of ``T_target_source`` against DR's relative pose ``T_dr`` under ``C_dr``: (rigid, with
        the distortion allowance at the overlap ``centroid`` (source frame)); the second is the first when
        dr_gate_distortion is off or there is no centroid. Compare with :attr:`gate`."""
        delta = se3_delta(T_dr, T_target_source)
        d2 = mahalanobis2(delta, C_dr)
        if not self.cfg.verification.dr_gate_distortion or centroid is None:
            return d2, d2
        return d2, mahalanobis2(delta, self._gate_cov(C_dr, np.asarray(centroid, dtype=float)))

    def _gate_at(self, C_dr: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """The DR gate's covariance in use for this pair (see :meth:`_plausible`)."""
        return self._gate_cov(C_dr, centroid) if self._distorted else C_dr

    def _plausible(self, h: Hypothesis) -> bool:
        """Inside the DR gate: DR's covariance alone, or with the distortion allowance once no hypothesis of the
        pair passed without it (``self._distorted``)."""
        return (h.dr_d2_distorted if self._distorted else h.dr_d2) <= self.gate

    def _gate_cov(self, C_dr: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """The DR gate's covariance with the distortion allowance, for a rigid fit whose overlap is centred at
        ``centroid`` (source frame): DR plus the shear as a yaw about the overlap and the stretch over it."""
        if not np.all(np.isfinite(centroid)):
            return C_dr
        return C_dr + model_error_covariance(centroid, *self._allowance)

    @staticmethod
    def _basin(origin: str) -> tuple[float, float]:
        """How close an initial pose must be to an earlier result to be skipped (m, deg): GICP from the DR pose
        or a correlation peak lands where a learned hypothesis converged when it starts within a few metres of it."""
        return (1.0, 1.0) if origin.startswith("ransac") else (3.0, 2.0)

    # ------------------------------------------------------------------ verification
    def verify(self, s: Submap, t: Submap, m, n_matches: int, C_dr: np.ndarray, surface: Surface,
               extra_inits: list[tuple[str, np.ndarray]] = (), T_prior: np.ndarray | None = None,
               prior_origin: str = "dr") -> Verdict:
        """``extra_inits``: more (origin, T_target_source) initial poses for GICP (a neighbour's closure, chained).
        ``T_prior``: the prior relative pose that ``C_dr`` is the covariance of, instead of DR's (a closure chained
        through a verified one, verification/chain.py); GICP starts from it as hypothesis ``prior_origin``."""
        v = self.cfg.verification
        if T_prior is None:
            T_prior = inv(t.T_odom_submap) @ s.T_odom_submap
        Ps, Pt = np.asarray(s.points, dtype=float), np.asarray(t.points, dtype=float)
        self._pair, self._distorted, self._pair_points = None, False, (s.points, t.points)
        self._fine_tried = (None, None)
        Pfit = Ps[::2]
        self._min_overlap = max(int(v.min_overlap_fraction * len(Pfit)), 12)
        # a second look under another prior (chained) after DR's rejected the pair: the best of more tries, so it
        # must overlap as much as a searched one (a small overlap's weak local fit, 5 m off on weak_nav seed 0)
        self._second_look = prior_origin != "dr"
        inits, coarse_status = self._coarse(s, t, m, T_prior, prior_origin)
        inits += list(extra_inits)
        hyps: list[Hypothesis] = []
        self._add(inits, hyps, Ps, Pt, Pfit, surface, T_prior, C_dr)
        verdict = self._decide(s, t, hyps, coarse_status, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface)
        if verdict.status in RETRY_WITH_CORRELATION and v.correlation_hypotheses > 0:
            n = len(hyps)
            self._add(self._correlation_inits(Ps, Pt, T_prior, C_dr), hyps, Ps, Pt, Pfit, surface, T_prior, C_dr)
            if len(hyps) > n:
                verdict = self._decide(s, t, hyps, verdict.status, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface)
        return verdict

    def _add(self, inits, hyps, Ps, Pt, Pfit, surface, T_prior, C_dr) -> None:
        """GICP from each initial pose not in the basin of an earlier hypothesis; appended to ``hyps``."""
        for origin, T0 in inits:
            if any(_close(T0, h.T_init) or _close(T0, h.reg.T_target_source, *self._basin(origin)) for h in hyps):
                continue  # the same basin: GICP would land where it did
            hyps.append(self._refine(origin, T0, Ps, Pt, Pfit, surface, T_prior, C_dr))

    def _correlation_inits(self, Ps, Pt, T_prior, C_dr) -> list[tuple[str, np.ndarray]]:
        """Initial poses from the terrain-correlation peaks over the DR uncertainty (within the DR gate)."""
        v = self.cfg.verification
        t0 = time.perf_counter()
        turn = min(v.correlation_max_yaw_deg, 3.0 * math.degrees(math.sqrt(max(C_dr[5, 5], 0.0))))
        if 3.0 * horizontal_sigma(C_dr) < self.cfg.registration.max_correspondence_distance_m and turn < 2.0:
            return []  # GICP from DR already starts within reach of every DR-plausible pose
        reach = self._reach(C_dr)
        n = int(math.ceil(turn / v.correlation_yaw_step_deg - 1e-9))
        yaws = v.correlation_yaw_step_deg * np.arange(-n, n + 1)
        gate = lambda T: mahalanobis2(se3_delta(T_prior, T), C_dr) <= self.gate  # noqa: E731
        peaks = correlation_search(Pt, Ps, T_prior, reach, yaws, v.landscape_cell_m, v.correlation_min_overlap,
                                   v.ambiguity_min_separation_m + 2.0, v.correlation_hypotheses, gate)
        self._t("coarse", t0)
        return [(f"correlation{k}", p.T_target_source) for k, p in enumerate(peaks)
                if p.contrast >= v.correlation_min_contrast]  # else no shift stands out: a flat bed

    def _reach(self, C_dr: np.ndarray) -> float:
        """Largest shift a terrain-correlation landscape searches: 3 DR sigmas + the separation, capped."""
        v = self.cfg.verification
        return min(v.landscape_max_shift_m, 3.0 * horizontal_sigma(C_dr) + v.ambiguity_min_separation_m)

    def _decide(self, s, t, hyps, coarse_status, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface) -> Verdict:
        """The best converged, DR-plausible hypothesis, then :meth:`_accept`; or why there is none."""
        if not hyps:
            return Verdict(coarse_status, None, None, [], None)
        t0 = time.perf_counter()
        # not converged = GICP still creeping (e.g. along a crest) after max_iterations: its fit still counts
        ok = [h for h in hyps if h.reg.num_inliers >= 6 and h.fit.overlap > 0]
        if not ok:
            self._t("verification", t0)
            return Verdict("gicp_not_converged", None, None, hyps, None)
        self._distorted = False
        plausible = [h for h in ok if self._plausible(h)]
        if not plausible and self.cfg.verification.dr_gate_distortion:
            # DR alone explains none: a rigid fit of two DR-distorted submaps may be off by the shear (a current);
            # from here on (the best and its rivals alike) the gate allows that
            self._distorted = True
            plausible = [h for h in ok if self._plausible(h)]
        if not plausible:
            self._t("verification", t0)
            return Verdict("dr_implausible", None, min(ok, key=lambda h: h.fit.cost), hyps, None)
        plausible = [h for h in plausible if h.reg.converged]  # a pose still creeping is a rival, not an answer
        if not plausible:
            self._t("verification", t0)
            return Verdict("gicp_not_converged", None, None, hyps, None)
        best = min(plausible, key=lambda h: h.fit.cost)
        verdict = self._accept(s, t, best, hyps, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface)
        for _ in range(2 if self.cfg.verification.correlation_hypotheses > 0 else 0):
            r = verdict.rival  # the ambiguity search found a basin that fits better: it is the answer to verify
            if (verdict.status != "ambiguous" or r is None or not r.reg.converged
                    or not r.fit.cost * self.cfg.verification.ambiguity_cost_ratio < verdict.best.fit.cost):
                break  # only clearly better: else the old best would make the new one ambiguous in turn
            best = r
            verdict = self._accept(s, t, best, hyps, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface)
        self._t("verification", t0)
        return verdict

    def _finer(self, best: Hypothesis, hyps, Ps, Pt, Pfit, surface, T_prior, C_dr) -> Hypothesis:
        """``best`` refined again by GICP with only close correspondences (coarse to fine), when that converges,
        passes the DR gate, overlaps enough and fits within ``fine_final_cost_ratio`` of it (appended to ``hyps``);
        else ``best``. The wide radius also pairs source points beyond the target's edge and pulls the source onto
        it: on weakly constraining seabed (glacial lineations, sand-wave crests) that pull carries the pose metres
        along the weak direction."""
        v = self.cfg.verification
        if v.fine_final_cost_ratio <= 0 or not self._fine_radius() or best.origin.endswith("+fine"):
            return best
        h = self._fine_stage(best, Ps, Pt, Pfit, surface, T_prior, C_dr)
        ok = (h.reg.converged and h.reg.num_inliers >= 6 and self._plausible(h) and h.fit.overlap >= self._min_overlap
              and h.fit.cost <= v.fine_final_cost_ratio * best.fit.cost)
        if not ok:
            return best
        hyps.append(h)
        return h

    def _polish(self, T_ref: np.ndarray, shear: float, stretch: float, Ps, Pt, surf_u: Surface,
                Pfit_u: np.ndarray) -> np.ndarray:
        """GICP between the undistorted submaps from the refinement's pose ``T_ref`` at :meth:`_fine_radius`; its
        pose where it converges and fits the undistorted surface no worse, else ``T_ref``."""
        v = self.cfg.verification
        src, tgt = self._pair_points if self._pair_points is not None else (Ps, Pt)
        pair = GicpPair(undistort(src, shear, stretch), undistort(tgt, shear, stretch), self.cfg.registration)
        reg = pair.align(T_ref, self._fine_radius(), full=False)
        if not reg.converged:
            return T_ref
        before = fit_score(surf_u, Pfit_u, T_ref, v.fit_tau_m, v.fit_max_dist_m)
        after = fit_score(surf_u, Pfit_u, reg.T_target_source, v.fit_tau_m, v.fit_max_dist_m)
        return reg.T_target_source if after.overlap >= 12 and after.cost <= before.cost else T_ref

    def _published_information(self, surf, Pfit, T_pub, dist, T_prior, C_dr):
        """The published pose's ConstraintInformation (None: too few residuals); its model error the rigid fit's
        where only the gate's distortion allowance let the pose through."""
        model_error = self.model_error
        if mahalanobis2(se3_delta(T_prior, T_pub), C_dr) > self.gate:
            model_error = self._rigid_model_error
        return self.information(surf, Pfit, T_pub, dist, model_error)

    def _fine_radius(self) -> float:
        """fine_correspondence_distance_m where the fine stage is on (0 < it < GICP's radius), else 0."""
        fine = self.cfg.verification.fine_correspondence_distance_m
        return fine if 0 < fine < self.cfg.registration.max_correspondence_distance_m else 0.0

    def _fine_stage(self, best: Hypothesis, Ps, Pt, Pfit, surface, T_prior, C_dr) -> Hypothesis:
        """GICP again from ``best`` at :meth:`_fine_radius` (origin '<origin>+fine'), once per best pose of a pair:
        :meth:`_finer` and the ambiguity test (:meth:`_rival`) share it."""
        tried, h = self._fine_tried
        if tried is not best:
            h = self._refine(f"{best.origin}+fine", best.reg.T_target_source, Ps, Pt, Pfit, surface, T_prior, C_dr,
                             self._fine_radius())
            self._fine_tried = (best, h)
        return h

    def _accept(self, s, t, best, hyps, n_matches, T_prior, C_dr, Ps, Pt, Pfit, surface) -> Verdict:
        cfg, v, cc = self.cfg, self.cfg.verification, self.cfg.consistency
        best = self._finer(best, hyps, Ps, Pt, Pfit, surface, T_prior, C_dr)
        T = best.reg.T_target_source
        searched = best.origin.startswith(("correlation", "landscape"))  # the best of many peaks
        min_overlap = self._min_overlap
        if searched or self._second_look:
            min_overlap = max(min_overlap, v.correlation_min_fit_overlap * len(Pfit))
        if best.fit.overlap < min_overlap:
            return Verdict("too_few_overlap_cells", None, best, hyps, None)
        T_dr = inv(t.T_odom_submap) @ s.T_odom_submap  # better than DR, whatever the prior (a chained one: DR + a
        before = fit_score(surface, Pfit, T_dr, v.fit_tau_m, v.fit_max_dist_m)  # closure, often right already)
        if cc.require_improvement and before.overlap >= self._min_overlap and not best.fit.cost < before.cost:
            return Verdict("no_improvement", None, best, hyps, None, before.rms, best.fit.rms)
        T_pub, surf_pub, Pfit_pub, dist = T, surface, Pfit, None
        distortion = distortion_cov = None
        if v.distortion_refine:
            t0 = time.perf_counter()
            rf = refine_with_distortion(surface.points, surface.normals, Pfit, T, sigma_shear=self.distortion_sigmas[0],
                                        sigma_stretch=self.distortion_sigmas[1], tau=v.fit_tau_m,
                                        max_dist=v.fit_max_dist_m, sigma_n=max(best.fit.rms, 0.02))
            k = v.distortion_max_sigmas
            within_prior = (abs(rf.shear) <= k * self.distortion_sigmas[0]
                            and abs(rf.stretch) <= k * self.distortion_sigmas[1])  # else it fits something else
            measured = np.array([rf.shear, rf.stretch])
            measured_cov = None if rf.distortion_cov is None else rf.distortion_cov * v.distortion_sigma_scale ** 2
            valid = rf.inliers >= 12 and np.isfinite(rf.rms) and rf.rms <= 1.05 * best.fit.rms and within_prior
            if valid and measured_cov is not None:  # a measurement of the DR bias for the back-end, even where the
                distortion, distortion_cov = measured, measured_cov  # pose stays rigid: near zero, it informs too
            if valid and _stands_out(measured, measured_cov, v.distortion_min_mahalanobis2):
                T_ref = rf.T_target_source
                surf_u = build_surface(undistort(surface.points, rf.shear, rf.stretch))
                Pfit_u = undistort(Pfit, rf.shear, rf.stretch)
                if v.distortion_polish and self._fine_radius():
                    T_ref = self._polish(T_ref, rf.shear, rf.stretch, Ps, Pt, surf_u, Pfit_u)
                if mahalanobis2(se3_delta(T_prior, T_ref), self._gate_cov(C_dr, best.fit.centroid)) <= self.gate:
                    T_pub, dist, surf_pub, Pfit_pub = T_ref, self.distortion_sigmas, surf_u, Pfit_u
                else:  # the distorted pose DR cannot explain: no measurement of its bias either
                    distortion = distortion_cov = None
            self._t("refine", t0)
        info = self._published_information(surf_pub, Pfit_pub, T_pub, dist, T_prior, C_dr)
        if info is not None and dist is not None and info.horizontal_sigmas_m[1] > v.weak_closure_sigma_m:
            # a weak closure: a seabed that cannot pin the pose to weak_closure_sigma_m cannot pin a shear and a
            # stretch either, and those two more unknowns slide it along the weak direction (trench seed 0: 0.39 m
            # -> 5.85 m off, a 3.3-sigma shear): the rigid pose is published; the back-end still gets the (shear,
            # stretch) with their data covariance, as where they do not stand out
            T_pub, surf_pub, Pfit_pub, dist = T, surface, Pfit, None
            info = self._published_information(surface, Pfit, T, None, T_prior, C_dr)
        if info is None:
            return Verdict("too_few_overlap_cells", None, best, hyps, None)
        if self.degenerate(info):
            return Verdict("degenerate", None, best, hyps, info, before.rms, best.fit.rms)
        if self.unresolved(t, surf_pub, Pfit_pub, T_pub, info):
            return Verdict("unresolved", None, best, hyps, info, before.rms, best.fit.rms)
        if v.ambiguity:
            rival, land_ratio = self._rival(best, hyps, info, T_prior, C_dr, Ps, Pt, Pfit, surface)
            if self.ambiguous(info, rival, land_ratio, strict=searched):
                return Verdict("ambiguous", None, best, hyps, info, before.rms, best.fit.rms, rival, land_ratio)
        else:
            land_ratio = float("nan")
        A = transform_points(t.T_odom_submap, Pt)  # the reported consistency measure, for the message
        c_before = pair_consistency(A, transform_points(s.T_odom_submap, Ps), cc)
        c_after = pair_consistency(A, transform_points(t.T_odom_submap @ T_pub, Ps), cc)
        # the learned coarse pose (RANSAC + SVD) when there was one, even if GICP from DR fitted best
        root = next((h for h in hyps if h.origin == best.origin.removesuffix("+fine")), best)  # before its fine stage
        coarse = root.T_init if root.origin.startswith("ransac") else next(
            (h.T_init for h in hyps if h.origin.startswith("ransac")), root.T_init)
        lc = LoopClosure(source_id=s.id, target_id=t.id, source_stamp_ns=s.stamp_ns, target_stamp_ns=t.stamp_ns,
                         T_target_source=T_pub, covariance=info.covariance, num_matches=n_matches,
                         consistency_rms_before=c_before.rms, consistency_rms_after=c_after.rms,
                         T_target_source_coarse=coarse, distortion=distortion,
                         distortion_covariance=distortion_cov)
        return Verdict("closure", lc, best, hyps, info, before.rms, best.fit.rms, None, land_ratio)

    def information(self, surface: Surface, Pfit: np.ndarray, T_target_source: np.ndarray,
                    distortion_sigmas: tuple[float, float] | None = None,
                    model_error: tuple[float, float, float, float] | None = None) -> ConstraintInformation | None:
        """The published covariance and degeneracy of a registration at ``T_target_source`` (None: too few
        residuals); ``Pfit``: the source points fitted (every other one); ``model_error``: instead of the default
        (sigma_trans, sigma_z, sigma_yaw_deg, sigma_rp_deg) at the overlap centroid."""
        v, rc = self.cfg.verification, self.cfg.registration
        return constraint_information(surface, Pfit, T_target_source, max_dist=v.fit_max_dist_m, tau=v.fit_tau_m,
                                      scale=v.covariance_scale, min_effective_slope=v.min_effective_slope,
                                      inflate_sigma_m=v.inflate_sigma_m, weak_sigma_scale=v.weak_sigma_scale,
                                      inflate_below_slope=v.inflate_below_slope,
                                      weak_ramp_slope=v.weak_ramp_slope, floor_trans_m=rc.cov_floor_trans_m,
                                      floor_rot_deg=rc.cov_floor_rot_deg, model_error=model_error or self.model_error,
                                      distortion_sigmas=distortion_sigmas, cluster_m=v.cluster_m,
                                      info_k=v.information_normals_k)

    def unresolved(self, t: Submap | None, surface: Surface, Pfit: np.ndarray, T_target_source: np.ndarray,
                   info: ConstraintInformation) -> bool:
        """A valley: moved level along its weakest horizontal direction by each of ``resolution_shifts_m`` both ways,
        the pose never fits worse beyond chance (``resolution_min_z``), while across it it does
        (verification/resolution.py). Lineations or crests that pin one direction can then carry the other metres
        off; a plateau (neither resolved: flat, noisy seabed) is the weak-relief covariance's case. False with the
        test off. ``t``: the target submap (its frame's tilt)."""
        v = self.cfg.verification
        if v.resolution_min_z <= 0 or info.data_covariance is None:
            return False
        up = None if t is None else np.asarray(t.T_odom_submap, dtype=float)[2, :3]
        u = weakest_horizontal_direction(info.data_covariance)
        args = (v.resolution_shifts_m, v.resolution_min_z, v.fit_tau_m, v.fit_max_dist_m, v.cluster_m, up)
        if math.isfinite(shift_resolution(surface, Pfit, T_target_source, u, *args).resolved_m):
            return False
        return math.isfinite(shift_resolution(surface, Pfit, T_target_source, np.array([-u[1], u[0]]),
                                              *args).resolved_m)

    def degenerate(self, info: ConstraintInformation) -> bool:
        """Too weak to publish: a horizontal sigma above max_horizontal_sigma_m or a yaw sigma above
        max_yaw_sigma_deg."""
        v = self.cfg.verification
        return bool(info.horizontal_sigmas_m[1] > v.max_horizontal_sigma_m
                    or math.degrees(math.sqrt(info.covariance[5, 5])) > v.max_yaw_sigma_deg)

    def ambiguous(self, info: ConstraintInformation, rival: Hypothesis | None, land_ratio: float,
                  strict: bool = False) -> bool:
        """A distinct alternative fits nearly as well, a landscape minimum is within landscape_ambiguity_ratio, or
        the closure is weak (or ``strict``: found by a terrain-correlation search, the best of many peaks) and one is
        within weak_landscape_ratio (``land_ratio`` nan: not searched, passes)."""
        v = self.cfg.verification
        weak = strict or info.horizontal_sigmas_m[1] > v.weak_closure_sigma_m
        return bool(rival is not None or land_ratio <= v.landscape_ambiguity_ratio
                    or (weak and land_ratio < v.weak_landscape_ratio))

    def ambiguity_at(self, s: Submap, t: Submap, T_target_source: np.ndarray, info: ConstraintInformation,
                     C_dr: np.ndarray, surface: Surface) -> bool:
        """Would a closure at ``T_target_source`` (e.g. the true pose) be ambiguous? The landscape part of the
        ambiguity test without a front-end's hypotheses and without refining the landscape minima by GICP
        (cheaper, and a little more lenient: evaluation/registrability.py)."""
        v = self.cfg.verification
        if not v.ambiguity:
            return False
        Ps, Pt = np.asarray(s.points, dtype=float), np.asarray(t.points, dtype=float)
        Pfit = Ps[::2]
        self._pair, self._min_overlap, self._distorted = None, max(int(v.min_overlap_fraction * len(Pfit)), 12), False
        self._pair_points = (s.points, t.points)
        T_prior = inv(t.T_odom_submap) @ s.T_odom_submap
        T = np.asarray(T_target_source, dtype=float)
        fit = fit_score(surface, Pfit, T, v.fit_tau_m, v.fit_max_dist_m)
        reg = Registration(T, True, 1.0, fit.rms, fit.overlap, 0, np.eye(6), np.eye(6))
        best = Hypothesis("given", T, reg, fit, mahalanobis2(se3_delta(T_prior, T), C_dr))
        _rival, land_ratio = self._rival(best, [best], info, T_prior, C_dr, Ps, Pt, Pfit, surface, refine=False)
        return self.ambiguous(info, None, land_ratio)

    def _distinct(self, best: Hypothesis, other: np.ndarray, info: ConstraintInformation) -> bool:
        T = best.reg.T_target_source
        far = np.linalg.norm(other[:3, 3] - T[:3, 3]) >= self.cfg.verification.ambiguity_min_separation_m \
            or rotation_angle_deg(other, T) >= 2.0
        return far and mahalanobis2(se3_delta(T, other), info.covariance) > self.gate

    def _rival(self, best, hyps, info, T_prior, C_dr, Ps, Pt, Pfit, surface, refine: bool = True
               ) -> tuple[Hypothesis | None, float]:
        """The best distinct, DR-plausible alternative fitting within ambiguity_cost_ratio of ``best`` (None if
        none), and the landscape's best such minimum relative to the cost at ``best`` (nan: none searched);
        ``refine``: GICP from those minima too."""
        v = self.cfg.verification
        limit = best.fit.cost * v.ambiguity_cost_ratio
        min_overlap = 0.5 * min(self._min_overlap, best.fit.overlap)  # a shifted pose overlaps less
        land_ratio = float("nan")

        def candidate(h: Hypothesis) -> bool:  # a converged-enough, DR-plausible pose distinct from the best
            return (h.reg.num_inliers >= 6 and self._plausible(h) and h.fit.overlap >= min_overlap
                    and self._distinct(best, h.reg.T_target_source, info))

        pool = [h for h in hyps if h is not best and candidate(h)]
        if v.landscape_alternatives > 0:
            starts, land_ratio = self._landscape_starts(best, info, T_prior, C_dr, Ps, Pt, turns=refine)
            # also at the fine radius: along sand-wave crests the wide one's pull onto the target's edges carries
            # a start in another basin back onto the best pose, where it is no rival
            radii = [("", None)] + ([("+fine", self._fine_radius())] if v.landscape_fine_refine
                                    and self._fine_radius() else [])
            for k, (T0, turned) in enumerate(starts if refine else []):
                if any(_close(T0, h.reg.T_target_source, 2.0, 2.0) for h in pool):
                    continue
                for tag, radius in radii:
                    h = self._refine(f"landscape{'_turned' if turned else ''}{k}{tag}", T0, Ps, Pt, Pfit, surface,
                                     T_prior, C_dr, radius)
                    if candidate(h):
                        pool.append(h)
                    hyps.append(h)
        if refine and self._fine_radius() and not best.origin.endswith("+fine"):
            # GICP's wide correspondence radius pulls the source onto the target's edges (more overlap), and on
            # weakly constraining seabed (along sand-wave crests) that pull can carry it metres off; a pose that
            # does not hold once only close points pair up has a rival where it goes
            h = self._fine_stage(best, Ps, Pt, Pfit, surface, T_prior, C_dr)._replace(origin="fine")
            if candidate(h):
                pool.append(h)
            hyps.append(h)
        searched = best.fit.cost * v.searched_rival_cost_ratio  # the many turned / fine starts: more chance fits
        rivals = [h for h in pool if h.fit.cost <= (searched if _searched_start(h) else limit)
                  and not self._worse_beyond_chance(best, h, Pfit, surface)]
        return (min(rivals, key=lambda h: h.fit.cost) if rivals else None), land_ratio

    def _landscape_starts(self, best: Hypothesis, info, T_prior, C_dr, Ps, Pt, turns: bool = True
                          ) -> tuple[list[tuple[np.ndarray, bool]], float]:
        """GICP starts for the ambiguity test, (pose, turned): the distinct, DR-plausible minima of the terrain-
        correlation landscape around ``best`` (at its yaw, then the best of those turned about the overlap by
        landscape_turns_deg, landscape_alternatives of each), and the best such minimum at its yaw relative to the
        cost at ``best`` (nan: not searched, inf: none); ``turns`` False: its yaw only (no starts wanted)."""
        v = self.cfg.verification
        T = best.reg.T_target_source
        reach = self._reach(C_dr)
        if reach <= v.ambiguity_min_separation_m:
            return [], float("nan")
        B = transform_points(T, Ps)
        c = B[:, :2].mean(0)
        gate_cov = self._gate_at(C_dr, best.fit.centroid)
        starts, land_ratio, c0 = [], float("inf"), float("nan")
        turned: list[tuple[float, np.ndarray]] = []
        for yaw in (0.0, *(v.landscape_turns_deg if turns else ())):
            T_z = turn_about(c, yaw)  # about the overlap
            T_turn = T_z @ T
            land = shift_landscape(Pt, transform_points(T_z, B), v.landscape_cell_m, reach)
            if yaw == 0.0:
                c0 = land.cost[len(land.shifts_y) // 2, len(land.shifts_x) // 2]
                if not np.isfinite(c0):
                    return [], float("inf")

            def plausible(d, T_turn=T_turn):
                Td = make_T(t=[d[0], d[1], 0.0]) @ T_turn
                return (mahalanobis2(se3_delta(T_prior, Td), gate_cov) <= self.gate
                        and self._distinct(best, Td, info))

            alts = local_minima(land, v.ambiguity_min_separation_m if yaw == 0.0 else 0.0, 3.0 * c0 + 1e-3,
                                limit=v.landscape_alternatives, plausible=plausible)
            if yaw == 0.0:
                land_ratio = alts[0].cost / max(c0, 1e-9) if alts else float("inf")
                starts += [(make_T(t=[a.shift[0], a.shift[1], 0.0]) @ T, False) for a in alts]
            else:
                turned += [(a.cost, make_T(t=[a.shift[0], a.shift[1], 0.0]) @ T_turn) for a in alts]
        turned.sort(key=lambda ct: ct[0])
        n = len(starts) + v.landscape_alternatives
        for _, T0 in turned:  # the best turned basins not already started from
            if len(starts) >= n:
                break
            if not any(_close(T0, S, 2.0, 2.0) for S, _ in starts):
                starts.append((T0, True))
        return starts, land_ratio

    def _worse_beyond_chance(self, best: Hypothesis, other: Hypothesis, Pfit: np.ndarray, surface: Surface) -> bool:
        """``other`` fits worse than ``best`` by at least ambiguity_min_z cluster-robust standard errors over the
        points both overlap (never when it fits better, or when ambiguity_min_z is 0)."""
        v = self.cfg.verification
        if v.ambiguity_min_z <= 0 or not other.fit.cost > best.fit.cost:
            return False
        d = fit_difference(surface, Pfit, best.reg.T_target_source, other.reg.T_target_source, v.fit_tau_m,
                           v.fit_max_dist_m, v.cluster_m)
        return bool(d.n >= self._min_overlap and d.z >= v.ambiguity_min_z)

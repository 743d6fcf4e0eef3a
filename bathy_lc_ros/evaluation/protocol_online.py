"""Online protocol: the `process` pipeline (OfflinePipeline) over the whole mission, judged with ground truth.

Methods (each a whole pipeline: candidates → detection → registration → verification → back-end): ``ours`` (the
learned front-end), ``dr_gicp`` (``detection.matching.mode`` none: no network; every candidate, nearest DR
centre first, registered by GICP from DR and verified, no correlation search) and ``pss`` (the same, candidates gated by the Jung et
al. 2025 structural similarity, highest score first).

- Closures: correct when T_target_source is within ``online.tolerance_m`` / ``online.tolerance_deg`` of the truth
  ``inv(T_true(target stamp)) @ T_true(source stamp)``. Precision over the detector's closures (and over those
  the back-end accepted); recall over source submaps that truly overlap (GT overlap fraction >=
  ``overlap.positive_min_fraction``) an earlier submap the detector may test, i.e. not excluded by its temporal
  exclusion (last ``exclude_last_k`` submaps, less than ``exclude_travel_m`` of DR travel ago).
- Each closure also against its *rigid truth* (evaluation/rigid_truth.py, from the run's DR and the GT): the best
  rigid pose of the truly placed points. A closure within tolerance of it but not of the anchors' truth is off by
  DR's distortion within the submaps, not by its registration (``rigid_truth`` in the summary).
- Relative pose errors after the coarse SVD (``LoopClosure.T_target_source_coarse``) and after GICP.
- ATE (anchored at the first pose) of DR and of the corrected trajectory against GT (poses within the ground
  truth's span), and the trajectory RPE over ``online.rpe_distance_m`` of travel (submap poses).
- A detection-level precision-recall curve over the minimum-match threshold (ours) or the pair score (pss) from
  one run: the detector's ``last_outcomes`` (num_matches / score of every candidate) are recorded by a wrapper
  around ``LoopClosureDetector.add_submap``; at threshold k a source is predicted when its best candidate reaches
  k (ties: lowest target id, as the detector), correct when that candidate truly overlaps it. dr_gicp has no
  score (no curve).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..config.evaluation import EvaluationConfig
from ..detection.detector import CandidateOutcome
from ..geometry import inv
from ..pipeline import OfflinePipeline, PipelineResult
from ..types import LoopClosure, Submap, SubmapFeatures
from .ground_truth import GroundTruth, overlap_fraction, place, read_ground_truth
from .metrics import ate, precision_recall_curve, relative_pose_error, rpe, summarize
from .protocol_paper.runner import consistency_of
from .rigid_truth import rigid_truth

log = logging.getLogger(__name__)


class RecordingPipeline(OfflinePipeline):
    """OfflinePipeline that records, per new submap, the detector's candidate outcomes and raw closures.
    ``pair_score``: given to the detector (matching.mode none: it gates the candidates)."""

    def __init__(self, *args, pair_score=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.outcomes: dict[int, list[CandidateOutcome]] = {}
        self.detected: list[LoopClosure] = []
        self.pair_score = pair_score

    def _wrap(self, detector) -> None:
        if getattr(detector, "_evaluation_wrapped", False):
            return
        if self.pair_score is not None:
            detector.pair_score = self.pair_score  # before its first submap
        original = detector.add_submap

        def add_submap(submap: Submap) -> list[LoopClosure]:
            out = original(submap)
            self.outcomes[submap.id] = list(detector.last_outcomes)
            self.detected.extend(out)
            return out

        detector.add_submap = add_submap
        detector._evaluation_wrapped = True

    def _on_submap(self, sm, detector, *args, **kwargs):
        self._wrap(detector)
        return super()._on_submap(sm, detector, *args, **kwargs)


@dataclass
class ClosureEval:
    source_id: int
    target_id: int
    num_matches: int
    accepted_by_backend: bool
    correct: bool
    true_overlap: float
    err_dr: tuple[float, float]  # (m, deg) of the DR prior
    err_coarse: tuple[float, float]
    err_fine: tuple[float, float]
    rms_before: float
    rms_after: float
    rms_gt: float = float("nan")  # consistency at the true relative pose (the metric's floor)
    nees: float = float("nan")  # normalised estimation error squared of the published pose and covariance
    err_rigid: tuple[float, float] = (float("nan"), float("nan"))  # (m, deg) to the rigid truth (rigid_truth.py)
    rigid_off_anchors: float = float("nan")  # m between the rigid truth and the anchors' truth (DR's distortion)


@dataclass
class OnlineResult:
    pipeline: PipelineResult
    gt: GroundTruth
    closures: list[ClosureEval]
    outcomes: dict[int, list[CandidateOutcome]]
    overlap: dict[tuple[int, int], float]  # (source, target) GT overlap of eligible pairs near each other
    positive_sources: list[int]
    summary: dict = field(default_factory=dict)
    method: str = "ours"


def eligible(order_s: int, order_t: int, travel_s: float, travel_t: float, cand_cfg) -> bool:
    """The detector's temporal exclusion: may source (added at position order_s) test target (order_t)?"""
    if order_t >= order_s:
        return False
    if cand_cfg.exclude_last_k > 0 and order_s - order_t <= cand_cfg.exclude_last_k:
        return False
    return travel_s - travel_t >= cand_cfg.exclude_travel_m


def true_overlaps(submaps: list[Submap], gt: GroundTruth, cfg: EvaluationConfig) -> dict[tuple[int, int], float]:
    """GT overlap fraction of every eligible (source, target) pair whose GT centres are within 2 radii."""
    cand = cfg.pipeline.detection.candidates
    R = cfg.pipeline.submaps.radius_m
    T = gt.at([s.stamp_ns for s in submaps]) if submaps else np.zeros((0, 4, 4))
    world = [place(s, T[k]) for k, s in enumerate(submaps)]
    trees: dict[int, cKDTree] = {}
    out: dict[tuple[int, int], float] = {}
    xy = T[:, :2, 3]
    for a, s in enumerate(submaps):
        near = np.flatnonzero(np.linalg.norm(xy[:a] - xy[a], axis=1) <= 2 * R) if a else []
        for b in near:
            t = submaps[b]
            if not eligible(a, int(b), s.travelled_m, t.travelled_m, cand):
                continue
            if b not in trees:
                trees[int(b)] = cKDTree(world[b])
            out[(s.id, t.id)] = overlap_fraction(world[a], world[b], cfg.overlap.distance_m, trees[int(b)])
    return out


def evaluate_online(res: PipelineResult, gt: GroundTruth, cfg: EvaluationConfig,
                    outcomes: dict[int, list[CandidateOutcome]], detected: list[LoopClosure] | None = None,
                    method: str = "ours", extra: dict | None = None) -> OnlineResult:
    """Judge a pipeline run with ground truth (see the module docstring); with the run's DR (``res.dr``) each
    closure also against its rigid truth (evaluation/rigid_truth.py)."""
    oc = cfg.online
    by_id = {s.id: s for s in res.submaps}
    overlap = true_overlaps(res.submaps, gt, cfg)
    thr = cfg.overlap.positive_min_fraction
    pos_sources = sorted({s for (s, _t), f in overlap.items() if f >= thr})
    accepted = {(lc.source_id, lc.target_id) for lc in res.closures}
    detected = list(detected) if detected is not None else list(res.closures)
    evals = []
    for lc in detected:
        s, t = by_id.get(lc.source_id), by_id.get(lc.target_id)
        if s is None or t is None:
            continue
        T_true = gt.relative(t.stamp_ns, s.stamp_ns)
        T_prior = inv(t.T_odom_submap) @ s.T_odom_submap
        e_f = relative_pose_error(lc.T_target_source, T_true)
        e_c = relative_pose_error(lc.T_target_source_coarse, T_true) if lc.T_target_source_coarse is not None \
            else (float("nan"), float("nan"))
        ov = overlap.get((s.id, t.id))
        if ov is None:
            ov = overlap_fraction(place(s, gt.pose(s.stamp_ns)), place(t, gt.pose(t.stamp_ns)), cfg.overlap.distance_m)
        e_r, off = (float("nan"), float("nan")), float("nan")
        if res.dr is not None:
            try:
                T_rigid = rigid_truth(s, t, res.dr, gt.traj, cfg.overlap.distance_m).T_target_source
                e_r, off = relative_pose_error(lc.T_target_source, T_rigid), relative_pose_error(T_rigid, T_true)[0]
            except ValueError:  # no true overlap to fit: stays nan
                pass
        evals.append(ClosureEval(s.id, t.id, int(lc.num_matches), (s.id, t.id) in accepted,
                                 e_f[0] <= oc.tolerance_m and e_f[1] <= oc.tolerance_deg, float(ov),
                                 relative_pose_error(T_prior, T_true), e_c, e_f, float(lc.consistency_rms_before),
                                 float(lc.consistency_rms_after),
                                 consistency_of(s, t, T_true, cfg.pipeline.detection.consistency),
                                 nees(lc.T_target_source, lc.covariance, T_true), e_r, off))
    out = OnlineResult(res, gt, evals, outcomes, overlap, pos_sources, method=method)
    out.summary = summarize_online(out, cfg)
    out.summary.update(extra or {})
    return out


def nees(T_est: np.ndarray, cov: np.ndarray, T_true: np.ndarray) -> float:
    """delta^T cov^-1 delta, delta = the truth as a right perturbation of the estimate (x y z rotX rotY rotZ, source
    frame, the covariance's convention); a consistent 6-DoF estimator averages 6."""
    from ..geometry import se3_delta
    from ..verification.drift import mahalanobis2

    return mahalanobis2(se3_delta(T_est, T_true), np.asarray(cov, dtype=float))


def _closure_stats(evals: list[ClosureEval], n_pos_sources: int, pos_sources: set[int]) -> dict:
    correct = [e for e in evals if e.correct]
    found = {e.source_id for e in correct} & pos_sources
    return {"closures": len(evals), "correct": len(correct),
            "precision": len(correct) / len(evals) if evals else float("nan"),
            "recall": len(found) / n_pos_sources if n_pos_sources else float("nan"),
            "sources_found": len(found)}


def _rigid_stats(kept: list[ClosureEval], cfg: EvaluationConfig) -> dict:
    """Kept closures judged against their rigid truth: within the tolerance of it, and of those outside the
    tolerance of the anchors' truth, how many are within it of the rigid truth (off by DR's distortion only)."""
    oc = cfg.online
    judged = [e for e in kept if np.isfinite(e.err_rigid[0])]
    near = [e for e in judged if e.err_rigid[0] <= oc.tolerance_m and e.err_rigid[1] <= oc.tolerance_deg]
    return {"judged": len(judged), "correct": len(near), "anchors_off_only": sum(not e.correct for e in near),
            "off_anchors_m": summarize([e.rigid_off_anchors for e in judged])}


def pr_curve_from_outcomes(outcomes: dict[int, list[CandidateOutcome]], overlap: dict[tuple[int, int], float],
                           positive_sources: list[int], min_overlap: float, max_threshold: int, key: str = "matches"):
    """Detection PR curve over the min-match threshold (one point per threshold 1..max_threshold), or with
    ``key='score'`` over the candidates' pair score (thresholds 0, 0.05, ..., 6)."""
    scores, correct = [], []

    def value(o):
        return float(o.num_matches) if key == "matches" else float(getattr(o, "score", float("nan")))
    for sid, outs in sorted(outcomes.items()):
        outs = [o for o in outs if np.isfinite(value(o))]
        if not outs:
            continue
        best = sorted(outs, key=lambda o: (-value(o), o.target_id))[0]
        scores.append(value(best))
        correct.append(overlap.get((sid, best.target_id), 0.0) >= min_overlap)
    th = range(1, max_threshold + 1) if key == "matches" else np.round(np.arange(0.0, 6.0001, 0.05), 2)
    return precision_recall_curve(scores, correct, len(positive_sources), th)


def summarize_online(r: OnlineResult, cfg: EvaluationConfig) -> dict:
    res, gt = r.pipeline, r.gt
    pos = set(r.positive_sources)
    ok = [e for e in r.closures if e.correct]

    def errs(es, which):
        return {"m": summarize([getattr(e, which)[0] for e in es]), "deg": summarize([getattr(e, which)[1] for e in es])}

    g0, g1 = int(gt.traj.stamps_ns[0]), int(gt.traj.stamps_ns[-1])
    tol = int(cfg.ground_truth.max_outside_s * 1e9)

    def traj_ate(tr):  # the poses within the ground truth's span
        if tr is None or not len(tr):
            return None
        st = np.asarray(tr.stamps_ns, dtype=np.int64)
        k = (st >= g0 - tol) & (st <= g1 + tol)
        return ate(np.asarray(tr.poses)[k], gt.at(st[k])) if k.any() else None

    ate_dr, ate_cor = traj_ate(res.dr), traj_ate(res.corrected)
    sub_ids = [s.id for s in res.submaps if s.id in res.submap_poses_map]
    ate_sub = rpe_sub = None
    if sub_ids:
        by_id = {s.id: s for s in res.submaps}
        G = gt.at([by_id[i].stamp_ns for i in sub_ids])
        D = np.array([by_id[i].T_odom_submap for i in sub_ids])
        C = np.array([res.submap_poses_map[i] for i in sub_ids])
        travel = [by_id[i].travelled_m for i in sub_ids]
        ate_sub = {"dr": ate(D, G).as_dict(), "corrected": ate(C, G).as_dict()}
        rpe_sub = {"dr": rpe(D, G, travel, cfg.online.rpe_distance_m),
                   "corrected": rpe(C, G, travel, cfg.online.rpe_distance_m)}
    key = "score" if r.method == "pss" else "matches"
    curve = pr_curve_from_outcomes(r.outcomes, r.overlap, r.positive_sources, cfg.overlap.positive_min_fraction,
                                   cfg.online.pr_max_threshold, key) if r.method != "dr_gicp" else None
    mm = cfg.pipeline.detection.matching.min_matches if key == "matches" else cfg.pss.threshold
    return {
        "method": r.method,
        "submaps": len(res.submaps),
        "tolerance": {"m": cfg.online.tolerance_m, "deg": cfg.online.tolerance_deg},
        "sources_with_true_overlap": len(pos),
        "eligible_pairs_near": len(r.overlap),
        "detector": _closure_stats(r.closures, len(pos), pos),
        "accepted_by_backend": _closure_stats([e for e in r.closures if e.accepted_by_backend], len(pos), pos),
        "closures_rejected_by_backend": res.closures_rejected_by_backend,
        "errors_all": {"dr": errs(r.closures, "err_dr"), "coarse": errs(r.closures, "err_coarse"),
                       "gicp": errs(r.closures, "err_fine")},
        "errors_correct": {"dr": errs(ok, "err_dr"), "coarse": errs(ok, "err_coarse"), "gicp": errs(ok, "err_fine")},
        "consistency_rms_before_m": summarize([e.rms_before for e in r.closures]),
        "consistency_rms_after_m": summarize([e.rms_after for e in r.closures]),
        "consistency_rms_at_gt_m": summarize([e.rms_gt for e in r.closures]),
        "nees_correct": summarize([e.nees for e in ok]),
        "nees_all": summarize([e.nees for e in r.closures]),
        "rigid_truth": _rigid_stats([e for e in r.closures if e.accepted_by_backend], cfg),
        "gross_errors": sum(1 for e in r.closures if e.err_fine[0] > 5.0 or e.err_fine[1] > 5.0),
        "gross_errors_kept": sum(1 for e in r.closures if e.accepted_by_backend and (e.err_fine[0] > 5.0
                                                                                    or e.err_fine[1] > 5.0)),
        "ate": {"dr": ate_dr.as_dict() if ate_dr else None, "corrected": ate_cor.as_dict() if ate_cor else None,
                "submap_centres": ate_sub},
        "rpe_submaps": rpe_sub,
        "pr_curve": curve.as_dict() if curve is not None else None,
        "pr_score": key if curve is not None else None,
        "pr_at_min_matches": curve.at(mm) if curve is not None and len(curve.thresholds) else None,
        "detector_stats": _jsonable(res.detector_stats),
        "timings_s": {k: float(v) for k, v in res.timings_s.items()},
        "wall_time_s": res.wall_time_s, "mission_duration_s": res.mission_duration_s,
    }


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    return o


def method_pipeline_config(cfg: EvaluationConfig, method: str):
    """The PipelineConfig of an online method: ours as configured; dr_gicp and pss with matching.mode none (no
    network), the DR hypothesis on and no correlation search (GICP from DR is the baseline)."""
    from dataclasses import replace

    from ..config.evaluation import ONLINE_METHODS
    if method not in ONLINE_METHODS:
        raise ValueError(f"online protocol: method {method!r} does not run as a pipeline; choose from "
                         f"{', '.join(ONLINE_METHODS)}")
    if method == "ours":
        return cfg.pipeline
    det = cfg.pipeline.detection
    det = replace(det, matching=replace(det.matching, mode="none"),
                  verification=replace(det.verification, try_dr_prior=True, correlation_hypotheses=0))
    return replace(cfg.pipeline, detection=det)


def run_online_protocol(bag, cfg: EvaluationConfig, embed: Callable[[Submap], SubmapFeatures] | None = None,
                        progress: bool = False, gt: GroundTruth | None = None, method: str = "ours"
                        ) -> OnlineResult:
    """`process` over the mission bag (no output bag) with ``method``'s front-end, then :func:`evaluate_online`."""
    gt = gt or GroundTruth(read_ground_truth(bag, cfg.pipeline.topics.gt_odom))
    pcfg = method_pipeline_config(cfg, method)
    scorer = None
    if method == "pss":
        from .baselines.pss import PssScorer
        scorer = PssScorer(cfg.pss, cfg.pipeline.submaps.radius_m)
    pipe = RecordingPipeline(pcfg, embed if method == "ours" else None, pair_score=scorer)
    res = pipe.run(bag, None, progress=progress)
    if res.interrupted:
        log.warning("pipeline interrupted: evaluating the submaps processed so far")
    extra = None
    if scorer is not None:
        extra = {"pss_pairs_scored": scorer.pairs, "pss_time_s": scorer.time_s,
                 "pss_time_per_pair_s": scorer.time_s / scorer.pairs if scorer.pairs else float("nan")}
    return evaluate_online(res, gt, cfg, pipe.outcomes, pipe.detected, method, extra)

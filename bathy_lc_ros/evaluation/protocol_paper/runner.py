"""Running the methods over the test set's pairs: detection on all, verification of the detected ones (ours,
dr_gicp), registration (coarse + GICP) on positives."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ... import geometry as geo
from ...config.evaluation import EvaluationConfig
from ...detection.consistency import pair_consistency
from ...detection.registration import gicp_align, rotation_angle_deg
from ...types import Submap
from ..metrics import relative_pose_error
from .methods import Method, make_methods
from .mission_data import MissionData
from .outcomes import PairOutcome, PaperResult
from .pairs import TestSet, build_test_set
from .progress import progress_bar
from .summary import summarize_outcomes


def consistency_of(s: Submap, t: Submap, T_target_source: np.ndarray, cc) -> float:
    """Roman & Singh RMS of target + source placed by T_target_source, in the target's odom-aligned frame."""
    Pt = geo.transform_points(t.T_odom_submap, t.points.astype(float))
    Ps = geo.transform_points(t.T_odom_submap @ T_target_source, s.points.astype(float))
    return pair_consistency(Pt, Ps, cc).rms


def evaluate_pairs(ts: TestSet, methods: list[Method], cfg: EvaluationConfig, progress: bool = False
                   ) -> tuple[dict[str, list[PairOutcome]], dict[str, dict[int, float]]]:
    """Run every method over every pair: detection on all pairs, the detector's verification on the detected ones
    (methods that verify), registration (coarse + GICP) on positives."""
    reg_cfg, cc = cfg.pipeline.detection.registration, cfg.pipeline.detection.consistency
    outcomes: dict[str, list[PairOutcome]] = {}
    ftimes: dict[str, dict[int, float]] = {}
    for meth in methods:
        feats: dict[int, Any] = {}
        ft: dict[int, float] = {}
        needed = sorted({p.source for p in ts.pairs} | {p.target for p in ts.pairs})
        if meth.detects or meth.name != "dr":
            for cid in progress_bar(needed, len(needed), f"{meth.name}: features", progress):
                t0 = time.perf_counter()
                feats[cid] = meth.features(ts.clouds[cid])
                ft[cid] = time.perf_counter() - t0
        res = []
        for p in progress_bar(ts.pairs, len(ts.pairs), f"{meth.name}: pairs", progress):
            s, t = ts.clouds[p.source], ts.clouds[p.target]
            fs, fT = feats.get(s.id), feats.get(t.id)
            t0 = time.perf_counter()
            det = meth.detect(s, t, fs, fT, p)
            o = PairOutcome(meth.name, p.index, p.positive, det.score, det.accepted if meth.detects else None,
                            time_features_s=ft.get(s.id, 0.0) + ft.get(t.id, 0.0),
                            time_detect_s=time.perf_counter() - t0)
            o.rms_dr = consistency_of(s.submap, t.submap, p.T_prior, cc)
            if p.positive:
                o.rms_gt = consistency_of(s.submap, t.submap, p.T_true, cc)
            o.err_dr = relative_pose_error(p.T_prior, p.T_true)
            if meth.verifies and det.accepted:  # what the online detector would publish for this pair
                t0 = time.perf_counter()
                v = meth.verify(s, t, fs, fT, p, det)
                o.time_verify_s = time.perf_counter() - t0
                o.verify_status = v.status
                if v.closure is not None:
                    o.err_verified = relative_pose_error(v.closure.T_target_source, p.T_true)
            if p.positive:
                t0 = time.perf_counter()
                T_c, o.status = meth.coarse(s, t, fs, fT, p, det)
                o.time_coarse_s = time.perf_counter() - t0
                if T_c is not None and rotation_angle_deg(T_c, p.T_prior) > reg_cfg.max_rotation_from_prior_deg:
                    T_c, o.status = None, "implausible_coarse"  # the detector's plausibility check, for all
                if T_c is None:  # registration failed: the DR pose is all the method leaves
                    T_c, o.status = p.T_prior, o.status + "_kept_dr"
                if T_c is not None:
                    o.rms_coarse = consistency_of(s.submap, t.submap, T_c, cc)
                    o.err_coarse = relative_pose_error(T_c, p.T_true)
                    t0 = time.perf_counter()
                    r = gicp_align(s.submap.points.astype(float), t.submap.points.astype(float), T_c, reg_cfg)
                    o.time_gicp_s = time.perf_counter() - t0
                    o.gicp_converged = bool(r.converged)
                    o.rms_fine = consistency_of(s.submap, t.submap, r.T_target_source, cc)
                    o.err_fine = relative_pose_error(r.T_target_source, p.T_true)
            res.append(o)
        outcomes[meth.name] = res
        ftimes[meth.name] = ft
    return outcomes, ftimes


def run_paper_protocol(data: MissionData, cfg: EvaluationConfig, methods=("ours", "bow", "fpfh", "dr"),
                       embed=None, vocabulary=None, bow_threshold: float | None = None, progress: bool = False,
                       test_set: TestSet | None = None, bow_info: dict | None = None) -> PaperResult:
    """Build the test set (unless given) and evaluate the methods on it."""
    ts = test_set or build_test_set(data, cfg, progress)
    ms = make_methods(methods, cfg, embed, vocabulary, bow_threshold)
    outcomes, ftimes = evaluate_pairs(ts, ms, cfg, progress)
    summary = summarize_outcomes(ts, outcomes, ms, ftimes, (cfg.online.tolerance_m, cfg.online.tolerance_deg))
    summary["mission"] = data.name
    info = dict(bow_info or {})
    if any(m.name == "bow" for m in ms):
        info["threshold"] = next(m.threshold for m in ms if m.name == "bow")
        summary["bow"] = info
    return PaperResult(ts, outcomes, ftimes, summary, info)

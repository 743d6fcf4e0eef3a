"""Closures onto prior maps judged with both missions' ground truth (a repeat survey of simulated missions).

A source submap of this mission is *positive* when, placed with its GT pose, it overlaps some prior submap placed
with the prior mission's GT (``overlap.positive_min_fraction`` of its points within ``overlap.distance_m``). A
closure onto a prior submap is correct within ``online.tolerance_m`` / ``online.tolerance_deg`` of the true
relative pose inverse(T_gt_prior(target stamp)) * T_gt(source stamp). ATE is taken without alignment (both
missions' ground truth share the world frame; the DR start error is part of what a prior map corrects).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..config.evaluation import EvaluationConfig
from ..geometry import inv
from .ground_truth import GroundTruth, overlap_fraction, place
from .metrics import ate, relative_pose_error


def prior_positives(res, gt: GroundTruth, prior_gts: list[GroundTruth], cfg: EvaluationConfig) -> dict[int, float]:
    """Source id → its largest GT overlap fraction with any prior submap (sources within 2 radii of one)."""
    R = cfg.pipeline.submaps.radius_m
    prior = [(t, prior_gts[pm.index].pose(t.stamp_ns)) for pm in res.prior_maps for t in pm.submaps]
    if not prior or not res.submaps:
        return {}
    xy = np.array([T[:2, 3] for _, T in prior])
    world: dict[int, tuple[np.ndarray, cKDTree]] = {}
    out = {}
    for s in res.submaps:
        T_s = gt.pose(s.stamp_ns)
        near = np.flatnonzero(np.linalg.norm(xy - T_s[:2, 3], axis=1) <= 2 * R)
        if not len(near):
            continue
        Ps = place(s, T_s)
        best = 0.0
        for k in near:
            t, T_t = prior[int(k)]
            if t.id not in world:
                Pt = place(t, T_t)
                world[t.id] = (Pt, cKDTree(Pt))
            best = max(best, overlap_fraction(Ps, world[t.id][0], cfg.overlap.distance_m, world[t.id][1]))
        out[s.id] = best
    return out


def evaluate_prior_map(res, gt: GroundTruth, prior_gts: list[GroundTruth], cfg: EvaluationConfig | None = None) -> dict:
    """Recall / precision of the kept closures onto the prior maps, and this mission's ATE (DR vs corrected).
    ``prior_gts[k]``: the ground truth of prior map k's mission."""
    cfg = cfg or EvaluationConfig()
    oc = cfg.online
    overlap = prior_positives(res, gt, prior_gts, cfg)
    positives = {sid for sid, f in overlap.items() if f >= cfg.overlap.positive_min_fraction}
    by_id = {s.id: s for s in res.submaps}
    prior = {t.id: (t, pm.index) for pm in res.prior_maps for t in pm.submaps}
    closures = []
    for lc in res.closures:
        if lc.target_id not in prior:
            continue
        t, k = prior[lc.target_id]
        s = by_id[lc.source_id]
        T_true = inv(prior_gts[k].pose(t.stamp_ns)) @ gt.pose(s.stamp_ns)
        e_m, e_deg = relative_pose_error(lc.T_target_source, T_true)
        closures.append({"source_id": lc.source_id, "target_id": lc.target_id % (1 << 32), "map": lc.target_map,
                         "error_m": e_m, "error_deg": e_deg, "overlap": overlap.get(lc.source_id, 0.0),
                         "correct": bool(e_m <= oc.tolerance_m and e_deg <= oc.tolerance_deg)})
    found = {c["source_id"] for c in closures if c["correct"]} & positives
    wrong = [c for c in closures if not c["correct"]]

    def traj_ate(tr):
        keep = (tr.stamps_ns >= gt.traj.stamps_ns[0]) & (tr.stamps_ns <= gt.traj.stamps_ns[-1])
        return ate(tr.poses[keep], gt.at(tr.stamps_ns[keep]), anchor="none")

    a_dr, a_c = traj_ate(res.dr), traj_ate(res.corrected)
    return {
        "submaps": len(res.submaps), "positive_sources": len(positives),
        "closures": len(closures), "correct": len(closures) - len(wrong), "wrong": len(wrong),
        "recall": len(found) / len(positives) if positives else float("nan"),
        "precision": (len(closures) - len(wrong)) / len(closures) if closures else float("nan"),
        "ate_dr_m": a_dr.rms_m, "ate_corrected_m": a_c.rms_m,
        "ate_ratio": a_c.rms_m / a_dr.rms_m if a_dr.rms_m > 0 else float("nan"),
        "final_error_dr_m": a_dr.final_m, "final_error_corrected_m": a_c.final_m,
        "error_m_median": float(np.median([c["error_m"] for c in closures])) if closures else float("nan"),
        "within_mission_closures": sum(1 for lc in res.closures if lc.target_id not in prior),
        "closure_list": closures,
    }

"""Aggregating the pair outcomes per method (confusion, PR curve, consistency, pose errors, times) and the
paper's own numbers to compare them with."""
from __future__ import annotations

from collections import Counter
from typing import Any

from ..metrics import ConfusionMatrix, precision_recall_curve, summarize
from .methods import Method
from .outcomes import PairOutcome
from .pairs import TestSet

PAPER = {  # Tan et al. (2023), real data (Thwaites glacier, Hugin 3000 + EM 2040)
    "tp": 27, "fn": 96, "fp": 0, "tn": 123,
    "rms_dr_m": 3.6405, "rms_baseline_m": 3.2151, "rms_ours_m": 1.8861,
    "runtime_per_pair_s": 0.274, "runtime_hardware": "Nvidia GeForce RTX 2080 Ti",
    "bow_similarity_positive": 0.4712, "bow_similarity_negative": 0.4733,
    "clouds": 209, "positives": 123, "negatives": 123,
}


def _reg_summary(os_: list[PairOutcome]) -> dict:
    return {
        "pairs": len(os_),
        "registration_failed": int(sum(o.status.endswith("_kept_dr") for o in os_)),
        "no_overlap_after": int(sum(not o.registered for o in os_ if o.status)),
        "rms_dr_m": summarize([o.rms_dr for o in os_]),
        "rms_coarse_m": summarize([o.rms_coarse for o in os_]),
        "rms_gicp_m": summarize([o.rms_fine for o in os_]),
        "rms_gt_m": summarize([o.rms_gt for o in os_]),
        "err_dr_m": summarize([o.err_dr[0] for o in os_]), "err_dr_deg": summarize([o.err_dr[1] for o in os_]),
        "err_coarse_m": summarize([o.err_coarse[0] for o in os_]),
        "err_coarse_deg": summarize([o.err_coarse[1] for o in os_]),
        "err_gicp_m": summarize([o.err_fine[0] for o in os_]),
        "err_gicp_deg": summarize([o.err_fine[1] for o in os_]),
    }


def verified_summary(os_: list[PairOutcome], tolerance: tuple[float, float]) -> dict:
    """After the detector's verification: a verified positive within ``tolerance`` (m, deg) of the truth is
    correct; a verified negative, or a verified positive beyond it, is wrong. Recall over all positives."""
    tol_m, tol_deg = tolerance
    pos = [o for o in os_ if o.positive]
    ver = [o for o in os_ if o.verified]
    correct = [o for o in ver if o.positive and o.err_verified[0] <= tol_m and o.err_verified[1] <= tol_deg]
    statuses = dict(Counter(o.verify_status for o in os_ if o.verify_status))
    return {
        "tolerance_m": tol_m, "tolerance_deg": tol_deg, "verified": len(ver), "correct": len(correct),
        "wrong_pose": sum(o.positive for o in ver) - len(correct),
        "false_positives": sum(not o.positive for o in ver),
        "precision": len(correct) / len(ver) if ver else float("nan"),
        "recall": len(correct) / len(pos) if pos else float("nan"),
        "err_m": summarize([o.err_verified[0] for o in ver if o.positive]),
        "err_deg": summarize([o.err_verified[1] for o in ver if o.positive]),
        "statuses": statuses,
        "verify_per_pair_s": summarize([o.time_verify_s for o in os_ if o.verify_status]),
    }


def summarize_outcomes(ts: TestSet, outcomes: dict[str, list[PairOutcome]], methods: list[Method],
                       ftimes: dict[str, dict[int, float]], tolerance: tuple[float, float]) -> dict:
    """Per method; ``tolerance`` (m, deg): a verified closure is correct within it (``after_verification``)."""
    by = {m.name: m for m in methods}
    out: dict[str, Any] = {"test_set": ts.stats, "methods": {}}
    ours_tp = {o.pair for o in outcomes.get("ours", []) if o.positive and o.detected}
    for name, os_ in outcomes.items():
        m = by[name]
        pos = [o for o in os_ if o.positive]
        d: dict[str, Any] = {"score": m.score_name, "detects": m.detects}
        if m.detects:
            cm = ConfusionMatrix.from_labels([o.positive for o in os_], [bool(o.detected) for o in os_])
            d["confusion"] = cm.as_dict()
            curve = precision_recall_curve([o.score for o in os_], [o.positive for o in os_])
            d["pr_curve"] = curve.as_dict()
            d["operating_point"] = {"threshold": float(getattr(m, "threshold", float("nan"))),
                                    "precision": cm.precision, "recall": cm.recall}
            d["average_precision"] = curve.average_precision()
            d["recall_at_precision_1"] = curve.recall_at_precision(1.0)
            tps = [o for o in pos if o.detected]
            d["true_positives"] = _reg_summary(tps)
            d["scores_positive"] = summarize([o.score for o in pos])
            d["scores_negative"] = summarize([o.score for o in os_ if not o.positive])
        else:
            tps = pos
        d["all_positives"] = _reg_summary(pos)
        d["after_verification"] = verified_summary(os_, tolerance) if m.verifies else None
        d["ours_true_positives"] = _reg_summary([o for o in pos if o.pair in ours_tp]) if ours_tp else None
        statuses: dict[str, int] = {}
        for o in pos:
            statuses[o.status] = statuses.get(o.status, 0) + 1
        d["registration_status"] = statuses
        ft = list(ftimes.get(name, {}).values())
        d["time"] = {
            "features_per_cloud_s": summarize(ft),
            "detect_per_pair_s": summarize([o.time_features_s + o.time_detect_s for o in os_]),
            "match_only_per_pair_s": summarize([o.time_detect_s for o in os_]),
            "coarse_per_pair_s": summarize([o.time_coarse_s for o in pos if o.status]),
            "gicp_per_pair_s": summarize([o.time_gicp_s for o in pos if o.registered]),
        }
        out["methods"][name] = d
    return out

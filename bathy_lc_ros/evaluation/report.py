"""Report directory of `bathy-lc evaluate`: results.md (simulation vs the paper's real-data numbers), results.json,
pairs.json / closures.json (per pair / per closure detail), config.yaml (the config used) and PNG figures."""
from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..config.base import dump_yaml
from .protocol_paper.summary import PAPER

FIGURES = "figures"


# ---------------------------------------------------------------- json

def jsonable(o: Any) -> Any:
    """Plain JSON types; NaN/inf → None; numpy → python; tuples → lists."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(float(o)) else None
    return o


def hardware() -> str:
    import os

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count() or 1} CPU threads"


def run_meta(bag, sidecar: dict, weights: str, protocol: str, methods) -> dict:
    return {"mission_bag": str(bag), "preset": sidecar.get("preset"), "seed": sidecar.get("seed"),
            "weights": weights, "protocol": protocol, "methods": list(methods), "hardware": hardware(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "data": "simulation (bathy_lc_ros.sim)"}


# ---------------------------------------------------------------- markdown

def _f(x, nd: int = 2) -> str:
    if x is None:
        return "–"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "–" if not math.isfinite(x) else f"{x:.{nd}f}"


def _mean(d: dict | None, key: str) -> float | None:
    if not d or not d.get(key):
        return None
    return d[key].get("mean")


def _cm(d: dict | None) -> str:
    if not d or not d.get("confusion"):
        return "–"
    c = d["confusion"]
    return f"{c['tp']} / {c['fn']} / {c['fp']} / {c['tn']}"


def paper_table(ps: dict, meta: dict) -> str:
    """The README comparison: the paper's numbers (real data) next to this run's (simulation)."""
    m = ps["methods"]
    ours, bow, dr = m.get("ours"), m.get("bow"), m.get("dr")
    basis = "ours_true_positives" if ours and ours.get("true_positives", {}).get("pairs") else "all_positives"
    basis_txt = ("over ours' true positives" if basis == "ours_true_positives" else "over all positive pairs")

    def rms(d, key):
        return _mean((d or {}).get(basis), key)

    rows = [("Test set: clouds / positive / negative pairs", f"{PAPER['clouds']} / {PAPER['positives']} / "
             f"{PAPER['negatives']}", f"{ps['test_set']['clouds']} / {ps['test_set']['positives']} / "
             f"{ps['test_set']['negatives']}")]
    if ours:
        c = ours["confusion"]
        rows += [("Ours: TP / FN / FP / TN", f"{PAPER['tp']} / {PAPER['fn']} / {PAPER['fp']} / {PAPER['tn']}", _cm(ours)),
                 ("Ours: precision / recall", f"{_f(1.0)} / {_f(27 / 123)}", f"{_f(c['precision'])} / {_f(c['recall'])}")]
    rows.append((f"Consistency RMS, DR (m) [{basis_txt}]", _f(PAPER["rms_dr_m"], 4), _f(rms(dr or ours or bow, "rms_dr_m"))))
    rows.append(("Consistency RMS at the TRUE relative pose (m): the metric's floor", "– (no ground truth)",
                 _f(rms(dr or ours or bow, "rms_gt_m"))))
    if bow:
        rows.append(("Consistency RMS, baseline Harris 3D + SHOT, RANSAC+SVD → GICP (m)", _f(PAPER["rms_baseline_m"], 4),
                     f"{_f(rms(bow, 'rms_coarse_m'))} → {_f(rms(bow, 'rms_gicp_m'))}"))
    if ours:
        rows.append(("Consistency RMS, ours, RANSAC+SVD → GICP (m)", _f(PAPER["rms_ours_m"], 4),
                     f"{_f(rms(ours, 'rms_coarse_m'))} → {_f(rms(ours, 'rms_gicp_m'))}"))
    if dr:
        rows.append(("Consistency RMS, GICP started from DR (no front-end) (m)", "–", _f(rms(dr, "rms_gicp_m"))))
    errs = [(n, d) for n, d in (("ours", ours), ("baseline", bow), ("GICP from DR", dr)) if d]
    if errs:
        rows.append(("Translation / rotation error vs GT after GICP (m / °): "
                     + ", ".join(n for n, _ in errs), "– (no ground truth)",
                     ", ".join(f"{_f(rms(d, 'err_gicp_m'))} / {_f(rms(d, 'err_gicp_deg'))}" for _, d in errs)
                     + f" (DR: {_f(rms(dr or ours or bow, 'err_dr_m'))} m)"))
    if ours:
        t = ours["time"]
        rows.append(("Runtime per pair (ours)", f"{PAPER['runtime_per_pair_s']} s ({PAPER['runtime_hardware']})",
                     f"{_f(_mean(t, 'detect_per_pair_s'), 3)} s: embed 2 clouds + match "
                     f"(embed {_f(_mean(t, 'features_per_cloud_s'), 3)} s/cloud, match "
                     f"{_f(_mean(t, 'match_only_per_pair_s'), 4)} s; {meta.get('hardware')})"))
    if bow:
        rows.append(("BoW cosine similarity, positives vs negatives", f"{PAPER['bow_similarity_positive']} vs "
                     f"{PAPER['bow_similarity_negative']}", f"{_f(_mean(bow, 'scores_positive'), 4)} vs "
                     f"{_f(_mean(bow, 'scores_negative'), 4)}"))
    out = ["| | Paper (REAL data: Thwaites glacier, Hugin + EM 2040) | This run (SIMULATION) |", "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(out)


def methods_table(ps: dict) -> str:
    hdr = ("| method | TP / FN / FP / TN | precision | recall | RMS DR | RMS coarse | RMS GICP | err coarse m / ° "
           "| err GICP m / ° | reg. failed | detect s/pair | coarse + GICP s/pair |")
    out = [hdr, "|" + "---|" * 12]
    for n, d in ps["methods"].items():
        tp = d.get("true_positives") if d.get("detects") else d.get("all_positives")
        c = d.get("confusion") or {}
        t = d["time"]
        out.append(
            f"| {n} | {_cm(d)} | {_f(c.get('precision'))} | {_f(c.get('recall'))} | {_f(_mean(tp, 'rms_dr_m'))} "
            f"| {_f(_mean(tp, 'rms_coarse_m'))} | {_f(_mean(tp, 'rms_gicp_m'))} "
            f"| {_f(_mean(tp, 'err_coarse_m'))} / {_f(_mean(tp, 'err_coarse_deg'))} "
            f"| {_f(_mean(tp, 'err_gicp_m'))} / {_f(_mean(tp, 'err_gicp_deg'))} | {tp.get('registration_failed', 0) if tp else '–'} "
            f"| {_f(_mean(t, 'detect_per_pair_s'), 3)} "
            f"| {_f((_mean(t, 'coarse_per_pair_s') or 0) + (_mean(t, 'gicp_per_pair_s') or 0), 3)} |")
    return "\n".join(out)


def all_positives_table(ps: dict) -> str:
    out = ["| method | pairs | RMS DR | RMS coarse | RMS GICP | RMS at GT pose (floor) | err DR m | err coarse m / ° "
           "| err GICP m / ° | reg. failed |", "|" + "---|" * 10]
    for n, d in ps["methods"].items():
        a = d["all_positives"]
        out.append(f"| {n} | {a['pairs']} | {_f(_mean(a, 'rms_dr_m'))} | {_f(_mean(a, 'rms_coarse_m'))} "
                   f"| {_f(_mean(a, 'rms_gicp_m'))} | {_f(_mean(a, 'rms_gt_m'))} | {_f(_mean(a, 'err_dr_m'))} "
                   f"| {_f(_mean(a, 'err_coarse_m'))} / {_f(_mean(a, 'err_coarse_deg'))} "
                   f"| {_f(_mean(a, 'err_gicp_m'))} / {_f(_mean(a, 'err_gicp_deg'))} | {a['registration_failed']} |")
    return "\n".join(out)


def online_table(os_: dict) -> str:
    d, a = os_["detector"], os_["accepted_by_backend"]
    ate = os_["ate"]
    e = os_["errors_all"]
    rows = [
        ("submaps / sources that truly overlap an eligible earlier submap",
         f"{os_['submaps']} / {os_['sources_with_true_overlap']}"),
        (f"closures (detector): correct within {os_['tolerance']['m']} m / {os_['tolerance']['deg']}°",
         f"{d['correct']} of {d['closures']}"),
        ("precision / recall (detector)", f"{_f(d['precision'])} / {_f(d['recall'])}"),
        ("precision / recall (accepted by the back-end)", f"{_f(a['precision'])} / {_f(a['recall'])}"),
        ("closure error DR prior, median m / °", f"{_f(e['dr']['m']['median'])} / {_f(e['dr']['deg']['median'])}"),
        ("closure error after SVD (coarse), median m / °",
         f"{_f(e['coarse']['m']['median'])} / {_f(e['coarse']['deg']['median'])}"),
        ("closure error after GICP, median m / °", f"{_f(e['gicp']['m']['median'])} / {_f(e['gicp']['deg']['median'])}"),
        ("consistency RMS before → after (m, mean; at the true pose)",
         f"{_f(os_['consistency_rms_before_m']['mean'])} → {_f(os_['consistency_rms_after_m']['mean'])} "
         f"({_f(os_.get('consistency_rms_at_gt_m', {}).get('mean'))})"),
        ("ATE DR → corrected (m, RMS)", f"{_f((ate.get('dr') or {}).get('rms_m'))} → "
                                        f"{_f((ate.get('corrected') or {}).get('rms_m'))}"),
        ("final position error DR → corrected (m)", f"{_f((ate.get('dr') or {}).get('final_m'))} → "
                                                    f"{_f((ate.get('corrected') or {}).get('final_m'))}"),
        ("detection PR curve: average precision", _f(os_["pr_curve"].get("average_precision"))),
        ("pipeline wall time / mission duration (s)", f"{_f(os_['wall_time_s'], 1)} / {_f(os_['mission_duration_s'], 0)}"),
    ]
    return "\n".join(["| | value |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows])


def results_markdown(meta: dict, paper: dict | None = None, online: dict | None = None) -> str:
    lines = [f"# bathy-lc evaluation: {Path(str(meta.get('mission_bag', ''))).name}", "",
             f"**Data: SIMULATION** (preset `{meta.get('preset')}`, seed {meta.get('seed')}) — not the paper's real "
             "data. The paper column is Tan et al. (ICRA 2023) on a real under-ice mission (Thwaites glacier, "
             "~10 km², 6 h); numbers are comparable in kind, not in value.", "",
             f"Weights: {meta.get('weights')}. Hardware: {meta.get('hardware')}. Date: {meta.get('date')}.", ""]
    if paper:
        ts = paper["test_set"]
        lines += ["## Paper protocol (Sec. IV-A / IV-C)", "",
                  f"Targets every N pings along the revisit line (revisit pings: {ts.get('revisit_source')}); one "
                  "random first-pass source per target with DR centre distance in the configured range; as many "
                  "random negatives with no ground-truth overlap. Consistency RMS = Roman & Singh (2006), "
                  "vertical differences over the overlap.", "",
                  paper_table(paper, meta), "",
                  "### All methods (simulation), over each method's own true positives (dr: all positives)", "",
                  methods_table(paper), "",
                  "### All methods over all positive pairs (registration run on every positive)", "",
                  all_positives_table(paper), ""]
        if paper.get("bow"):
            b = paper["bow"]
            lines += [f"BoW: vocabulary of {b.get('vocabulary_size')} words from {b.get('training_clouds')} clouds of "
                      f"training missions {', '.join(map(str, b.get('training_missions', [])))} (never the evaluation "
                      f"mission); threshold {_f(b.get('threshold'), 4)} "
                      f"({'calibrated on DR-labelled training pairs' if b.get('threshold_calibrated') else 'configured'}).", ""]
    if online:
        lines += ["## Online protocol (`process` over the whole mission, judged with ground truth)", "",
                  online_table(online), ""]
    lines += ["Figures: `figures/`. Config used: `config.yaml`. Detail: `results.json`, `pairs.json`, "
              "`closures.json`.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- writing

def pairs_detail(paper) -> list[dict]:
    out = []
    for p in paper.test_set.pairs:
        row = {"pair": p.index, "target": p.target, "source": p.source, "positive": p.positive,
               "dr_distance_m": p.dr_distance_m, "gt_distance_m": p.gt_distance_m, "gt_overlap": p.overlap,
               "gt_iou": p.iou, "methods": {}}
        for n, os_ in paper.outcomes.items():
            o = os_[p.index]
            row["methods"][n] = {"score": o.score, "detected": o.detected, "status": o.status, "rms_dr": o.rms_dr,
                                 "rms_gt": o.rms_gt,
                                 "rms_coarse": o.rms_coarse, "rms_gicp": o.rms_fine, "err_coarse": o.err_coarse,
                                 "err_gicp": o.err_fine, "time_detect_s": o.time_features_s + o.time_detect_s}
        out.append(row)
    return out


def closures_detail(online) -> list[dict]:
    return [dict(vars(e)) for e in online.closures]


def write_report(report_dir, cfg, meta: dict, paper=None, online=None, data=None) -> Path:
    """Write results.md / results.json / pairs.json / closures.json / config.yaml / figures/*.png."""
    from . import figures as F

    d = Path(report_dir)
    (d / FIGURES).mkdir(parents=True, exist_ok=True)
    dump_yaml(cfg, d / "config.yaml")
    ps = paper.summary if paper is not None else None
    os_ = online.summary if online is not None else None
    (d / "results.json").write_text(json.dumps(jsonable({"meta": meta, "paper_reference": PAPER,
                                                         "paper_protocol": ps, "online_protocol": os_}), indent=1))
    (d / "results.md").write_text(results_markdown(meta, ps, os_))
    fig = d / FIGURES
    if paper is not None:
        (d / "pairs.json").write_text(json.dumps(jsonable(pairs_detail(paper)), indent=1))
        F.confusion_figure(ps, fig / "confusion_matrices.png")
        curves = {n: m["pr_curve"] for n, m in ps["methods"].items() if m.get("pr_curve")}
        marks = {"ours": cfg.pipeline.detection.matching.min_matches, "fpfh": cfg.fpfh.min_inliers}
        if ps.get("bow"):
            marks["bow"] = ps["bow"].get("threshold", 0.5)
        if curves:
            F.pr_figure(curves, fig / "pr_paper_protocol.png", "paper protocol: PR over each method's score "
                        "(ours: min matches; bow: similarity; fpfh: inliers); ★ = operating point", marks)
        F.error_histograms(paper.outcomes, fig / "registration_errors.png")
        if "bow" in paper.outcomes:
            os_b = paper.outcomes["bow"]
            F.bow_similarity_figure([o.score for o in os_b if o.positive], [o.score for o in os_b if not o.positive],
                                    fig / "bow_similarity.png", ps.get("bow", {}).get("threshold"))
        if data is not None:
            F.test_set_figure(data, paper.test_set, fig / "test_set.png")
    if online is not None:
        (d / "closures.json").write_text(json.dumps(jsonable(closures_detail(online)), indent=1))
        F.pr_figure({"ours": os_["pr_curve"]}, fig / "pr_online.png",
                    "online protocol: detection PR over the min-match threshold; ★ = configured min_matches",
                    {"ours": cfg.pipeline.detection.matching.min_matches})
        F.trajectory_figures(online, fig)
        F.online_error_figure(online, fig / "closure_errors.png", cfg.online.tolerance_m, cfg.online.tolerance_deg)
    return d


def print_summary(meta: dict, paper: dict | None, online: dict | None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console(stderr=True)
    if paper:
        t = Table(title=f"paper protocol ({meta.get('preset')} seed {meta.get('seed')}, simulation)")
        for h in ("method", "TP/FN/FP/TN", "P", "R", "RMS DR", "RMS coarse", "RMS GICP", "s/pair"):
            t.add_column(h)
        for n, d in paper["methods"].items():
            tp = d.get("true_positives") if d.get("detects") else d.get("all_positives")
            c = d.get("confusion") or {}
            t.add_row(n, _cm(d), _f(c.get("precision")), _f(c.get("recall")), _f(_mean(tp, "rms_dr_m")),
                      _f(_mean(tp, "rms_coarse_m")), _f(_mean(tp, "rms_gicp_m")),
                      _f(_mean(d["time"], "detect_per_pair_s"), 3))
        con.print(t)
    if online:
        t = Table(title="online protocol", show_header=False)
        d, a = online["detector"], online["ate"]
        t.add_row("closures correct / total", f"{d['correct']} / {d['closures']}")
        t.add_row("precision / recall", f"{_f(d['precision'])} / {_f(d['recall'])}")
        t.add_row("ATE DR → corrected (m)", f"{_f((a.get('dr') or {}).get('rms_m'))} → "
                                            f"{_f((a.get('corrected') or {}).get('rms_m'))}")
        con.print(t)

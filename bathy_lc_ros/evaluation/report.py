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


def is_simulator_sidecar(sidecar: dict | None) -> bool:
    """A sidecar written by `bathy-lc simulate` (preset, seed and the simulator config)."""
    return bool(sidecar) and "seed" in sidecar and "config" in sidecar and "preset" in sidecar


def data_label(sidecar: dict | None, gt_source: str) -> str:
    """'simulation (preset P, seed N)' only from a simulator sidecar; otherwise the ground-truth source."""
    if is_simulator_sidecar(sidecar):
        return f"simulation (preset {sidecar.get('preset')}, seed {sidecar.get('seed')})"
    return f"ground truth from {gt_source}"


def _portable(path) -> str:
    """A path as the report records it: relative to the working directory when inside it, else the bag's name
    (no machine-specific absolute paths in committed reports)."""
    import os

    p = os.path.abspath(str(path))
    rel = os.path.relpath(p)
    return rel if not rel.startswith("..") else Path(p).name


def run_meta(bag, sidecar: dict, weights: str, protocol: str, methods, gt_source: str | None = None) -> dict:
    """``gt_source``: where the ground truth came from (`/gt/odom` of BAG, or the --gt FILE)."""
    gt_source = gt_source or f"`/gt/odom` of `{Path(str(bag)).name}`"
    sim = is_simulator_sidecar(sidecar)
    return {"mission_bag": _portable(bag), "preset": sidecar.get("preset") if sim else None,
            "seed": sidecar.get("seed") if sim else None, "simulation": sim,
            "weights": weights, "protocol": protocol, "methods": list(methods), "hardware": hardware(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "ground_truth": gt_source,
            "data": data_label(sidecar, gt_source)}


def _data_short(meta: dict) -> str:
    return "SIMULATION" if meta.get("simulation", True) else "this bag"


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
        v = ours.get("after_verification")
        if v:
            rows.append(("Ours after the detector's verification: correct / verified, precision / recall",
                         "– (not reported)", f"{v['correct']} / {v['verified']}, {_f(v['precision'])} / "
                                            f"{_f(v['recall'])}"))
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
    out = [f"| | Paper (REAL data: Thwaites glacier, Hugin + EM 2040) | This run ({_data_short(meta)}) |",
           "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(out)


def _thr(d: dict) -> str:
    op = d.get("operating_point") or {}
    return f"{d.get('score', '')} ≥ {_f(op.get('threshold'), 3 if abs(op.get('threshold') or 0) < 10 else 0)}" \
        if op else "–"


def detection_table(ps: dict) -> str:
    """Detection per method: the operating point, and the threshold-free AP / recall at precision 1.00."""
    out = ["| method | decision (score ≥ operating point) | TP / FN / FP / TN | precision | recall "
           "| average precision | recall at precision 1.00 | detect s/pair |", "|" + "---|" * 8]
    for n, d in ps["methods"].items():
        c = d.get("confusion") or {}
        out.append(f"| {n} | {_thr(d)} | {_cm(d)} | {_f(c.get('precision'))} | {_f(c.get('recall'))} "
                   f"| {_f(d.get('average_precision'))} | {_f(d.get('recall_at_precision_1'))} "
                   f"| {_f(_mean(d['time'], 'detect_per_pair_s'), 3)} |")
    return "\n".join(out)


def methods_table(ps: dict) -> str:
    hdr = ("| method | TP / FN / FP / TN | precision | recall | AP | R at P=1 | RMS DR | RMS coarse | RMS GICP "
           "| err coarse m / ° | err GICP m / ° | reg. failed | detect s/pair | coarse + GICP s/pair |")
    out = [hdr, "|" + "---|" * 14]
    for n, d in ps["methods"].items():
        tp = d.get("true_positives") if d.get("detects") else d.get("all_positives")
        c = d.get("confusion") or {}
        t = d["time"]
        out.append(
            f"| {n} | {_cm(d)} | {_f(c.get('precision'))} | {_f(c.get('recall'))} "
            f"| {_f(d.get('average_precision'))} | {_f(d.get('recall_at_precision_1'))} | {_f(_mean(tp, 'rms_dr_m'))} "
            f"| {_f(_mean(tp, 'rms_coarse_m'))} | {_f(_mean(tp, 'rms_gicp_m'))} "
            f"| {_f(_mean(tp, 'err_coarse_m'))} / {_f(_mean(tp, 'err_coarse_deg'))} "
            f"| {_f(_mean(tp, 'err_gicp_m'))} / {_f(_mean(tp, 'err_gicp_deg'))} | {tp.get('registration_failed', 0) if tp else '–'} "
            f"| {_f(_mean(t, 'detect_per_pair_s'), 3)} "
            f"| {_f((_mean(t, 'coarse_per_pair_s') or 0) + (_mean(t, 'gicp_per_pair_s') or 0), 3)} |")
    return "\n".join(out)


def verified_table(ps: dict) -> str:
    """After the online detector's verification of every detected pair (methods that verify): what it would
    publish. Empty when no method verifies."""
    rows = [(n, d["after_verification"]) for n, d in ps["methods"].items() if d.get("after_verification")]
    if not rows:
        return ""
    out = ["| method | verified | correct | wrong pose | negatives verified | precision | recall | err m / ° (median) "
           "| top rejections | verify s/pair after detection |", "|" + "---|" * 10]
    for n, v in rows:
        rej = sorted(((k, c) for k, c in v["statuses"].items() if k != "closure"), key=lambda kc: -kc[1])[:4]
        med = lambda key: (v.get(key) or {}).get("median")  # noqa: E731
        out.append(f"| {n} | {v['verified']} | {v['correct']} | {v['wrong_pose']} | {v['false_positives']} "
                   f"| {_f(v['precision'])} | {_f(v['recall'])} | {_f(med('err_m'))} / {_f(med('err_deg'))} "
                   f"| {', '.join(f'{k} {c}' for k, c in rej) or '–'} | {_f(_mean(v, 'verify_per_pair_s'), 3)} |")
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


def online_table(online: dict[str, dict]) -> str:
    """One column per method (each a whole pipeline): precision, recall, closure errors, RPE, ATE, time."""
    names = list(online)

    def row(label, fn):
        cells = []
        for n in names:
            try:
                cells.append(fn(online[n]))
            except (KeyError, TypeError):
                cells.append("–")
        return f"| {label} | " + " | ".join(cells) + " |"

    def med(os_, stage, unit):
        return os_["errors_all"][stage][unit]["median"]

    def ate_(os_, which, key):
        return (os_["ate"].get(which) or {}).get(key)

    def rpe_(os_, which):
        return ((os_.get("rpe_submaps") or {}).get(which) or {}).get("trans_rms_m")

    first = online[names[0]]
    rows = [
        f"| | {' | '.join(names)} |", "|---|" + "---|" * len(names),
        row("submaps / sources that truly overlap an eligible earlier submap",
            lambda o: f"{o['submaps']} / {o['sources_with_true_overlap']}"),
        row(f"closures (detector): correct within {first['tolerance']['m']} m / {first['tolerance']['deg']}°",
            lambda o: f"{o['detector']['correct']} of {o['detector']['closures']}"),
        row("precision / recall (detector)", lambda o: f"{_f(o['detector']['precision'])} / "
                                                      f"{_f(o['detector']['recall'])}"),
        row("precision / recall (accepted by the back-end)",
            lambda o: f"{_f(o['accepted_by_backend']['precision'])} / {_f(o['accepted_by_backend']['recall'])}"),
        row("gross errors (> 5 m or 5°): detected / kept by the back-end",
            lambda o: f"{o['gross_errors']} / {o['gross_errors_kept']}"),
        row("closure error (RPE of the closures) after GICP, median m / °",
            lambda o: f"{_f(med(o, 'gicp', 'm'))} / {_f(med(o, 'gicp', 'deg'))}"),
        row("closure error of the DR prior, median m", lambda o: _f(med(o, "dr", "m"))),
        row("NEES of correct closures, mean (consistent: 6)", lambda o: _f(o["nees_correct"]["mean"], 1)),
        row(f"trajectory RPE over {_f(first.get('rpe_submaps', {}).get('dr', {}).get('distance_m'), 0)} m, "
            "DR → corrected (m, RMS, submap poses)", lambda o: f"{_f(rpe_(o, 'dr'))} → {_f(rpe_(o, 'corrected'))}"),
        row("ATE DR → corrected (m, RMS)", lambda o: f"{_f(ate_(o, 'dr', 'rms_m'))} → "
                                                     f"{_f(ate_(o, 'corrected', 'rms_m'))}"),
        row("final position error DR → corrected (m)", lambda o: f"{_f(ate_(o, 'dr', 'final_m'))} → "
                                                                 f"{_f(ate_(o, 'corrected', 'final_m'))}"),
        row("detection PR curve: average precision (score)",
            lambda o: f"{_f(o['pr_curve'].get('average_precision'))} ({o.get('pr_score')})" if o.get("pr_curve")
            else "– (no score)"),
        row("pipeline wall time / mission duration (s)",
            lambda o: f"{_f(o['wall_time_s'], 1)} / {_f(o['mission_duration_s'], 0)}"),
    ]
    return "\n".join(rows)


def results_markdown(meta: dict, paper: dict | None = None, online: dict | None = None) -> str:
    """``online``: method → online summary."""
    if meta.get("simulation", True):
        head = (f"**Data: SIMULATION** (preset `{meta.get('preset')}`, seed {meta.get('seed')}; simulator sidecar), "
                f"ground truth: {meta.get('ground_truth', '/gt/odom')} — not the paper's real data.")
    else:
        head = (f"**Data: `{Path(str(meta.get('mission_bag', ''))).name}`**, ground truth from "
                f"{meta.get('ground_truth')} (no simulator sidecar: not known to be a simulation).")
    lines = [f"# bathy-lc evaluation: {Path(str(meta.get('mission_bag', ''))).name}", "",
             head + " The paper column is Tan et al. (ICRA 2023) on a real under-ice mission (Thwaites glacier, "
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
                  f"### Detection, all methods ({_data_short(meta)})", "",
                  "Each method's decision at its operating point; average precision and the recall at precision "
                  "1.00 over its score (PR curve: `figures/pr_paper_protocol.png`). dr = DR centre distance alone "
                  "(the test set's negatives lie far away in DR too); dr_gicp = GICP from DR + the detector's "
                  "verification, no front-end; pss = Jung et al. (RA-L 2025) structural similarity.", "",
                  detection_table(paper), ""]
        vt = verified_table(paper)
        if vt:
            v0 = next(d["after_verification"] for d in paper["methods"].values() if d.get("after_verification"))
            lines += ["### After verification (what the online detector would publish)", "",
                      "Every detected pair, positive or negative, verified as `process` would (detection/verify.py "
                      "under the drift model's DR covariance; no chained prior, no fallback): a verified positive "
                      f"within {_f(v0['tolerance_m'], 1)} m / {_f(v0['tolerance_deg'], 1)}° of the truth is correct, "
                      "a verified negative or a positive beyond it is wrong; recall over all positive pairs.", "",
                      vt, ""]
        lines += [
                  f"### All methods ({_data_short(meta)}), over each method's own true positives", "",
                  methods_table(paper), "",
                  "### All methods over all positive pairs (registration run on every positive)", "",
                  all_positives_table(paper), ""]
        if paper.get("bow"):
            b = paper["bow"]
            src = b.get("vocabulary_file")
            lines += [f"BoW: vocabulary of {b.get('vocabulary_size')} words"
                      + (f" ({src})" if src else "") + f" from {b.get('training_clouds')} clouds of "
                      f"training missions {', '.join(map(str, b.get('training_missions', [])))} (never the evaluation "
                      f"mission); threshold {_f(b.get('threshold'), 4)} "
                      f"({'calibrated on DR-labelled training pairs' if b.get('threshold_calibrated') else 'configured'}).", ""]
        pss = paper["methods"].get("pss")
        if pss:
            lines += [f"pss: {_f(_mean(pss['time'], 'features_per_cloud_s'), 3)} s feature maps per cloud, "
                      f"{_f(1000 * (_mean(pss['time'], 'match_only_per_pair_s') or float('nan')), 1)} ms per pair "
                      f"(crop + comparison); {_f(_mean(pss['time'], 'detect_per_pair_s'), 3)} s per pair with both "
                      f"clouds' feature maps.", ""]
    if online:
        lines += ["## Online protocol (whole pipelines over the mission, judged with ground truth)", "",
                  "ours = `process` as configured; dr_gicp = the same pipeline with `detection.matching.mode: none` "
                  "(no network: every candidate, nearest DR centre first, registered by GICP from DR and verified; no "
                  "correlation search); "
                  "pss = dr_gicp with the candidates gated (and ordered) by the structural similarity.", "",
                  online_table(online), ""]
        p = online.get("pss")
        if p and p.get("pss_pairs_scored"):
            lines += [f"pss online: {p['pss_pairs_scored']} candidate pairs scored, "
                      f"{_f(1000 * p['pss_time_per_pair_s'], 1)} ms per pair (feature maps of both submaps "
                      f"included when new).", ""]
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
    online = dict(online or {}) if not hasattr(online, "summary") else {online.method: online}
    os_ = {n: o.summary for n, o in online.items()} or None
    (d / "results.json").write_text(json.dumps(jsonable({"meta": meta, "paper_reference": PAPER,
                                                         "paper_protocol": ps, "online_protocol": os_}), indent=1))
    (d / "results.md").write_text(results_markdown(meta, ps, os_))
    fig = d / FIGURES
    if paper is not None:
        (d / "pairs.json").write_text(json.dumps(jsonable(pairs_detail(paper)), indent=1))
        F.confusion_figure(ps, fig / "confusion_matrices.png", _data_short(meta).lower())
        curves = {n: m["pr_curve"] for n, m in ps["methods"].items() if m.get("pr_curve")}
        marks = {n: m["operating_point"]["threshold"] for n, m in ps["methods"].items() if m.get("operating_point")}
        if curves:
            F.pr_figure(curves, fig / "pr_paper_protocol.png", "paper protocol: PR over each method's score\n"
                        "(ours: matches, bow: similarity, fpfh: inliers, dr: -distance,\ndr_gicp: verified + overlap, "
                        "pss: similarity); ★ = operating point", marks)
        F.error_histograms(paper.outcomes, fig / "registration_errors.png")
        if "bow" in paper.outcomes:
            os_b = paper.outcomes["bow"]
            F.bow_similarity_figure([o.score for o in os_b if o.positive], [o.score for o in os_b if not o.positive],
                                    fig / "bow_similarity.png", ps.get("bow", {}).get("threshold"))
        if data is not None:
            F.test_set_figure(data, paper.test_set, fig / "test_set.png")
    if online:
        (d / "closures.json").write_text(json.dumps(jsonable({n: closures_detail(o) for n, o in online.items()}),
                                                    indent=1))
        curves = {n: o.summary["pr_curve"] for n, o in online.items() if o.summary.get("pr_curve")}
        if curves:
            F.pr_figure(curves, fig / "pr_online.png", "online protocol: detection PR (ours: min matches; pss: "
                        "score); ★ = configured operating point",
                        {"ours": cfg.pipeline.detection.matching.min_matches, "pss": cfg.pss.threshold})
        F.trajectory_figures(online, fig)
        for n, o in online.items():
            F.online_error_figure(o, fig / f"closure_errors_{n}.png", cfg.online.tolerance_m, cfg.online.tolerance_deg)
    return d


def print_summary(meta: dict, paper: dict | None, online: dict | None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console(stderr=True)
    if paper:
        t = Table(title=f"paper protocol ({meta.get('data')})")
        for h in ("method", "TP/FN/FP/TN", "P", "R", "AP", "R@P1", "RMS DR", "RMS coarse", "RMS GICP", "s/pair"):
            t.add_column(h)
        for n, d in paper["methods"].items():
            tp = d.get("true_positives") if d.get("detects") else d.get("all_positives")
            c = d.get("confusion") or {}
            t.add_row(n, _cm(d), _f(c.get("precision")), _f(c.get("recall")), _f(d.get("average_precision")),
                      _f(d.get("recall_at_precision_1")), _f(_mean(tp, "rms_dr_m")),
                      _f(_mean(tp, "rms_coarse_m")), _f(_mean(tp, "rms_gicp_m")),
                      _f(_mean(d["time"], "detect_per_pair_s"), 3))
        con.print(t)
    if online:
        t = Table(title=f"online protocol ({meta.get('data')})")
        for h in ("method", "correct / closures", "P / R", "RPE DR → corr. (m)", "ATE DR → corr. (m)"):
            t.add_column(h)
        for n, o in online.items():
            d, a, r = o["detector"], o["ate"], o.get("rpe_submaps") or {}
            t.add_row(n, f"{d['correct']} / {d['closures']}", f"{_f(d['precision'])} / {_f(d['recall'])}",
                      f"{_f((r.get('dr') or {}).get('trans_rms_m'))} → {_f((r.get('corrected') or {}).get('trans_rms_m'))}",
                      f"{_f((a.get('dr') or {}).get('rms_m'))} → {_f((a.get('corrected') or {}).get('rms_m'))}")
        con.print(t)

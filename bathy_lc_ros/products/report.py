"""Summary, console table and report directory of a `process` run (summary.json, config.yaml, PNG figures)."""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from ..config.base import dump_yaml
from ..config.pipeline import PipelineConfig
from ..ingest.prior_map import split_id
from ..pipeline.offline import PipelineResult


def summary_dict(res: PipelineResult, cfg: PipelineConfig, input_bag, output_bag) -> dict:
    lcs = res.closures
    before = [lc.consistency_rms_before for lc in lcs]
    after = [lc.consistency_rms_after for lc in lcs]
    return {
        "input_bag": str(input_bag), "output_bag": str(output_bag) if output_bag else None,
        "interrupted": res.interrupted,
        "pings": res.input_stats.pings, "pings_bad": res.input_stats.pings_bad,
        "pings_without_dr": res.input_stats.pings_without_dr, "odometry_bad": res.input_stats.odom_bad,
        "input_problems": res.input_stats.problems,
        "input_anomalies": res.input_stats.health.summary(),
        "submaps": len(res.submaps), "closures_accepted": len(lcs),
        "closures_rejected_by_backend": res.closures_rejected_by_backend,
        "detector": _jsonable(res.detector_stats), "backend": _jsonable(res.backend_stats),
        "consistency_rms_before_mean_m": float(np.mean(before)) if lcs else None,
        "consistency_rms_after_mean_m": float(np.mean(after)) if lcs else None,
        "prior_maps": [{"name": pm.name, "path": str(pm.path), "submaps": len(pm.submaps),
                        "features_cached": pm.features_cached,
                        "closures": sum(1 for lc in lcs if lc.target_map == pm.name)} for pm in res.prior_maps],
        "closures": [{"source_id": lc.source_id, "target_id": split_id(lc.target_id)[1], "target_map": lc.target_map,
                      "num_matches": lc.num_matches,
                      "rms_before_m": lc.consistency_rms_before, "rms_after_m": lc.consistency_rms_after,
                      "t_target_source": np.asarray(lc.T_target_source)[:3, 3].round(3).tolist()} for lc in lcs],
        "timings_s": {k: round(v, 3) for k, v in res.timings_s.items()},
        "mission_duration_s": res.mission_duration_s, "wall_time_s": round(res.wall_time_s, 3),
        "real_time_factor": res.mission_duration_s / res.wall_time_s if res.wall_time_s > 0 else None,
        "hardware": f"{platform.processor() or platform.machine()}, {_cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _cpu_count() -> int:
    import os
    return os.cpu_count() or 1


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def _num(x, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _rejected(det: dict) -> str:
    rej = det.get("rejected") or {}
    return f"{sum(rej.values())} ({', '.join(f'{k} {v}' for k, v in sorted(rej.items()))})" if rej else "0"


def _bias_text(b: dict) -> str:
    """The back-end's DR bias (graph stats 'dr_bias') in one line: scale %, course deg, drift mm/s."""
    text = (f"scale {b['scale'] * 100:+.2f} %, course {b['course_deg']:+.2f} deg, drift "
            f"({b['drift_mps'][0] * 1000:+.1f}, {b['drift_mps'][1] * 1000:+.1f}) mm/s")
    if "distortion_measurements" in b:
        n = b["distortion_measurements"]
        text += (f"; {n} closures measure it by their submaps' distortion" if b.get("distortion_in_graph", True)
                 else f"; {n} closures carry a distortion measurement, kept out (below "
                      "backend.distortion_bias_min_closures)")
    return text


def print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="bathy-lc process", show_header=False)
    rows = [("pings (bad / without DR)", f"{summary['pings']} ({summary['pings_bad']} / {summary['pings_without_dr']})"),
            *((f"input: {k}", f"{v['count']} ({v['first_s']:.1f} .. {v['last_s']:.1f} s)")
              for k, v in summary.get("input_anomalies", {}).items()),
            ("submaps", summary["submaps"]),
            ("candidates tested", summary["detector"].get("candidates_tested", "-")),
            ("registered in the DR-nearest fallback", summary["detector"].get("dr_fallback_registrations", "-")),
            ("registered to retarget (better overlap)", summary["detector"].get("retarget_registrations", "-")),
            ("re-verified under a chained prior (closures)",
             f"{summary['detector'].get('chain_registrations', '-')} ({summary['detector'].get('chain_closures', '-')})"),
            ("chained prior: legs' sigma factor, anchors refused",
             f"{_num(summary['detector'].get('chain_leg_sigma_scale'))}, "
             f"{summary['detector'].get('chain_refused_anchors', '-')}"),
            ("chained prior: closures outside DR's gate, closures not anchored (DR's rigid gate)",
             f"{summary['detector'].get('chain_dr_implausible', '-')}, "
             f"{summary['detector'].get('chain_unanchored', '-')}"),
            ("closures accepted", summary["closures_accepted"]),
            ("closures rejected (detector)", _rejected(summary["detector"])),
            ("closures rejected (back-end)", summary["closures_rejected_by_backend"]),
            *((f"prior map {m['name']}", f"{m['submaps']} submaps ({m['features_cached']} with cached features), "
               f"{m['closures']} closures onto it") for m in summary.get("prior_maps", []))]
    if summary["consistency_rms_before_mean_m"] is not None:
        rows.append(("consistency RMS before → after",
                     f"{summary['consistency_rms_before_mean_m']:.2f} m → {summary['consistency_rms_after_mean_m']:.2f} m"))
    bias = summary.get("backend", {}).get("dr_bias")
    if bias:
        rows.append(("DR bias (estimated)", _bias_text(bias)))
    rows += [(f"time: {k}", f"{v:.1f} s") for k, v in summary["timings_s"].items()]
    rows.append(("wall time / real-time factor", f"{summary['wall_time_s']:.1f} s / "
                 f"{summary['real_time_factor'] or 0:.0f}x"))
    if summary["interrupted"]:
        rows.append(("status", "INTERRUPTED (partial results written)"))
    for k, v in rows:
        t.add_row(str(k), str(v))
    Console(stderr=True).print(t)


def write_report(report_dir, res: PipelineResult, cfg: PipelineConfig, summary: dict) -> Path:
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    dump_yaml(cfg, report_dir / "config.yaml")
    (report_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    from .figures import closure_figures, trajectory_figure

    trajectory_figure(res, report_dir / "trajectory.png")
    closure_figures(res, cfg, report_dir)
    return report_dir

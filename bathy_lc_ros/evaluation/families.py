"""Hard-seabed families: simulate several seeds per preset, run the online protocol, tabulate per family.

    python -m bathy_lc_ros.evaluation.families --presets sandwaves,flat,trench,weak_nav --seeds 0,1,2 \\
        --report results/families

For every (preset, seed): `bathy-lc simulate`, then the whole pipeline scored against ground truth
(evaluation/protocol_online.py): closures published by the detector and kept by the back-end, how many are within
the tolerance (2 m / 2 deg), gross errors (> 5 m or 5 deg), NEES of the published covariances, ATE of DR and of
the corrected trajectory, rejections by reason. Writes ``results.md`` (a table per family), ``results.json``,
``config.yaml`` (the evaluation config) and ``runs/<preset>_<seed>.json``. ALL NUMBERS ARE FROM SIMULATION.
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

COLUMNS = ("method", "seed", "submaps", "sources with overlap", "registrable", "published (correct)",
           "kept (correct) [of the rigid truth]",
           "gross kept", "recall kept (of registrable)", "NEES mean / median", "ATE DR → corrected (m)", "worse than DR", "top rejections")


# the detector's counts of the chained prior (detection/detector.py DetectorStats), kept with each run
CHAIN_STATS = ("chain_registrations", "chain_closures", "chain_dr_implausible", "chain_unanchored",
               "chain_refused_anchors")


def simulate_one(preset: str, seed: int, work: Path, sim_overrides: dict | None = None
                 ) -> tuple[Path, dict, float]:
    """→ (bag, mission metadata (revisit, dr_drift), seconds); ``sim_overrides``: SimConfig keys on top of the
    preset (``--sim-config``)."""
    from ..sim.mission import simulate_mission, write_mission_bag
    from ..sim.presets import apply_overrides, mission_preset

    t0 = time.perf_counter()
    sc = apply_overrides(mission_preset(preset, seed), sim_overrides)
    mission = simulate_mission(sc, seed)
    bag = write_mission_bag(mission, work / f"{preset}_{seed}", figure=False)
    meta = {k: mission.metadata.get(k) for k in ("revisit", "dr_drift")}
    meta["drawn"] = {"depth_m": sc.terrain.mean_depth_m + mission.metadata["terrain"].get("lowered_m", 0.0), "altitude_m": sc.survey.altitude_m,
                     "beams": sc.mbes.num_beams, "swath_deg": sc.mbes.swath_deg,
                     "range_noise_m": sc.mbes.range_noise_m, "range_noise_frac": sc.mbes.range_noise_frac,
                     "dropout": sc.mbes.dropout_prob, "outliers": sc.mbes.outlier_prob,
                     "roll_deg": sc.survey.roll_amplitude_deg, "slope_deg": sc.terrain.regional_slope_deg}
    return bag, meta, time.perf_counter() - t0


def run_one(preset: str, seed: int, cfg, work: Path, progress: bool = False, method: str = "ours",
            simulated: tuple[Path, dict, float] | None = None) -> dict:
    """One (preset, seed) through ``method``'s pipeline (evaluation/protocol_online.py), scored; ``simulated``:
    the bag of :func:`simulate_one` when it was already made (for several methods)."""
    from .protocol_online import run_online_protocol
    from .registrability import registrable_sources

    bag, meta, sim_s = simulated or simulate_one(preset, seed, work)
    r = run_online_protocol(bag, cfg, None, progress, method=method)
    s = r.summary
    kept = [e for e in r.closures if e.accepted_by_backend]
    ate_dr, ate_c = s["ate"]["dr"]["rms_m"], s["ate"]["corrected"]["rms_m"]
    rej = s["detector_stats"].get("rejected", {})
    reg = registrable_sources(r.pipeline.submaps, r.gt, r.overlap, r.positive_sources,
                              cfg.overlap.positive_min_fraction, cfg.pipeline.detection, cfg.pipeline.drift)
    covered = {e.source_id for e in kept if e.correct}
    return {
        "preset": preset, "seed": seed, "method": method, "submaps": s["submaps"], "sources_with_overlap": s["sources_with_true_overlap"],
        "registrable": len(reg.sources),
        "recall_registrable": len(covered & set(reg.sources)) / len(reg.sources) if reg.sources else float("nan"),
        "published": s["detector"]["closures"], "published_correct": s["detector"]["correct"],
        "kept": len(kept), "kept_correct": sum(e.correct for e in kept),
        "kept_correct_rigid": s["rigid_truth"]["correct"],
        "gross_published": s["gross_errors"], "gross_kept": s["gross_errors_kept"],
        "recall_kept": s["accepted_by_backend"]["recall"], "precision_kept": s["accepted_by_backend"]["precision"],
        "nees_correct": s["nees_correct"], "nees_all": s["nees_all"],
        "nees_kept": [e.nees for e in kept],
        "ate_dr_m": ate_dr, "ate_corrected_m": ate_c, "worse_than_dr": bool(ate_c > ate_dr + 1e-3),  # a millimetre: no closure kept = the DR trajectory
        "rejected": {k: int(v) for k, v in rej.items()},
        "chain": {k: s["detector_stats"].get(k) for k in CHAIN_STATS},
        "backend": r.pipeline.backend_stats,
        "errors_kept": [{"source": e.source_id, "target": e.target_id, "m": e.err_fine[0], "deg": e.err_fine[1],
                         "dr_m": e.err_dr[0], "correct": e.correct, "nees": e.nees, "rigid_m": e.err_rigid[0],
                         "rigid_off_anchors_m": e.rigid_off_anchors} for e in kept],
        "dr_error_at_revisit_m": (meta.get("revisit") or {}).get("dr_offset_median_m"),
        "mission": meta.get("drawn"),
        "simulate_s": sim_s, "pipeline_s": s["wall_time_s"], "mission_s": s["mission_duration_s"],
    }


def _fmt(v, d=2) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def family_table(runs: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in runs:
        top = ", ".join(f"{k} {v}" for k, v in sorted(r["rejected"].items(), key=lambda kv: -kv[1])
                        if k != "not_best")
        nk = [x for x in r["nees_kept"] if np.isfinite(x)]
        lines.append("| " + " | ".join([
            r.get("method", "ours"), str(r["seed"]), str(r["submaps"]), str(r["sources_with_overlap"]), str(r.get("registrable", "–")),
            f"{r['published']} ({r['published_correct']})",
            f"{r['kept']} ({r['kept_correct']})" + (f" [{r['kept_correct_rigid']}]" if "kept_correct_rigid" in r else ""),
            str(r["gross_kept"]), f"{_fmt(r['recall_kept'])} ({_fmt(r.get('recall_registrable'))})",
            f"{_fmt(float(np.mean(nk)) if nk else None, 1)} / {_fmt(float(np.median(nk)) if nk else None, 1)}",
            f"{_fmt(r['ate_dr_m'])} → {_fmt(r['ate_corrected_m'])}", "**yes**" if r["worse_than_dr"] else "no",
            top or "–"]) + " |")
    return "\n".join(lines)


def write_report(report: Path, runs: list[dict], cfg, meta: dict) -> None:
    from ..config.base import dump_yaml

    report.mkdir(parents=True, exist_ok=True)
    (report / "runs").mkdir(exist_ok=True)
    for r in runs:
        tag = "" if r.get("method", "ours") == "ours" else f"_{r['method']}"
        (report / "runs" / f"{r['preset']}_{r['seed']}{tag}.json").write_text(json.dumps(r, indent=1, default=float))
    dump_yaml(cfg, report / "config.yaml")
    (report / "results.json").write_text(json.dumps({"meta": meta, "runs": runs}, indent=1, default=float))
    out = ["# Hard seabed families (SIMULATION)", "",
           "Every mission is simulated by `bathy_lc_ros/sim` (presets in `sim/presets.py`); none of this is real "
           "survey data.", "", f"Command: `{meta['command']}`  ", f"Hardware: {meta['hardware']}; "
           f"date {meta['date']}; commit `{meta['commit']}`; wall time {meta['wall_s']:.0f} s.", "",
           "Columns: *published* = closures the detector put on `/loop_closures`; *kept* = in the back-end's graph at "
           "the end; *(correct)* = within 2 m / 2 deg of the truth; *[of the rigid truth]* = within 2 m / 2 deg of the "
           "best rigid pose of the truly placed points (evaluation/rigid_truth.py: a closure correct by it only is off "
           "by DR's distortion within the submaps, not by its registration); *gross* = more than 5 m or 5 deg off; "
           "*recall kept* = share of the source submaps that truly overlap an earlier pass and got a correct kept "
           "closure (in brackets: of the *registrable* ones, those the seabed constrains at the true pose well enough to pass "
           "the verifier's degeneracy and landscape-ambiguity tests, evaluation/registrability.py: about the "
           "ceiling of any front-end under this verification); NEES over the kept closures (a consistent 6-DoF covariance averages 6); ATE over the whole DR "
           "and corrected trajectories.", ""]
    for preset in dict.fromkeys(r["preset"] for r in runs):
        rs = [r for r in runs if r["preset"] == preset]
        out += [f"## {preset}", "", family_table(rs), ""]
        if preset.endswith("+rand"):
            out.append("Drawn per seed (sim/randomize.py): " + "; ".join(
                f"seed {r['seed']}: {m['depth_m']:.0f} m deep, {m['altitude_m']:.0f} m altitude, {m['beams']} beams "
                f"over {m['swath_deg']:.0f} deg, range noise {m['range_noise_m']:.2f} m + {100 * m['range_noise_frac']:.2f} %, "
                f"dropout {m['dropout']:.2f}, outliers {m['outliers']:.3f}, roll {m['roll_deg']:.1f} deg, slope "
                f"{m['slope_deg']:.1f} deg" for r in rs if r.get("method", "ours") == "ours" and (m := r.get("mission"))))
            out.append("")
        bad = [(r.get("method", "ours"), e) for r in rs for e in r["errors_kept"] if not e["correct"]]
        if bad:
            out.append("Kept closures outside 2 m / 2 deg: " + "; ".join(
                f"{m} {e['source']}→{e['target']} {e['m']:.2f} m / {e['deg']:.2f}° (DR {e['dr_m']:.1f} m)"
                for m, e in bad))
            out.append("")
    if meta.get("skipped"):
        out += ["Not run (a drawn variant the simulator cannot fly, or a bag the pipeline cannot use): " + "; ".join(
            f"{k['preset']} seed {k['seed']}: {k['reason']}" for k in meta["skipped"]), ""]
    (report / "results.md").write_text("\n".join(out) + "\n")


def git_commit() -> str:
    """HEAD's short hash, with ``+dirty`` when tracked files differ from it."""
    import subprocess

    here = Path(__file__).parent
    run = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, cwd=here).stdout.strip()  # noqa: E731
    head = run("rev-parse", "--short", "HEAD")
    return head + ("+dirty" if head and run("status", "--porcelain", "--untracked-files=no") else "")


def main(argv=None) -> int:
    import yaml

    from ..config.base import ConfigError, read_yaml
    from ..config.evaluation import ONLINE_METHODS, load_evaluation_config
    from ..io.bags import BagError
    from ..io.outputs import StagedOutput
    from ..sim.presets import apply_overrides, mission_preset

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="sandwaves,flat,trench,weak_nav", help="comma-separated presets; "
                   "PRESET+rand: that preset with its depth, sonar, noise, slope and relief drawn per seed "
                   "(sim/randomize.py)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--methods", default="ours", help="online methods, comma-separated (ours, dr_gicp, pss), each "
                   "on the same simulated missions")
    p.add_argument("--config", type=Path, help="EvaluationConfig YAML")
    p.add_argument("--sim-config", type=Path, help="simulator YAML on top of every preset (the keys of `bathy-lc "
                   "simulate --config`, e.g. a DR drift or a sonar), written beside the results")
    p.add_argument("--report", type=Path, required=True)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--rewrite", action="store_true", help="re-render results.md from the report's results.json")
    a = p.parse_args(argv)
    if a.rewrite:
        data = json.loads((a.report / "results.json").read_text())
        for r in data["runs"]:
            r["worse_than_dr"] = bool(r["ate_corrected_m"] > r["ate_dr_m"] + 1e-3)
        write_report(a.report, data["runs"], load_evaluation_config(a.config), data["meta"])
        return 0
    try:
        cfg = load_evaluation_config(a.config)
        sim_overrides = read_yaml(a.sim_config) if a.sim_config else None
        if sim_overrides is not None:
            apply_overrides(mission_preset(a.presets.split(",")[0], 0), sim_overrides)  # bad keys: an error now
    except ConfigError as e:
        p.error(str(e))
    commit = git_commit()  # the code that runs, not the one checked out when it ends
    presets = [s for s in a.presets.split(",") if s]
    seeds = [int(s) for s in a.seeds.split(",") if s]
    methods = [m for m in a.methods.split(",") if m]
    bad = [m for m in methods if m not in ONLINE_METHODS]
    if bad or not methods:
        p.error(f"--methods: {', '.join(bad) or 'none given'}: choose from {', '.join(ONLINE_METHODS)}")
    staged = StagedOutput(a.report, "families-report", overwrite=a.overwrite, create=True, flag="--report",
                          command="evaluation.families")
    t0, runs, skipped = time.perf_counter(), [], []
    try:
        with tempfile.TemporaryDirectory(prefix="bathy_families_") as tmp:
            for preset in presets:
                for seed in seeds:
                    try:
                        sim = simulate_one(preset, seed, Path(tmp), sim_overrides)
                    except ConfigError as e:  # a drawn variant the simulator cannot fly: reported, not fatal
                        skipped.append({"preset": preset, "seed": seed, "reason": str(e)})
                        print(f"{preset} seed {seed}: not simulated: {e}", flush=True)
                        continue
                    for method in methods:
                        try:
                            r = run_one(preset, seed, cfg, Path(tmp), method=method, simulated=sim)
                        except BagError as e:  # e.g. a drawn sonar too sparse for submaps.min_points
                            skipped.append({"preset": preset, "seed": seed, "method": method, "reason": str(e)})
                            print(f"{preset} seed {seed} {method}: no result: {e}", flush=True)
                            continue
                        runs.append(r)
                        print(f"{preset} seed {seed} {method}: kept {r['kept']} ({r['kept_correct']} correct, "
                              f"{r['gross_kept']} gross), ATE {r['ate_dr_m']:.2f} -> {r['ate_corrected_m']:.2f} m, "
                              f"{r['pipeline_s']:.0f} s", flush=True)
        meta = {"command": "python -m bathy_lc_ros.evaluation.families --presets " + ",".join(presets)
                + " --seeds " + ",".join(map(str, seeds))
                + ("" if methods == ["ours"] else " --methods " + ",".join(methods))
                + (f" --config {a.config}" if a.config else "")
                + (f" --sim-config {a.sim_config}" if a.sim_config else "")
                + f" --report {a.report}",
                "hardware": f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores",
                "date": time.strftime("%Y-%m-%d %H:%M"), "commit": commit, "wall_s": time.perf_counter() - t0,
                "skipped": skipped, "sim_overrides": sim_overrides}
        write_report(staged.work_path, runs, cfg, meta)
        if sim_overrides is not None:
            (staged.work_path / "sim_config.yaml").write_text(yaml.safe_dump(sim_overrides, sort_keys=False))
        staged.commit()
    finally:
        staged.abort()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Back-end replay: record the detector's closures of family runs once, then re-run only the back-end on them.

    python bench/backend_replay.py record --presets low_relief,flat,trench,sandwaves,weak_nav --seeds 0,1,2 \\
        --out out/replay
    python bench/backend_replay.py replay --runs out/replay \\
        --variant tenth:pipeline.backend.dr_residual_fraction=0.1 [--closures truth] [--report out/replay_report]

``record`` simulates each (preset, seed) (evaluation/families.py), runs the pipeline (ours, the evaluation config)
and pickles what the back-end saw: the submaps (with points, for the self-check), the closures the detector offered
in order, the DR and ground-truth trajectories and the simulator's DR error model. ``replay`` feeds them to a fresh
PoseGraph + SelfCheckedGraph in the pipeline's order (pipeline/offline.py) under a back-end config and prints the ATE
per run, and the DR bias the graph estimated next to the simulator's. ``--closures`` replaces the closures' poses by
the truth (wholly, rotation or translation only) with their covariances unchanged: how much of the ATE is closure
error and how much is the back-end. A default replay reproduces the recorded ATE (checked, printed). SIMULATION.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from bathy_lc_ros.backend import PoseGraph
from bathy_lc_ros.backend.self_check import SelfCheckedGraph
from bathy_lc_ros.config.evaluation import EvaluationConfig, load_evaluation_config
from bathy_lc_ros.config.base import flatten, from_dict, to_dict, unflatten
from bathy_lc_ros.evaluation.ground_truth import GroundTruth
from bathy_lc_ros.evaluation.metrics import ate
from bathy_lc_ros.geometry import inv


def record(presets: list[str], seeds: list[int], out: Path, config: Path | None,
           sim_config: Path | None = None) -> None:
    import tempfile

    from bathy_lc_ros.config.base import read_yaml
    from bathy_lc_ros.evaluation.families import simulate_one
    from bathy_lc_ros.evaluation.protocol_online import RecordingPipeline, evaluate_online
    from bathy_lc_ros.sim.presets import apply_overrides, mission_preset

    cfg = load_evaluation_config(config)
    sim = read_yaml(sim_config) if sim_config else None
    out.mkdir(parents=True, exist_ok=True)
    for preset in presets:
        for seed in seeds:
            path = out / f"{preset}_{seed}.pkl"
            if path.exists():
                print(f"{path.name}: recorded already", flush=True)
                continue
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                bag, _meta, _ = simulate_one(preset, seed, Path(tmp), sim)
                gt = GroundTruth.from_bag(bag, cfg.pipeline.topics.gt_odom)
                pipe = RecordingPipeline(cfg.pipeline, None)
                res = pipe.run(bag, None, progress=False)
            ev = evaluate_online(res, gt, cfg, pipe.outcomes, pipe.detected)
            rec = {"preset": preset, "seed": seed, "config": to_dict(cfg), "submaps": res.submaps,
                   "offered": pipe.detected, "dr": res.dr, "gt": gt.traj,
                   "true_dr": to_dict(apply_overrides(mission_preset(preset, seed), sim).dr),
                   "ate_dr_m": ev.summary["ate"]["dr"]["rms_m"],
                   "ate_corrected_m": ev.summary["ate"]["corrected"]["rms_m"],
                   "backend": res.backend_stats}
            tmp_path = path.with_suffix(".tmp")
            tmp_path.write_bytes(pickle.dumps(rec))
            tmp_path.replace(path)
            print(f"{path.name}: {len(res.submaps)} submaps, {len(pipe.detected)} closures offered, ATE DR "
                  f"{rec['ate_dr_m']:.2f} -> {rec['ate_corrected_m']:.2f} m ({time.perf_counter() - t0:.0f} s)",
                  flush=True)


def _closures(rec: dict, gt: GroundTruth, which: str, cov_scale: float) -> list:
    """The recorded closures, their poses replaced by the truth as ``which`` says, covariances times ``cov_scale``."""
    by_id = {s.id: s for s in rec["submaps"]}
    out = []
    for lc in rec["offered"]:
        if which == "detector":
            out.append(dataclasses.replace(lc, covariance=np.asarray(lc.covariance) * cov_scale))
            continue
        T_true = gt.relative(by_id[lc.target_id].stamp_ns, by_id[lc.source_id].stamp_ns)
        T = np.array(lc.T_target_source, dtype=float)
        if which in ("truth", "true_rotation"):
            T[:3, :3] = T_true[:3, :3]
        if which in ("truth", "true_translation"):
            T[:3, 3] = T_true[:3, 3]
        out.append(dataclasses.replace(lc, T_target_source=T, covariance=np.asarray(lc.covariance) * cov_scale))
    return out


def _with_distortion(rec: dict, closures: list, path: Path, mode: str) -> list:
    """The closures with the (shear, stretch) the verifier's distortion refinement measures for them
    (detection/verify.py ``_accept``: GICP from the recorded pose, then verification/refine.py), cached next to the
    recording. ``mode``: ``full``, or ``shear`` (the stretch left out)."""
    from bathy_lc_ros.detection.registration import gicp_align
    from bathy_lc_ros.verification.refine import refine_with_distortion
    from bathy_lc_ros.verification.surface import build_surface

    cfg = from_dict(EvaluationConfig, rec["config"])
    det, frac = cfg.pipeline.detection, cfg.pipeline.drift.horizontal_fraction
    v = det.verification
    sig = (v.distortion_prior_factor * frac, 0.5 * v.distortion_prior_factor * frac)
    cache = path.with_suffix(".distortion.pkl")
    if cache.exists():
        meas = pickle.loads(cache.read_bytes())
    else:
        by_id = {s.id: s for s in rec["submaps"]}
        meas = []
        for lc in rec["offered"]:
            s, t = by_id[lc.source_id], by_id[lc.target_id]
            surf = build_surface(np.asarray(t.points, dtype=float))
            T0 = gicp_align(s.points, t.points, lc.T_target_source, det.registration).T_target_source
            rf = refine_with_distortion(surf.points, surf.normals, np.asarray(s.points, dtype=float)[::2], T0,
                                        sigma_shear=sig[0], sigma_stretch=sig[1], tau=v.fit_tau_m,
                                        max_dist=v.fit_max_dist_m, sigma_n=0.05)
            ok = (rf.distortion_cov is not None and abs(rf.shear) <= v.distortion_max_sigmas * sig[0]
                  and abs(rf.stretch) <= v.distortion_max_sigmas * sig[1])
            meas.append((rf.shear, rf.stretch, rf.distortion_cov) if ok else None)
        cache.write_bytes(pickle.dumps(meas))
    out = []
    for lc, m in zip(closures, meas):
        if m is None:
            out.append(lc)
            continue
        C = m[2] * v.distortion_sigma_scale ** 2
        if mode == "shear":
            C = np.diag([C[0, 0], 1e2])  # the stretch: no information
        out.append(dataclasses.replace(lc, distortion=np.array(m[:2]), distortion_covariance=C))
    return out


def replay_one(rec: dict, backend_cfg, drift_cfg, radius_m: float, closures: list) -> dict:
    """The pipeline's back-end calls (pipeline/offline.py ``_record_submap`` / ``_on_submap``) on recorded input."""
    graph = PoseGraph(backend_cfg, drift_cfg)
    check = SelfCheckedGraph(backend_cfg, radius_m)
    by_source: dict[int, list] = {}
    for lc in closures:
        by_source.setdefault(lc.source_id, []).append(lc)
    for sm in rec["submaps"]:
        graph.add_submap(sm.id, sm.stamp_ns, sm.T_odom_submap, travelled_m=sm.travelled_m)
        check.add_submap(sm)
        added: list[tuple[int, int]] = []
        for lc in by_source.get(sm.id, ()):
            graph.add_loop_closure(lc)
            added += [p for p in graph.last_changes.added if p not in added]
        check.after_closures(graph, added)
    graph.optimized_poses()  # as pipeline/offline.py _finish
    corrected = graph.corrected_trajectory(rec["dr"])
    gt = GroundTruth(rec["gt"])
    g0, g1 = int(gt.traj.stamps_ns[0]), int(gt.traj.stamps_ns[-1])
    st = np.asarray(corrected.stamps_ns, dtype=np.int64)
    k = (st >= g0) & (st <= g1)
    bias = graph.dr_bias()
    kept = [p for p, s in graph.closure_status().items() if s == "kept"]
    return {"ate_m": ate(np.asarray(corrected.poses)[k], gt.at(st[k])).rms_m, "bias": bias, "kept": len(kept),
            "dr_scale": graph.stats.get("dr_scale")}


def _config_with(cfg, sets: list[str]):
    """``cfg`` with dotted ``key=value`` overrides (keys under the EvaluationConfig, e.g.
    pipeline.backend.dr_residual_fraction=0.1), validated like a YAML."""
    flat = flatten(cfg)
    for s in sets:
        key, _, val = s.partition("=")
        if key not in flat:
            raise SystemExit(f"--variant {s}: no config key {key}")
        old = flat[key]
        flat[key] = val.lower() in ("1", "true", "yes") if isinstance(old, bool) else type(old)(val)
    return from_dict(type(cfg), unflatten(flat))


def _scale_text(d) -> str:
    """', k 0.10/0.10 e0.7 x1': the learned DR scales in force (random walk / bias), the closures' evidence and the
    rebuilds (backend.dr_scale_learning); '' if off."""
    if not d:
        return ""
    ev = "-" if d["evidence"] is None else f"{d['evidence']:.1f}"
    return f", k {d['walk']:.2f}/{d['bias']:.2f} e{ev} x{d['rebuilds']}"


def _bias_text(b) -> str:
    if b is None:
        return "-"
    return f"{b.scale * 100:+.2f} % / {math.degrees(b.course_rad):+.2f} deg"


def replay(runs: Path, variants: list[tuple[str, list[str]]], which: str, cov_scale: float = 1.0, only: str = "",
           distortion: str = "none") -> tuple[list[dict], dict]:
    """Every recording under ``runs`` through the back-end of each variant (name, overrides) → (one row per run,
    the first recording's evaluation config: the base the variants override)."""
    rows, base = [], None
    paths = sorted(p for p in runs.glob(f"{only}*.pkl") if not p.name.endswith(".distortion.pkl"))
    if not paths:
        raise SystemExit(f"{runs}: no recordings (*.pkl) to replay; run `record` first")
    for path in paths:
        rec = pickle.loads(path.read_bytes())
        base = base or rec["config"]
        gt = GroundTruth(rec["gt"])
        closures = _closures(rec, gt, which, cov_scale)
        if distortion != "none":
            closures = _with_distortion(rec, closures, path, distortion)
        td = rec["true_dr"]
        row = {"run": path.stem, "ate_dr_m": rec["ate_dr_m"], "recorded_m": rec["ate_corrected_m"],
               "offered": len(closures),
               "simulator_bias": f"{td['velocity_scale_error'] * 100:+.2f} % / {td['heading_bias_deg']:+.2f} deg",
               "variants": {}}
        for name, sets in variants:
            cfg = _config_with(from_dict(EvaluationConfig, rec["config"]), sets)
            r = replay_one(rec, cfg.pipeline.backend, cfg.pipeline.drift, cfg.pipeline.submaps.radius_m, closures)
            row["variants"][name] = {"ate_m": r["ate_m"], "kept": r["kept"], "bias": _bias_text(r["bias"]),
                                     "dr_scale": r["dr_scale"]}
        rows.append(row)
        print(f"{row['run']:16s} DR {row['ate_dr_m']:6.2f}  recorded {row['recorded_m']:6.2f}  " + "  ".join(
            f"{n} {v['ate_m']:6.2f} ({v['kept']}/{row['offered']}{_scale_text(v['dr_scale'])})"
            for n, v in row["variants"].items()), flush=True)
    names = [n for n, _ in variants]
    print("sum ATE (m): DR {:.2f}  recorded {:.2f}  ".format(sum(r["ate_dr_m"] for r in rows),
                                                            sum(r["recorded_m"] for r in rows))
          + "  ".join(f"{n} {sum(r['variants'][n]['ate_m'] for r in rows):.2f}" for n in names) + "  (SIMULATION)")
    return rows, base


def write_report(report: Path, rows: list[dict], variants: list[tuple[str, list[str]]], meta: dict,
                 base_config: dict) -> None:
    import json

    from bathy_lc_ros.config.base import dump_yaml

    names = [n for n, _ in variants]
    out = ["# Back-end replay (SIMULATION)", "",
           "The detector's closures of simulated missions (bathy_lc_ros/sim), recorded once, fed to the back-end "
           "of each variant in the pipeline's order (`bench/backend_replay.py`). ATE over the whole corrected "
           "trajectory, m; bias: the estimated DVL scale error / course bias (the simulator's in the last column).",
           "", f"Command: `{meta['command']}` (recordings: `python bench/backend_replay.py record --presets P "
           "--seeds S --out DIR`, not committed: 20-40 MB each)  ", f"Commit `{meta['commit']}`, {meta['date']}; closures: "
           f"{meta['closures']}.", "", "Variants:", ""]
    out += [f"- **{n}**: " + (", ".join(f"`{s}`" for s in sets) or "the defaults") for n, sets in variants]
    out += ["", "| run | ATE DR | recorded | " + " | ".join(f"{n} ATE (kept) | {n} bias" for n in names)
            + " | simulator bias |", "|---" * (3 + 2 * len(names) + 1) + "|"]
    for r in rows:
        out.append(f"| {r['run']} | {r['ate_dr_m']:.2f} | {r['recorded_m']:.2f} | " + " | ".join(
            f"{r['variants'][n]['ate_m']:.2f} ({r['variants'][n]['kept']}/{r['offered']}) | {r['variants'][n]['bias']}"
            for n in names) + f" | {r['simulator_bias']} |")
    out.append(f"| **sum** | {sum(r['ate_dr_m'] for r in rows):.2f} | {sum(r['recorded_m'] for r in rows):.2f} | "
               + " | ".join(f"{sum(r['variants'][n]['ate_m'] for r in rows):.2f} | " for n in names) + " |")
    out.append("| runs better than recorded | | | " + " | ".join(
        f"{sum(r['variants'][n]['ate_m'] < r['recorded_m'] - 0.01 for r in rows)} of {len(rows)} | " for n in names)
        + " |")
    report.mkdir(parents=True, exist_ok=True)
    (report / "results.md").write_text("\n".join(out) + "\n")
    (report / "results.json").write_text(json.dumps({"meta": meta, "variants": dict(variants), "runs": rows},
                                                    indent=1))
    dump_yaml(from_dict(EvaluationConfig, base_config), report / "config.yaml")  # what the variants override


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--presets", required=True)
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--config", type=Path, default=None, help="evaluation config YAML (default: the defaults)")
    r.add_argument("--sim-config", type=Path, default=None, help="simulator YAML on top of every preset "
                   "(as evaluation.families --sim-config)")
    q = sub.add_parser("replay")
    q.add_argument("--runs", type=Path, required=True)
    q.add_argument("--variant", action="append", default=[], metavar="NAME[:KEY=VAL,...]",
                   help="a back-end variant to replay, e.g. tenth:pipeline.backend.dr_residual_fraction=0.1 "
                   "(keys of the EvaluationConfig; repeatable; 'default' is always first)")
    q.add_argument("--closures", default="detector", choices=("detector", "truth", "true_rotation",
                                                              "true_translation"))
    q.add_argument("--cov-scale", type=float, default=1.0, help="multiply the closures' covariances by this")
    q.add_argument("--only", default="", help="replay the runs whose name starts with this")
    q.add_argument("--distortion", default="none", choices=("none", "full", "shear"),
                   help="give the closures the DR distortion (shear, stretch) the verifier measures (for "
                   "backend.distortion_bias; computed once per recording and cached); shear: the stretch left out")
    q.add_argument("--report", type=Path, help="write results.md / results.json here (a new folder)")
    a = p.parse_args(argv)
    if a.cmd == "record":
        record(a.presets.split(","), [int(s) for s in a.seeds.split(",")], a.out, a.config, a.sim_config)
        return 0
    variants = [("default", [])]
    for v in a.variant:
        name, _, sets = v.partition(":")
        variants.append((name, [s for s in sets.split(",") if s]))
    staged = None
    if a.report:
        from bathy_lc_ros.io.outputs import StagedOutput
        staged = StagedOutput(a.report, "backend-replay-report", create=True, flag="--report",
                              command="bench/backend_replay.py")
    from bathy_lc_ros.evaluation.families import git_commit
    commit = git_commit()  # the code that replays, before it does
    rows, base = replay(a.runs, variants, a.closures, a.cov_scale, a.only, a.distortion)
    if staged is not None:
        meta = {"command": "python bench/backend_replay.py " + " ".join(argv or sys.argv[1:]), "commit": commit,
                "date": time.strftime("%Y-%m-%d %H:%M"),
                "closures": a.closures + (f", covariances x {a.cov_scale:g}" if a.cov_scale != 1.0 else "")
                + ("" if a.distortion == "none" else f", with their DR distortion ({a.distortion})")}
        try:
            write_report(staged.work_path, rows, variants, meta, base)
            staged.commit()
        finally:
            staged.abort()
    return 0


if __name__ == "__main__":
    sys.exit(main())

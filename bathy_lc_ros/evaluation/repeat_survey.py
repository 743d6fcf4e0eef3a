"""Repeat surveys onto a prior map: simulate a mission and a repeat of it, process the first, process the repeat
with the first's output bag as its prior map, and score the closures onto it with both missions' ground truth.

    python -m bathy_lc_ros.evaluation.repeat_survey --cases demo:1:2:60:0:20,demo:1:2:60:150:200 \\
        --report results/prior_map

A case is ``preset:prior_seed:repeat_seed:line_offset_m:start_error_m:offset_bound_m`` (the repeat's lines shifted
``line_offset_m`` across-track, its DR started ``start_error_m`` from the truth, `--prior-map-offset-m` =
``offset_bound_m``). Writes ``results.md``, ``results.json``, ``config.yaml``, ``runs/<case>.json`` and
``<case>.png`` (tracks and closures). ALL NUMBERS ARE FROM SIMULATION.
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

COLUMNS = ("case", "submaps (overlapping the prior map)", "closures onto it (correct)", "wrong", "recall",
           "within-mission closures", "ATE DR → corrected (m)", "ratio", "final error DR → corrected (m)", "time (s)")


def parse_case(text: str) -> dict:
    parts = text.split(":")
    if len(parts) != 6:
        raise ValueError(f"case {text!r}: expected preset:prior_seed:repeat_seed:line_offset_m:start_error_m:"
                         f"offset_bound_m")
    p, a, b, lo, se, ob = parts
    return {"preset": p, "prior_seed": int(a), "seed": int(b), "line_offset_m": float(lo),
            "start_error_m": float(se), "offset_bound_m": float(ob), "name": text.replace(":", "_")}


def _simulate(preset: str, seed: int, out: Path, repeat: dict | None = None) -> Path:
    from ..sim.mission import simulate_mission, write_mission_bag
    from ..sim.presets import get_preset

    cfg = get_preset(preset)
    if repeat:
        cfg = replace(cfg, repeat=replace(cfg.repeat, **repeat))
    if not (out / "metadata.yaml").is_file():
        write_mission_bag(simulate_mission(cfg, seed), out, figure=False)
    return out


def run_case(case: dict, cfg, work: Path) -> tuple[dict, object]:
    from ..evaluation.ground_truth import GroundTruth
    from ..pipeline import OfflinePipeline
    from .prior_map import evaluate_prior_map

    t0 = time.perf_counter()
    prior_bag = _simulate(case["preset"], case["prior_seed"], work / f"{case['preset']}_{case['prior_seed']}")
    prior_out = work / f"{case['preset']}_{case['prior_seed']}_out"
    if not prior_out.exists():
        OfflinePipeline(cfg.pipeline).run(prior_bag, prior_out, progress=False)
    bag = _simulate(case["preset"], case["seed"], work / case["name"],
                    dict(of_seed=case["prior_seed"], line_offset_m=case["line_offset_m"],
                         start_error_m=case["start_error_m"]))
    pcfg = replace(cfg.pipeline, prior_map=replace(cfg.pipeline.prior_map, bags=(str(prior_out),),
                                                   offset_m=case["offset_bound_m"]))
    t1 = time.perf_counter()
    res = OfflinePipeline(pcfg).run(bag, None, progress=False)
    wall = time.perf_counter() - t1
    out = evaluate_prior_map(res, GroundTruth.from_bag(bag), [GroundTruth.from_bag(prior_bag)], replace(cfg, pipeline=pcfg))
    out.update(case=case, wall_s=wall, total_s=time.perf_counter() - t0,
               detector={k: v for k, v in res.detector_stats.items() if k in ("prior_candidates_tested",
                                                                              "prior_closures", "rejected")})
    return out, (res, GroundTruth.from_bag(bag))


def figure(out: dict, res, gt, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 7))
    prior = np.array([t.T_odom_submap[:2, 3] for pm in res.prior_maps for t in pm.submaps])
    ax.plot(prior[:, 0], prior[:, 1], ".", color="0.6", ms=4, label="prior map submaps (corrected)")
    G = gt.at(res.dr.stamps_ns)
    ax.plot(G[:, 0, 3], G[:, 1, 3], "--", color="k", lw=0.8, label="ground truth")
    ax.plot(res.dr.poses[:, 0, 3], res.dr.poses[:, 1, 3], "-", color="tab:blue", lw=1, label="DR")
    ax.plot(res.corrected.poses[:, 0, 3], res.corrected.poses[:, 1, 3], "-", color="tab:orange", lw=1,
            label="corrected onto the prior map")
    poses = res.submap_poses_map
    tgt = {t.id: t for pm in res.prior_maps for t in pm.submaps}
    for c in out["closure_list"]:
        lc = next(x for x in res.closures if x.source_id == c["source_id"] and x.target_map == c["map"])
        a, b = poses[lc.source_id][:2, 3], tgt[lc.target_id].T_odom_submap[:2, 3]
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="tab:green" if c["correct"] else "red", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{out['case']['name']} (SIMULATION): {out['correct']}/{out['closures']} closures onto the prior "
                 f"map correct, ATE {out['ate_dr_m']:.1f} → {out['ate_corrected_m']:.1f} m", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def row(o: dict) -> list[str]:
    return [o["case"]["name"], f"{o['submaps']} ({o['positive_sources']})", f"{o['closures']} ({o['correct']})",
            str(o["wrong"]), f"{o['recall']:.2f}", str(o["within_mission_closures"]),
            f"{o['ate_dr_m']:.1f} → {o['ate_corrected_m']:.1f}", f"{o['ate_ratio']:.2f}",
            f"{o['final_error_dr_m']:.1f} → {o['final_error_corrected_m']:.1f}", f"{o['wall_s']:.0f}"]


def main(argv=None) -> int:
    from ..config.base import dump_yaml
    from ..config.evaluation import EvaluationConfig
    from ..io.outputs import StagedOutput
    from ..progress import progress_bar

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", required=True, help="comma-separated preset:prior_seed:repeat_seed:line_offset_m:"
                                                   "start_error_m:offset_bound_m")
    ap.add_argument("--report", type=Path, required=True)
    ap.add_argument("--work", type=Path, help="keep the simulated bags here (default: a temporary folder)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    cases = [parse_case(c) for c in args.cases.split(",") if c]
    cfg = EvaluationConfig()
    staged = StagedOutput(args.report, "report", overwrite=args.overwrite, create=True, command="repeat_survey")
    try:
        rep = staged.work_path
        (rep / "runs").mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            work = args.work or Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            results = []
            for case in progress_bar(cases, desc="repeat surveys", unit="case"):
                o, (res, gt) = run_case(case, cfg, work)
                figure(o, res, gt, rep / f"{case['name']}.png")
                (rep / "runs" / f"{case['name']}.json").write_text(json.dumps(o, indent=1, default=float))
                results.append({k: v for k, v in o.items() if k != "closure_list"})
        dump_yaml(cfg, rep / "config.yaml")
        (rep / "results.json").write_text(json.dumps(results, indent=1, default=float))
        lines = ["# Repeat surveys onto a prior map (SIMULATION)", "",
                 f"`python -m bathy_lc_ros.evaluation.repeat_survey --cases {args.cases} --report {args.report}` "
                 f"on {platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}.", "",
                 "Case = preset : prior seed : repeat seed : line offset (m) : DR start error (m) : "
                 "`--prior-map-offset-m`. Submaps overlapping the prior map by ground truth; a closure is correct "
                 "within 2 m / 2 deg of the true relative pose; recall = overlapping submaps with a correct "
                 "closure onto the prior map; ATE without alignment (both missions' truth share the world frame).",
                 "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
        lines += ["| " + " | ".join(row(o)) + " |" for o in results]
        (rep / "results.md").write_text("\n".join(lines) + "\n")
        staged.commit()
    finally:
        staged.abort()
    print((args.report / "results.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

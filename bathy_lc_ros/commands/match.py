"""`bathy-lc match SOURCE TARGET`: loop-closure decision and registration of two point-cloud files.

Without poses the clouds are taken as georeferenced (a common ENU frame, z up, depth = -z): each becomes a
submap whose frame sits at its xy centroid (z = 0, so absolute depths are kept). With ``--source-pose`` /
``--target-pose`` (4x4 text or .npy, T_odom_submap) the clouds are in their own submap frames.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NAME = "match"
HELP = "decide whether two point clouds close a loop, and register them"


def add_arguments(p) -> None:
    p.add_argument("source", type=Path, help="source cloud (.pcd .ply .xyz .txt .csv .npy)")
    p.add_argument("target", type=Path, help="target cloud")
    p.add_argument("--source-pose", type=Path, help="T_odom_source (4x4) if the cloud is in its own frame")
    p.add_argument("--target-pose", type=Path, help="T_odom_target (4x4) if the cloud is in its own frame")
    p.add_argument("--weights", type=Path, help="network weights (.safetensors); default: shipped weights")
    p.add_argument("--config", type=Path, help="PipelineConfig YAML (uses its detection/submaps sections)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def _as_submap(P: np.ndarray, T: np.ndarray | None, sid: int, cfg):
    from .. import geometry as geo
    from ..ingest.submaps import downsample
    from ..types import Submap

    if T is None:
        c = P.mean(axis=0)
        T = geo.make_T(t=[c[0], c[1], 0.0])
        P = geo.transform_points(geo.inv(T), P)
    rng = np.random.default_rng(cfg.submaps.seed)
    P = downsample(P, cfg.submaps, rng)
    return Submap(sid, sid, T, sid, sid, P.astype(np.float32), travelled_m=0.0)


def run(args) -> int:
    from dataclasses import replace

    from .. import geometry as geo
    from ..detection.detector import LoopClosureDetector
    from ..io.cloud_files import read_cloud, read_pose
    from ..pipeline import default_embedder
    from .process import load_pipeline_config

    cfg = load_pipeline_config(args.config, args.weights)
    # Two given clouds: test the pair whatever their distance or order.
    cand = replace(cfg.detection.candidates, exclude_last_k=0, exclude_travel_m=0.0,
                   search_radius_base_m=1e9, search_radius_max_m=1e9)
    det_cfg = replace(cfg.detection, candidates=cand)
    T_s = read_pose(args.source_pose) if args.source_pose else None
    T_t = read_pose(args.target_pose) if args.target_pose else None
    target = _as_submap(read_cloud(args.target), T_t, 0, cfg)
    source = _as_submap(read_cloud(args.source), T_s, 1, cfg)
    detector = LoopClosureDetector(det_cfg, default_embedder(cfg))
    detector.add_submap(target)
    closures = detector.add_submap(source)
    outcome = detector.last_outcomes[0] if detector.last_outcomes else None
    T_prior = geo.inv(target.T_odom_submap) @ source.T_odom_submap
    result = {
        "loop_closure": bool(closures),
        "status": outcome.status if outcome else "no_candidate",
        "num_matches": int(outcome.num_matches) if outcome else 0,
        "consistency_rms_before_m": _f(outcome.consistency_rms_before) if outcome else None,
        "consistency_rms_after_m": _f(outcome.consistency_rms_after) if outcome else None,
        "T_target_source": closures[0].T_target_source.round(6).tolist() if closures else None,
        "T_target_source_prior": T_prior.round(6).tolist(),
        "T_odom_target": target.T_odom_submap.round(6).tolist(),
        "T_odom_source": source.T_odom_submap.round(6).tolist(),
    }
    if closures:
        dt, dr = geo.pose_error(closures[0].T_target_source, T_prior)
        result["correction_m"], result["correction_deg"] = round(dt, 4), round(dr, 4)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"loop closure: {'YES' if closures else 'no'} ({result['status']}, {result['num_matches']} matches)")
        if outcome and np.isfinite(outcome.consistency_rms_before):
            print(f"consistency RMS: {outcome.consistency_rms_before:.3f} m (given poses) -> "
                  f"{outcome.consistency_rms_after:.3f} m (registered)")
        if closures:
            print("T_target_source:\n" + np.array2string(closures[0].T_target_source, precision=4, suppress_small=True))
    return 0


def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)

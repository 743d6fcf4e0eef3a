"""`bathy-lc process INPUT_BAG --output OUTPUT_BAG`: the offline pipeline over a mission bag."""
from __future__ import annotations

import signal
from pathlib import Path

NAME = "process"
HELP = "detect loop closures in a mission bag, optimise the pose graph, write an output bag (+ report)"


def add_arguments(p) -> None:
    p.add_argument("input_bag", type=Path, help="rosbag2 directory (mcap or sqlite3) per the input contract")
    p.add_argument("--output", type=Path, required=True, help="output bag directory (mcap)")
    p.add_argument("--config", type=Path, help="PipelineConfig YAML (see launch_scripts/params/default.yaml)")
    p.add_argument("--weights", type=Path, help="network weights (.safetensors); default: the shipped weights")
    p.add_argument("--report", type=Path, help="write summary.json, the config and PNG figures here")
    p.add_argument("--prior-map", type=Path, action="append", default=None, metavar="OUTPUT_BAG",
                   help="an earlier mission's output bag to close loops onto (repeatable; its corrected submap "
                        "poses are held fixed); adds to prior_map.bags of --config")
    p.add_argument("--prior-map-offset-m", type=float, default=None, metavar="M",
                   help="bound on the unknown horizontal offset between this mission's odom frame and the prior "
                        "maps' frame (default prior_map.offset_m: 20 m, a surface GNSS fix)")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="output bag storage")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an output bag / report this tool wrote (never anything else)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def load_pipeline_config(config_path, weights=None, prior_maps=None, prior_map_offset_m=None):
    from dataclasses import replace

    from ..config.base import validate
    from ..config.pipeline import load_pipeline_config as load
    cfg = load(config_path)
    if prior_maps or prior_map_offset_m is not None:
        pm = cfg.prior_map
        pm = replace(pm, bags=tuple(pm.bags) + tuple(str(p) for p in prior_maps or ()),
                     offset_m=pm.offset_m if prior_map_offset_m is None else float(prior_map_offset_m))
        cfg = replace(cfg, prior_map=pm)
        validate(cfg)
    if weights is not None:
        if not Path(weights).is_file():
            raise FileNotFoundError(f"weights file not found: {weights}")
        cfg = replace(cfg, embedding=replace(cfg.embedding, weights=str(weights)))
    return cfg


def stage_outputs(args, inputs: list) -> list:
    """The staged output bag and report (checked, locked and probed before any work starts)."""
    from ..io.outputs import StagedOutput, check_disjoint

    if args.report is not None:
        check_disjoint(args.output, "--output", args.report, "--report")
    staged = [StagedOutput(args.output, "bag", overwrite=args.overwrite, inputs=inputs, command=NAME)]
    if args.report is not None:
        try:
            staged.append(StagedOutput(args.report, "report", overwrite=args.overwrite, inputs=inputs, create=True,
                                       flag="--report", command=NAME))
        except BaseException:
            staged[0].abort()
            raise
    return staged


def run(args) -> int:
    from ..cli import UserError
    from ..pipeline import OfflinePipeline
    from ..products.report import print_summary, summary_dict, write_report

    cfg = load_pipeline_config(args.config, args.weights, args.prior_map, args.prior_map_offset_m)
    if not args.input_bag.exists():
        raise UserError(f"input bag not found: {args.input_bag}")
    for b in cfg.prior_map.bags:
        if not Path(b).exists():
            raise UserError(f"prior map not found: {b}")
    priors = [Path(b) for b in cfg.prior_map.bags]
    staged = stage_outputs(args, [args.input_bag, args.config, args.weights, *priors])
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        try:
            result = OfflinePipeline(cfg).run(args.input_bag, staged[0].work_path, storage=args.storage,
                                              progress=not args.no_progress)
        finally:
            signal.signal(signal.SIGTERM, previous)
        summary = summary_dict(result, cfg, args.input_bag, args.output)
        print_summary(summary)
        if args.report:
            write_report(staged[1].work_path, result, cfg, summary)
        for s in staged:
            s.commit()
    finally:
        for s in staged:
            s.abort()  # no-op after commit
    if result.interrupted:
        return 130
    return 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt

"""`bathy-lc live`: submap_builder, detector and backend in one process (MultiThreadedExecutor)."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "live"
HELP = "run the three ROS 2 nodes (submap_builder, detector, backend) in one process until Ctrl-C"


def add_arguments(p) -> None:
    p.add_argument("--params-file", type=Path, help="ROS parameters file (default: the built-in defaults = "
                   "launch_scripts/params/default.yaml)")
    p.add_argument("--weights", type=Path, help="network weights (.safetensors); default: the shipped weights")
    p.add_argument("--use-sim-time", action="store_true", help="follow /clock (e.g. from `bathy-lc replay --clock`)")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                   help="further ROS arguments (-r remappings, -p name:=value); must come last")


def run(args) -> int:
    from ..cli import UserError
    from ..nodes.live import main, ros_args

    if args.params_file is not None and not args.params_file.is_file():
        raise UserError(f"params file not found: {args.params_file}")
    if args.weights is not None and not args.weights.is_file():
        raise UserError(f"weights file not found: {args.weights}")
    return main(ros_args(args.params_file, args.weights, args.use_sim_time, args.ros_args))

"""`bathy-lc replay BAG`: publish a bag over ROS 2 with its recorded timing (and /clock), like `ros2 bag play`."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "replay"
HELP = "publish a bag's topics over ROS 2 with their recorded timing (raw CDR), optionally with /clock"


def add_arguments(p) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory (mcap or sqlite3)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor; 0 = as fast as possible, in "
                   "order (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)")
    p.add_argument("--clock", action="store_true", help="publish /clock (rosgraph_msgs/Clock) with the bag time, "
                   "for nodes with use_sim_time:=true")
    p.add_argument("--clock-hz", type=float, default=40.0, help="/clock frequency (default 40)")
    p.add_argument("--wait-for", nargs="*", metavar="TOPIC[=N]", help="before starting, wait until each of these "
                   "topics has a subscriber (or N of them; with --dr-tf, /tf too); default: /mbes/pings and "
                   "/dr/odom when replayed; "
                   "no value: do not wait")
    p.add_argument("--wait-timeout", type=float, default=30.0, help="seconds to wait for subscribers, then start "
                   "anyway (0 = do not wait; default 30)")
    p.add_argument("--ack-timeout", type=float, default=30.0, help="at the end, wait this long for every subscriber "
                   "to acknowledge every message (exit 1 if one did not; default 30)")
    p.add_argument("--qos-depth", type=int, default=1000, help="KEEP_LAST depth of the RELIABLE writers (default "
                   "1000); raise it for fast replays into busy subscribers")
    p.add_argument("--dr-tf", nargs="?", const="/dr/odom", default=None, metavar="TOPIC",
                   help="also broadcast this Odometry topic (default /dr/odom) on /tf (odom -> base_link), so "
                        "Foxglove / rviz2 can place the pings (a vehicle's navigation stack does this live)")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                   help="ROS arguments (remapping -r, ROS params), as for a node; must come last")


def run(args) -> int:
    from ..cli import UserError
    from ..nodes.replay import ReplayOptions, replay_main

    if not args.bag.exists():
        raise UserError(f"bag not found: {args.bag}")
    if args.rate < 0:
        raise UserError(f"--rate must be >= 0, got {args.rate}")
    if args.qos_depth < 1:
        raise UserError(f"--qos-depth must be >= 1, got {args.qos_depth}")
    if args.clock_hz <= 0:
        raise UserError(f"--clock-hz must be > 0, got {args.clock_hz}")
    opts = ReplayOptions(rate=args.rate, loop=args.loop, topics=args.topics, clock=args.clock,
                         clock_hz=args.clock_hz, wait_for=args.wait_for, wait_timeout_s=args.wait_timeout,
                         qos_depth=args.qos_depth, ack_timeout_s=args.ack_timeout, dr_tf=args.dr_tf)
    stats = replay_main(args.bag, opts, args.ros_args, log=lambda s: print(s, flush=True))
    return 0 if stats.all_acked else 1

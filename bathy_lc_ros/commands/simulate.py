"""`bathy-lc simulate`: simulate an AUV MBES survey mission and write it as a rosbag2 (+ sidecar JSON and PNG)."""
from __future__ import annotations

import argparse
import json
import time

NAME = "simulate"
HELP = "simulate an AUV multibeam survey (terrain, lawn-mower + revisit lines, DR drift) into a rosbag2"


# flag -> (field of the config's repeat section it overrides, argparse keywords)
REPEAT_FLAGS = {
    "--repeat-of": ("of_seed", {"type": int, "metavar": "S",
                                "help": "repeat survey of the mission --seed S: same terrain, fresh noise (from "
                                        "--seed)"}),
    "--line-offset": ("line_offset_m", {"type": float, "metavar": "M",
                                        "help": "shift the whole plan M m to the left of the line heading "
                                                "(|M| <= terrain.margin_m)"}),
    "--start-error-m": ("start_error_m", {"type": float, "metavar": "E",
                                          "help": "DR starts E m off the true start (a bad surface GPS fix)"}),
    "--start-error-heading-deg": ("start_error_heading_deg", {"type": float, "metavar": "H",
                                                              "help": "direction of the start error, ENU yaw deg "
                                                                      "(default 30)"}),
    "--repeat-delay-days": ("delay_days", {"type": float, "metavar": "D",
                                           "help": "the repeat starts D days after the earlier mission "
                                                   "(default 30)"}),
}


def with_repeat(cfg, args: argparse.Namespace):
    """``cfg`` with the repeat flags given applied; a repeat-only flag without a repeat is a UserError."""
    import dataclasses

    from ..cli import UserError
    from ..config.base import validate

    given = {f: getattr(args, "repeat_" + f) for f, _ in REPEAT_FLAGS.values()
             if getattr(args, "repeat_" + f, None) is not None}
    if not given:
        return cfg
    rp = dataclasses.replace(cfg.repeat, **given)
    extra = [flag for flag, (f, _) in REPEAT_FLAGS.items() if f in given and f != "of_seed"]
    if extra and not rp.enabled:
        raise UserError(f"{extra[0]}: only for a repeat survey; add --repeat-of SEED (the earlier mission's seed)")
    cfg = dataclasses.replace(cfg, repeat=rp)
    validate(cfg)
    return cfg


def with_dem(cfg, path: str | None, cell_m: float | None):
    """``--dem`` / ``--dem-cell-m``: the DEM file and spacing; the seabed is the DEM alone (no regional slope)
    unless the terrain mix already has ``dem``; a DEM below sea level sets the mean depth to its own."""
    import numpy as np

    from ..sim.presets import apply_overrides
    from ..sim.terrain_dem import load_dem

    t: dict = {}
    if path:
        t["dem_path"] = str(path)
    if cell_m:
        t["dem_cell_m"] = float(cell_m)
    if "dem" not in cfg.terrain.families:  # the DEM alone: its own slope, no regional one on top
        t.update(families=["dem"], weights=[], regional_slope_deg=0.0)
    if path:
        h = load_dem(path).heights
        mean = float(np.nanmean(h)) * (-1.0 if cfg.terrain.dem_depths else 1.0)
        if mean < 0:  # bathymetry: survey it at its own depth
            t["mean_depth_m"] = -mean
    return apply_overrides(cfg, {"terrain": t})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..sim.presets import preset_names

    parser.add_argument("--preset", default="tiny", choices=preset_names(),
                        help="mission preset (see bathy_lc_ros/sim/presets.py); default: tiny")
    parser.add_argument("--seed", type=int, default=0, help="random seed (the mission is deterministic in it)")
    parser.add_argument("--output", "-o", required=True, help="output bag directory (BAG); sidecars BAG.mission.*")
    parser.add_argument("--config", default=None,
                        help="YAML overrides on top of the preset (same keys as the sidecar's 'config')")
    parser.add_argument("--terrain", default=None,
                        help="terrain mix, e.g. 'fractal,lineations' or 'fractal:1,ploughmarks:0.5' or 'plain'")
    parser.add_argument("--dem", default=None, metavar="FILE",
                        help="survey this gridded DEM (.asc ESRI ASCII grid, .npz, .npy; elevations, z up; "
                             "terrain.dem_* keys for the rest): the seabed is the DEM alone unless --terrain mixes "
                             "'dem' with others, at the DEM's own mean depth when it lies below sea level")
    parser.add_argument("--dem-cell-m", type=float, default=None, metavar="M",
                        help="the DEM's grid spacing, m (default: the file's own)")
    rep = parser.add_argument_group("repeat survey", "re-run an earlier mission's survey of the same seabed "
                                    "(same --preset and --config/--terrain, the earlier mission's seed)")
    for flag, (f, kw) in REPEAT_FLAGS.items():
        rep.add_argument(flag, dest="repeat_" + f, default=None, **kw)
    parser.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="rosbag2 storage plugin")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing mission this tool wrote (never anything else)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--no-figure", action="store_true", help="skip the PNG overview")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..config.base import read_yaml
    from ..sim.mission import sidecar_paths, simulate_mission, stage_mission_output, write_mission_bag
    from ..sim.presets import apply_overrides, get_preset, with_terrain

    cfg = get_preset(args.preset)
    if args.config:
        cfg = apply_overrides(cfg, read_yaml(args.config))
    if args.terrain:
        cfg = with_terrain(cfg, args.terrain)
    if args.dem or args.dem_cell_m:
        cfg = with_dem(cfg, args.dem, args.dem_cell_m)
    cfg = with_repeat(cfg, args)
    out = Path(args.output)
    staged = stage_mission_output(out, args.overwrite)  # checked and locked before the simulation starts
    progress = not args.no_progress
    t0 = time.perf_counter()
    try:
        mission = simulate_mission(cfg, args.seed, progress=progress)
    except BaseException:
        staged.abort()
        raise
    t1 = time.perf_counter()
    write_mission_bag(mission, out, storage=args.storage, progress=progress, figure=not args.no_figure,
                      staged=staged)
    t2 = time.perf_counter()
    md = mission.metadata
    js, png = sidecar_paths(out)
    d, rv, r = md["dr_drift"], md.get("revisit", {}), md.get("repeat")
    what = args.storage + (f", repeat of seed {r['of_seed']}" if r else "")
    print(f"wrote {out} ({what}): {md['mbes']['num_pings']} pings, {md['mbes']['num_points']} points, "
          f"{md['odometry']['num_samples']} odometry samples; {md['survey']['duration_s'] / 3600:.2f} h, "
          f"{md['survey']['distance_m'] / 1000:.2f} km; simulate {t1 - t0:.1f} s, write {t2 - t1:.1f} s")
    if r:
        print(f"repeat of seed {r['of_seed']} ({r['prior_preset']}): lines {r['line_offset_m']:g} m to the left, "
              f"DR start error {r['start_error_m']:g} m at {r['start_error_heading_deg']:g} deg, "
              f"{r['delay_days']:g} days later")
    print(f"DR drift: final {d['final_position_error_m']:.1f} m, max {d['max_position_error_m']:.1f} m, "
          f"heading final {d['final_heading_error_deg']:.2f} deg; revisit overlap "
          f"{rv.get('overlap_length_m', 0):.0f} m, DR offset median {rv.get('dr_offset_median_m', float('nan')):.1f} m")
    print(f"sidecar {js}" + ("" if args.no_figure else f", figure {png}"))
    if getattr(args, "verbose", False):
        print(json.dumps({k: md[k] for k in ("terrain", "survey", "dr_drift", "revisit")}, indent=1))
    return 0

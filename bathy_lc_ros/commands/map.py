"""`bathy-lc map OUTPUT_BAG --output map.tif`: the corrected bathymetric grid of an output bag (GeoTIFF + PNG)."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "map"
HELP = ("grid the submaps of an output bag (corrected or DR poses) into a GeoTIFF (band 1 mean depth, band 2 depth "
        "spread) and a PNG beside it")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..config.viz import MapConfig

    d = MapConfig()
    p.add_argument("output_bag", type=Path, help="output bag of `bathy-lc process` (/submaps, /slam/submap_poses)")
    p.add_argument("--output", type=Path, required=True, help="GeoTIFF to write (the PNG goes beside it: .png)")
    p.add_argument("--resolution", type=float, default=d.resolution_m, metavar="M",
                   help=f"cell size in metres (default {d.resolution_m:g})")
    p.add_argument("--poses", choices=("corrected", "dr"), default="corrected",
                   help="submap poses of the GeoTIFF: the optimised ones (default) or dead reckoning")
    p.add_argument("--crs", metavar="EPSG:N", help="projected CRS of the output (with --origin)")
    p.add_argument("--origin", type=float, nargs=2, metavar=("EASTING", "NORTHING"),
                   help="easting and northing of the map frame's origin in --crs (metres)")
    p.add_argument("--overwrite", action="store_true", help="replace a map this tool wrote (never anything else)")


def run(args) -> int:
    import math

    from ..cli import UserError
    from ..config.viz import MapConfig
    from ..io.outputs import StagedFile
    from ..products import grid as mapping

    if not (math.isfinite(args.resolution) and args.resolution > 0):
        raise UserError(f"--resolution must be a positive number of metres, got {args.resolution:g}")
    if (args.crs is None) != (args.origin is None):
        raise UserError("--crs and --origin go together: the grid is in local metres of the map frame, "
                        "--origin says where that frame's origin lies in --crs")
    georef = mapping.Georef()
    if args.crs is not None:
        try:
            crs = mapping.parse_crs(args.crs)
        except ValueError as exc:
            raise UserError(f"--crs: {exc}") from None
        e, n = args.origin
        if not (math.isfinite(e) and math.isfinite(n)):
            raise UserError(f"--origin: easting and northing must be finite, got {e:g} {n:g}")
        georef = mapping.Georef(crs, float(e), float(n))
    if not args.output_bag.exists():
        raise UserError(f"output bag not found: {args.output_bag}")
    if args.output.suffix.lower() not in (".tif", ".tiff"):
        raise UserError(f"--output {args.output}: give a .tif / .tiff file name")
    png = args.output.with_suffix(".png")
    staged = StagedFile(args.output, "map", overwrite=args.overwrite, inputs=[args.output_bag], companions=[png],
                        command=NAME)
    try:
        try:
            inp = mapping.read_output_bag(args.output_bag)
            which = ("dr", "corrected") if inp.corrected is not None else ("dr",)
            if args.poses not in which:
                inp.poses(args.poses)  # raises the clear error
            cfg = MapConfig(resolution_m=args.resolution)
            grids = mapping.grid_submaps(inp, args.resolution, which, cfg.min_points_spread)
        except (mapping.MapInputError, ValueError) as exc:
            raise UserError(str(exc)) from None
        g = grids[args.poses]
        mp = mapping.multi_pass(*grids.values())
        spread = {w: grids[w].mean_spread(mp) for w in grids}
        tags = {"BATHY_LC_POSES": args.poses, "BATHY_LC_SOURCE_BAG": str(args.output_bag),
                "BATHY_LC_SUBMAPS": len(inp.submaps), "BATHY_LC_RESOLUTION_M": f"{args.resolution:g}",
                "BATHY_LC_MULTI_PASS_CELLS": int(mp.sum()),
                **{f"BATHY_LC_MEAN_SPREAD_MULTI_PASS_{w.upper()}_M": f"{v:.4f}" for w, v in spread.items()}}
        mapping.write_geotiff(staged.work_path, g, georef, tags)
        mapping.write_map_png(staged.companion_work_path(png), grids, args.poses, georef, cfg,
                              title=f"{args.output_bag.name}: {len(inp.submaps)} submaps, {args.resolution:g} m cells")
        staged.commit()
    finally:
        staged.abort()  # no-op after commit
    ny, nx = g.shape
    print(f"wrote {args.output} ({nx} x {ny} cells of {args.resolution:g} m, {int(g.count.astype(bool).sum())} with "
          f"data; {args.poses} poses; {georef.label}) and {png}")
    print("mean depth spread over the " + f"{int(mp.sum())} cells seen from more than one pass: "
          + ", ".join(f"{w} {v:.3f} m" for w, v in spread.items()))
    return 0

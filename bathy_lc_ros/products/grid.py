"""The corrected bathymetric grid: the submaps of an output bag through their corrected (or DR) poses, gridded.

Reading (:func:`read_output_bag`): ``/submaps`` (points in each submap's frame, ``Submap.pose`` = the DR pose
T_odom_submap) and the last ``/slam/submap_poses`` PoseArray (the optimised T_map_submap, ordered by submap id),
as `bathy-lc process` writes them.

Gridding (:func:`grid_submaps`): consecutive submaps share pings (``submaps.window_m`` > ``spacing_m``), so each
point is gridded once, by the submap that owns it: the one whose centre is nearest among the submap itself and
its two neighbours in id order (decided in the DR frame, so the DR and the corrected grids use the same
points). Per cell: mean depth (positive down, = -z), the depth spread (population standard deviation of the
cell's points, NaN below ``min_points_spread``), the point count and the number of passes (the submaps seen
in a cell split where their ids jump by more than one: a revisit, a neighbouring line after a turn).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..types import Submap


class MapInputError(ValueError):
    """The bag cannot be gridded as asked (no /submaps, no corrected poses, inconsistent counts)."""


@dataclass
class MapInput:
    submaps: list[Submap]  # in id order; T_odom_submap = DR pose
    corrected: dict[int, np.ndarray] | None  # id -> T_map_submap (None: the bag has no /slam/submap_poses)

    def poses(self, which: str) -> dict[int, np.ndarray]:
        if which == "dr":
            return {s.id: s.T_odom_submap for s in self.submaps}
        if which == "corrected":
            if self.corrected is None:
                raise MapInputError("the bag has no corrected submap poses (/slam/submap_poses); use --poses dr")
            return self.corrected
        raise ValueError(f"poses must be 'corrected' or 'dr', got {which!r}")


def read_output_bag(path: str | Path, submaps_topic: str = "/submaps",
                    poses_topic: str = "/slam/submap_poses") -> MapInput:
    """Submaps and corrected poses of an output bag of `bathy-lc process`; MapInputError / BagError naming the
    problem."""
    from ..io import messages as M
    from ..io.bags import BagReader
    from ..io.typestore import SUBMAP

    with BagReader(path) as r:
        topics = r.topics
        if submaps_topic not in topics:
            raise MapInputError(f"bag {path} has no {submaps_topic} topic (has: {', '.join(sorted(topics)) or 'none'}): "
                                f"give the output bag of `bathy-lc process`, not a mission bag")
        r.require({submaps_topic: SUBMAP})
        subs = sorted((M.submap_from_msg(m.msg, context=f"{submaps_topic} message {m.index}")
                       for m in r.messages([submaps_topic])), key=lambda s: s.id)
        if not subs:
            raise MapInputError(f"bag {path}: {submaps_topic} holds no submap")
        corrected = None
        if poses_topic in topics:
            r.require({poses_topic: "geometry_msgs/msg/PoseArray"})
            last = None
            for m in r.messages([poses_topic]):
                last = m.msg
            if last is not None:
                if len(last.poses) != len(subs):
                    raise MapInputError(f"bag {path}: the last {poses_topic} has {len(last.poses)} poses for "
                                        f"{len(subs)} submaps")
                corrected = {s.id: M.T_from_pose_msg(p) for s, p in zip(subs, last.poses)}
    ids = [s.id for s in subs]
    if len(set(ids)) != len(ids):
        raise MapInputError(f"bag {path}: duplicate submap ids in {submaps_topic}")
    return MapInput(subs, corrected)


def ownership_masks(submaps: Sequence[Submap]) -> list[np.ndarray]:
    """Per submap (id order): which of its points it owns (nearest centre in xy among itself and its id-order
    neighbours, in its own DR frame), so a ping shared by consecutive submaps is gridded once."""
    out = []
    for k, sm in enumerate(submaps):
        pts = np.asarray(sm.points, dtype=np.float64)
        d_own = np.hypot(pts[:, 0], pts[:, 1])
        keep = np.ones(len(pts), dtype=bool)
        inv = np.linalg.inv(sm.T_odom_submap)
        for j in (k - 1, k + 1):
            if 0 <= j < len(submaps):
                c = (inv @ submaps[j].T_odom_submap)[:3, 3]  # the neighbour's centre in this submap's frame
                keep &= d_own <= np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
        out.append(keep)
    return out


@dataclass
class Grid:
    """A north-up grid in the map (or odom) frame: row 0 is the northern edge (GeoTIFF order)."""

    x_min: float  # western edge, m
    y_max: float  # northern edge, m
    resolution: float
    depth: np.ndarray  # (ny, nx) mean depth, m (positive down); NaN = no data
    spread: np.ndarray  # (ny, nx) std of the cell's depths, m; NaN below min_points_spread
    count: np.ndarray  # (ny, nx) points
    passes: np.ndarray  # (ny, nx) passes that saw the cell

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) of every cell centre, (ny, nx) each."""
        ny, nx = self.shape
        x = self.x_min + (np.arange(nx) + 0.5) * self.resolution
        y = self.y_max - (np.arange(ny) + 0.5) * self.resolution
        return np.meshgrid(x, y)

    def mean_spread(self, mask: np.ndarray | None = None) -> float:
        """Mean of the finite spreads (optionally within ``mask``); NaN if none."""
        s = self.spread if mask is None else np.where(mask, self.spread, np.nan)
        return float(np.nanmean(s)) if np.isfinite(s).any() else float("nan")


def georeferenced(submaps: Sequence[Submap], poses: dict[int, np.ndarray],
                  masks: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The owned points of every submap through ``poses`` → (points (M, 3) in the poses' frame, submap ids (M,))."""
    pts, ids = [], []
    for sm, keep in zip(submaps, masks):
        if sm.id not in poses:
            continue
        T = np.asarray(poses[sm.id], dtype=np.float64)
        p = np.asarray(sm.points, dtype=np.float64)[keep]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        ids.append(np.full(len(p), sm.id, dtype=np.int64))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(pts), np.concatenate(ids)


def grid_extent(point_sets: Sequence[np.ndarray], resolution: float) -> tuple[float, float, int, int]:
    """(x_min, y_max, nx, ny) covering every point of every set, snapped to multiples of ``resolution``."""
    allxy = np.concatenate([p[:, :2] for p in point_sets if len(p)])
    lo = np.floor(allxy.min(axis=0) / resolution) * resolution
    hi = (np.floor(allxy.max(axis=0) / resolution) + 1) * resolution
    nx, ny = np.round((hi - lo) / resolution).astype(int)
    return float(lo[0]), float(hi[1]), int(nx), int(ny)


def grid_points(points: np.ndarray, submap_ids: np.ndarray, extent: tuple[float, float, int, int],
                resolution: float, min_points_spread: int = 2) -> Grid:
    """Grid georeferenced points (z up) into a :class:`Grid` over ``extent`` (from :func:`grid_extent`)."""
    x_min, y_max, nx, ny = extent
    col = np.floor((points[:, 0] - x_min) / resolution).astype(np.int64)
    row = np.floor((y_max - points[:, 1]) / resolution).astype(np.int64)
    ok = (col >= 0) & (col < nx) & (row >= 0) & (row < ny) & np.isfinite(points[:, 2])
    cell = (row * nx + col)[ok]
    depth = -points[ok, 2]
    ref = float(depth.mean()) if len(depth) else 0.0
    d = depth - ref  # subtracted for a well-conditioned variance
    n = np.bincount(cell, minlength=nx * ny).astype(np.float64)
    s1 = np.bincount(cell, weights=d, minlength=nx * ny)
    s2 = np.bincount(cell, weights=d * d, minlength=nx * ny)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        var = np.maximum(s2 / n - mean * mean, 0.0)
    mean_depth = np.where(n > 0, mean + ref, np.nan)
    spread = np.where(n >= min_points_spread, np.sqrt(var), np.nan)
    # passes: the submap ids seen in a cell, split where they jump by more than one
    passes = np.zeros(nx * ny, dtype=np.int64)
    if len(cell):
        pair = np.unique(cell * (int(submap_ids.max()) + 2) + submap_ids[ok])
        pc, pid = pair // (int(submap_ids.max()) + 2), pair % (int(submap_ids.max()) + 2)
        new_pass = np.ones(len(pair), dtype=bool)
        same = pc[1:] == pc[:-1]
        new_pass[1:] = ~same | (pid[1:] - pid[:-1] > 1)
        passes = np.bincount(pc, weights=new_pass, minlength=nx * ny).astype(np.int64)
    shape = (ny, nx)
    return Grid(x_min, y_max, resolution, mean_depth.reshape(shape), spread.reshape(shape),
                n.astype(np.int64).reshape(shape), passes.reshape(shape))


def grid_submaps(inp: MapInput, resolution: float, which: Sequence[str] = ("dr", "corrected"),
                 min_points_spread: int = 2) -> dict[str, Grid]:
    """Grids of ``inp`` with the pose sets in ``which`` ('dr', 'corrected'), all over one common extent."""
    if not resolution > 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    masks = ownership_masks(inp.submaps)
    geo = {w: georeferenced(inp.submaps, inp.poses(w), masks) for w in which}
    extent = grid_extent([p for p, _ in geo.values()], resolution)
    nx, ny = extent[2], extent[3]
    if nx * ny > 400_000_000:
        raise ValueError(f"a {nx} x {ny} grid at {resolution:g} m is too large; choose a coarser --resolution")
    return {w: grid_points(p, ids, extent, resolution, min_points_spread) for w, (p, ids) in geo.items()}


def multi_pass(*grids: Grid) -> np.ndarray:
    """Cells seen from more than one pass in every grid given."""
    return np.logical_and.reduce([g.passes >= 2 for g in grids])


def hillshade(depth: np.ndarray, resolution: float, azimuth_deg: float = 315.0, altitude_deg: float = 45.0,
              exaggeration: float = 1.0) -> np.ndarray:
    """Lambertian hillshade in [0, 1] of a north-up depth grid (NaN stays NaN)."""
    z = -np.asarray(depth, dtype=np.float64) * exaggeration  # height, up
    fill = np.where(np.isfinite(z), z, np.nanmean(z) if np.isfinite(z).any() else 0.0)
    dz_drow, dz_dcol = np.gradient(fill, resolution)
    dzdx, dzdy = dz_dcol, -dz_drow  # row index grows southwards
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    sun = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])  # east, north, up
    norm = np.sqrt(dzdx ** 2 + dzdy ** 2 + 1.0)
    shade = (-dzdx * sun[0] - dzdy * sun[1] + sun[2]) / norm
    return np.where(np.isfinite(z), np.clip(shade, 0.0, 1.0), np.nan)


@dataclass(frozen=True)
class Georef:
    """Where the grid's local ENU metres go: ``crs`` None = local (the map frame), else a projected CRS and the
    easting/northing of the map frame's origin in it."""

    crs: object | None = None  # rasterio CRS
    origin_e: float = 0.0
    origin_n: float = 0.0

    @property
    def label(self) -> str:
        return "local ENU metres (map frame)" if self.crs is None else self.crs.to_string()

    @property
    def description(self) -> str:
        if self.crs is None:
            return ("local ENU metres of the SLAM map frame (x east, y north; the map frame coincides with the DR "
                    "odom frame at the first submap); no CRS: give --crs EPSG:N --origin EASTING NORTHING")
        return (f"{self.crs.to_string()}; the map frame origin is at easting {self.origin_e:.3f} m, northing "
                f"{self.origin_n:.3f} m (map x east, y north)")


def parse_crs(text: str):
    """A projected CRS in metres from ``EPSG:N`` (or anything rasterio reads) → rasterio CRS; ValueError naming the
    problem (unknown, geographic, not in metres)."""
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    try:
        with _quiet_gdal():
            crs = CRS.from_user_input(text)
    except (CRSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"unknown CRS {text!r} ({first})") from None
    if not crs.is_projected:
        raise ValueError(f"CRS {text!r} is not projected (geographic degrees): the grid is in metres, give a "
                         f"projected CRS such as a UTM zone (EPSG:326NN)")
    units = (crs.linear_units or "").lower()
    if units not in ("metre", "meter", "m", "metres", "meters"):
        raise ValueError(f"CRS {text!r} is in {crs.linear_units or 'unknown units'}, not metres")
    return crs


class _quiet_gdal:
    """Keep GDAL/PROJ from printing its own 'ERROR 1: ...' lines (the error reaches the user as one line)."""

    def __enter__(self):
        import logging

        import rasterio

        self._log = logging.getLogger("rasterio")
        self._level = self._log.level
        self._log.setLevel(logging.WARNING)  # rasterio re-logs GDAL's errors at INFO
        self._env = rasterio.Env(CPL_LOG="/dev/null")
        self._env.__enter__()
        return self

    def __exit__(self, *exc):
        self._env.__exit__(*exc)
        self._log.setLevel(self._level)


def write_geotiff(path: str | Path, grid: Grid, georef: Georef, tags: dict | None = None) -> None:
    """Band 1 mean depth (m, positive down), band 2 depth spread (m): float32, NaN nodata, deflate."""
    import rasterio
    from rasterio.transform import from_origin

    west, north = grid.x_min + georef.origin_e, grid.y_max + georef.origin_n
    ny, nx = grid.shape
    profile = dict(driver="GTiff", width=nx, height=ny, count=2, dtype="float32", nodata=float("nan"),
                   transform=from_origin(west, north, grid.resolution, grid.resolution), compress="deflate",
                   predictor=3, tiled=nx >= 256 and ny >= 256)
    if georef.crs is not None:
        profile["crs"] = georef.crs
    with _quiet_gdal(), rasterio.open(path, "w", **profile) as ds:
        ds.write(grid.depth.astype(np.float32), 1)
        ds.write(grid.spread.astype(np.float32), 2)
        ds.set_band_description(1, "mean_depth_m")
        ds.set_band_description(2, "depth_spread_m")
        ds.update_tags(1, quantity="mean depth of the cell's points", units="metre", positive="down")
        ds.update_tags(2, quantity="standard deviation of the depths of the cell's points", units="metre")
        ds.update_tags(AREA_OR_POINT="Area", COORDINATES=georef.description, UNITS="metre",
                       **{k: str(v) for k, v in (tags or {}).items()})


def write_map_png(path: str | Path, grids: dict[str, Grid], shown: str, georef: Georef, cfg=None,
                  title: str = "") -> None:
    """Hillshaded depth of ``grids[shown]`` and the depth spread of the DR and the corrected grids side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors as mcolors

    from ..config.viz import MapConfig

    cfg = cfg or MapConfig()
    g = grids[shown]
    ny, nx = g.shape
    x0, y1 = g.x_min + georef.origin_e, g.y_max + georef.origin_n
    extent = [x0, x0 + nx * g.resolution, y1 - ny * g.resolution, y1]
    spreads = [w for w in ("dr", "corrected") if w in grids]
    mp = multi_pass(*(grids[w] for w in spreads))
    fig, axes = plt.subplots(1, 1 + len(spreads), figsize=(6.2 * (1 + len(spreads)), 6.0), sharex=True, sharey=True,
                             constrained_layout=True)
    d = g.depth
    lo, hi = (np.nanpercentile(d, [1, 99]) if np.isfinite(d).any() else (0.0, 1.0))
    rgb = plt.get_cmap("viridis_r")(mcolors.Normalize(lo, hi, clip=True)(np.nan_to_num(d, nan=lo)))[..., :3]
    shade = hillshade(d, g.resolution, cfg.hillshade_azimuth_deg, cfg.hillshade_altitude_deg,
                      cfg.vertical_exaggeration)
    img = np.dstack([rgb * (0.35 + 0.65 * np.nan_to_num(shade, nan=1.0))[..., None],
                     np.isfinite(d).astype(float)])
    ax = axes[0]
    ax.imshow(img, extent=extent, interpolation="nearest")
    sm = plt.cm.ScalarMappable(norm=mcolors.Normalize(lo, hi), cmap="viridis_r")
    fig.colorbar(sm, ax=ax, shrink=0.8, label="depth (m)")
    ax.set_title(f"depth, {shown} poses (hillshade x{cfg.vertical_exaggeration:g})")
    vals = np.concatenate([grids[w].spread[np.isfinite(grids[w].spread)] for w in spreads]) if spreads else []
    vmax = float(np.percentile(vals, 98)) if len(vals) else 1.0
    for ax, w in zip(axes[1:], spreads):
        im = ax.imshow(grids[w].spread, extent=extent, cmap="magma", vmin=0.0, vmax=max(vmax, 1e-3),
                       interpolation="nearest")
        label = "before (DR)" if w == "dr" else "after (corrected)"
        ax.set_title(f"depth spread {label}: mean {grids[w].mean_spread():.3f} m,\n"
                     f"{grids[w].mean_spread(mp):.3f} m over {int(mp.sum())} cells seen from >1 pass")
        fig.colorbar(im, ax=ax, shrink=0.8, label="std of depths in the cell (m)")
    local = georef.crs is None
    for ax in axes:
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_xlabel("x east (m, map frame)" if local else "easting (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y north (m, map frame)" if local else "northing (m)")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)

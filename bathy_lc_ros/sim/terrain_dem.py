"""The ``dem`` terrain family: a real (or any gridded) elevation model resampled onto the simulator's grid.

Files (``terrain.dem_path``; empty = the shipped sample, ``bathy_lc_ros/data/dem/README.md``):

- ``.asc``: ESRI ASCII grid (``ncols``, ``nrows``, ``xllcorner``/``xllcenter``, ``yllcorner``/``yllcenter``,
  ``cellsize``, optional ``NODATA_value``; rows north to south, as the format has them);
- ``.npz``: a 2-D array under ``heights`` (or ``elevation``, ``topo``, ``z``) and optionally ``cell_m``;
- ``.npy``: a 2-D array.

Arrays (``.npz`` / ``.npy``) are ``heights[j, i]`` with row 0 the southern edge, as :class:`~.terrain.Terrain`.
Values are elevations (z up) unless ``terrain.dem_depths``; NaN (or the ASCII grid's NODATA value) marks holes,
filled from the nearest valid cell. Only the relief is used: the DEM's mean is removed (the depth comes from
``terrain.mean_depth_m``), and with ``terrain.dem_rms_m`` > 0 it is scaled to that RMS over the terrain grid.
The DEM is centred on the terrain (``dem_window: centre``) or placed at a window drawn from the seed within its
slack (``random``), turned by ``dem_rotation_deg``, and sampled bicubically at the grid nodes.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from ..config.base import ConfigError
from ..config.sim import TerrainConfig

SAMPLE_DEM = Path(__file__).resolve().parent.parent / "data" / "dem" / "jacksboro_usgs_3arcsec.npz"
_NPZ_KEYS = ("heights", "elevation", "topo", "z")
MAX_NODATA_FRACTION = 0.5


class DemGrid(NamedTuple):
    heights: np.ndarray  # (ny, nx) float64, z up, row 0 south; NaN = no data
    cell_m: float | None  # grid spacing from the file (None: the file does not say)
    path: Path


def dem_path(cfg: TerrainConfig) -> Path:
    return Path(cfg.dem_path).expanduser() if cfg.dem_path else SAMPLE_DEM


def _read_asc(path: Path) -> tuple[np.ndarray, float]:
    header: dict[str, float] = {}
    with open(path, encoding="ascii", errors="replace") as f:
        lines = f.readlines()
    k = 0
    while k < len(lines) and lines[k].split() and lines[k].split()[0][0].isalpha():
        key, *val = lines[k].split()
        if not val:
            raise ConfigError(f"terrain.dem_path: {path}: header line {k + 1} '{lines[k].strip()}' has no value")
        try:
            header[key.lower()] = float(val[0])
        except ValueError:
            raise ConfigError(f"terrain.dem_path: {path}: header line {k + 1}: '{val[0]}' is not a number") from None
        k += 1
    for key in ("ncols", "nrows", "cellsize"):
        if key not in header:
            raise ConfigError(f"terrain.dem_path: {path}: ESRI ASCII grid without '{key}' in its header")
    ny, nx = int(header["nrows"]), int(header["ncols"])
    try:
        data = np.fromstring("".join(lines[k:]), dtype=np.float64, sep=" ")  # text mode: no per-value objects
    except ValueError:
        raise ConfigError(f"terrain.dem_path: {path}: non-numeric values in the grid") from None
    if data.size != nx * ny:
        raise ConfigError(f"terrain.dem_path: {path}: {data.size} values for a {ny} x {nx} grid (nrows x ncols)")
    h = data.reshape(ny, nx)[::-1].copy()  # the format lists rows north to south
    if "nodata_value" in header:
        h[h == header["nodata_value"]] = np.nan
    return h, float(header["cellsize"])


def load_dem(path: Path) -> DemGrid:
    """Read a DEM file (module docstring); a clear ConfigError for anything unusable. Read once per file version
    (``simulate --dem`` and every terrain it generates share it); the heights are read-only."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"terrain.dem_path: no such file: {path}")
    st = path.stat()
    return _load_dem(path.resolve(), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=4)
def _load_dem(path: Path, _mtime_ns: int, _size: int) -> DemGrid:
    suffix = path.suffix.lower()
    cell = None
    try:
        if suffix == ".asc":
            h, cell = _read_asc(path)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                key = next((k for k in _NPZ_KEYS if k in z.files), None)
                if key is None:
                    raise ConfigError(f"terrain.dem_path: {path}: no array named any of {list(_NPZ_KEYS)} "
                                      f"(has {z.files})")
                h = np.asarray(z[key], dtype=np.float64)
                if "cell_m" in z.files:
                    cell = float(z["cell_m"])
        elif suffix == ".npy":
            h = np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)
        else:
            raise ConfigError(f"terrain.dem_path: {path}: unknown DEM format '{suffix}' (use .asc, .npz or .npy)")
    except ConfigError:
        raise
    except (OSError, ValueError) as e:  # ConfigError is a ValueError: passed on above, not wrapped twice
        raise ConfigError(f"terrain.dem_path: {path}: unreadable ({e})") from None
    if h.ndim != 2 or min(h.shape) < 4:
        raise ConfigError(f"terrain.dem_path: {path}: expected a 2-D grid of at least 4 x 4, got shape {h.shape}")
    if cell is not None and not (math.isfinite(cell) and cell > 0):
        raise ConfigError(f"terrain.dem_path: {path}: cell size {cell!r} is not a positive number")
    h.setflags(write=False)
    return DemGrid(h, cell, path)


def _filled(h: np.ndarray, path: Path) -> tuple[np.ndarray, float]:
    bad = ~np.isfinite(h)
    frac = float(bad.mean())
    if frac > MAX_NODATA_FRACTION:
        raise ConfigError(f"terrain.dem_path: {path}: {100 * frac:.0f} % of the grid has no data "
                          f"(at most {100 * MAX_NODATA_FRACTION:.0f} % can be filled)")
    if frac > 0:
        _, (jj, ii) = ndimage.distance_transform_edt(bad, return_indices=True)
        h = h[jj, ii]
    return h, frac


def dem_heights(cfg: TerrainConfig, ny: int, nx: int, res: float, rng: np.random.Generator | None
                ) -> tuple[np.ndarray, dict]:
    """The DEM's relief (mean 0; RMS ``dem_rms_m`` when set) at the (ny, nx) terrain grid nodes of spacing
    ``res``, float32, and what was done (for ``Terrain.info``). ``rng``: draws the ``random`` window."""
    dem = load_dem(dem_path(cfg))
    cell = cfg.dem_cell_m or dem.cell_m
    if not cell:
        raise ConfigError(f"terrain.dem_cell_m: {dem.path} does not give its cell size: set terrain.dem_cell_m "
                          "(bathy-lc simulate --dem-cell-m)")
    h, nodata = _filled(dem.heights, dem.path)
    if cfg.dem_depths:
        h = -h
    dny, dnx = h.shape
    # Terrain grid node offsets from the grid centre, turned into the DEM's axes.
    xs = np.arange(nx) * res - 0.5 * (nx - 1) * res
    ys = np.arange(ny) * res - 0.5 * (ny - 1) * res
    th = math.radians(cfg.dem_rotation_deg)
    c, s = math.cos(th), math.sin(th)
    # Extent the grid needs in DEM axes (its turned bounding box) against what the DEM has.
    need_u = abs(c) * xs[-1] + abs(s) * ys[-1]
    need_v = abs(s) * xs[-1] + abs(c) * ys[-1]
    have_u, have_v = 0.5 * (dnx - 1) * cell, 0.5 * (dny - 1) * cell
    if need_u > have_u or need_v > have_v:
        raise ConfigError(f"terrain.dem_path: {dem.path}: the DEM covers {2 * have_u:.0f} x {2 * have_v:.0f} m "
                          f"({dnx} x {dny} cells of {cell:g} m) but the terrain needs {2 * need_u:.0f} x "
                          f"{2 * need_v:.0f} m (survey + swath + terrain.margin_m): raise terrain.dem_cell_m or "
                          f"lower terrain.margin_m, or survey a smaller area")
    off_u = off_v = 0.0
    if cfg.dem_window == "random" and rng is not None:
        off_u = float(rng.uniform(-(have_u - need_u), have_u - need_u))
        off_v = float(rng.uniform(-(have_v - need_v), have_v - need_v))
    X, Y = np.meshgrid(xs, ys)
    U = (c * X + s * Y + off_u) / cell + 0.5 * (dnx - 1)  # DEM column
    V = (-s * X + c * Y + off_v) / cell + 0.5 * (dny - 1)  # DEM row
    f = ndimage.map_coordinates(h, [V.ravel(), U.ravel()], order=3, mode="nearest").reshape(ny, nx)
    f -= f.mean()
    rms = float(f.std())
    if cfg.dem_rms_m > 0 and rms > 0:
        f *= cfg.dem_rms_m / rms
    info = {"file": str(dem.path), "cell_m": float(cell), "shape": [dny, dnx], "nodata_filled_fraction": nodata,
            "window_offset_m": [off_u, off_v], "rotation_deg": float(cfg.dem_rotation_deg),
            "relief_rms_unscaled_m": rms, "relief_rms_m": float(f.std())}
    return f.astype(np.float32), info

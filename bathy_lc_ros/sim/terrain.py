"""Seabed height fields: a regular grid with vectorised bilinear queries, and a generator of terrain families.

World frame ENU, seabed z negative (depth = -z). Grid cell ``heights[j, i]`` sits at
``x = x0 + i * resolution``, ``y = y0 + j * resolution``. Families (see :class:`TerrainConfig`):

- ``fractal``: isotropic multi-octave relief by spectral synthesis, P(k) ~ (k^2 + k0^2)^(-beta/2);
- ``lineations``: mega-scale glacial lineations, an anisotropic band-pass spectrum (long along ice flow,
  ridges spaced ``lineation_wavelength_m`` across it);
- ``ploughmarks``: iceberg ploughmarks, curvilinear random-walk furrows with a U-shaped trough and berms,
  rasterised through a Euclidean distance transform to the furrow centre lines (tapered ends);
- ``sandwaves``: asymmetric periodic crests with sinuous crest lines and patchy amplitude; optionally a local
  wavelength varying smoothly over space (the phase warped by a smooth noise field) and megaripples (a second,
  smaller periodic pattern within +-20 deg of the main waves, in patches) on top;
- ``ridges``: isolated ridges (Gaussian cross-section) and escarpments (tanh steps), tapered along length;
- ``boulders``: hemispheroid boulders (lognormal sizes) clustered in fields;
- ``plain``: a nearly flat featureless seabed with decimetre micro-relief (the hard case);
- ``trench``, ``pipeline``: one straight trench/channel or pipeline across the whole grid
  (:mod:`bathy_lc_ros.sim.terrain_features`): on a flat bed, degenerate along the axis;
- ``dem``: a gridded elevation model from a file, e.g. a real survey's (:mod:`bathy_lc_ros.sim.terrain_dem`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sp_fft
from scipy import ndimage

from ..config.sim import TerrainConfig
from . import terrain_features as features
from .terrain_dem import dem_heights


@dataclass
class Terrain:
    """Height field on a regular grid (float32 heights, metres, z up)."""

    heights: np.ndarray  # (ny, nx) float32
    x0: float
    y0: float
    resolution: float
    backscatter: np.ndarray | None = None  # (ny, nx) float32 seabed backscatter strength, dB (same grid)
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.heights = np.ascontiguousarray(self.heights, dtype=np.float32)
        if self.heights.ndim != 2 or min(self.heights.shape) < 2:
            raise ValueError(f"terrain heights must be a 2-D grid of at least 2x2, got {self.heights.shape}")
        self._flat = self.heights.reshape(-1)
        self._slope_bound: float | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid nodes, m."""
        ny, nx = self.heights.shape
        return (self.x0, self.x0 + (nx - 1) * self.resolution, self.y0, self.y0 + (ny - 1) * self.resolution)

    @classmethod
    def from_function(cls, f, extent: tuple[float, float, float, float], resolution: float = 1.0) -> "Terrain":
        """Sample ``f(x, y)`` (vectorised) on a grid covering ``extent`` (for tests and custom seabeds)."""
        xmin, xmax, ymin, ymax = extent
        nx = int(round((xmax - xmin) / resolution)) + 1
        ny = int(round((ymax - ymin) / resolution)) + 1
        xs = xmin + np.arange(nx) * resolution
        ys = ymin + np.arange(ny) * resolution
        X, Y = np.meshgrid(xs, ys)
        return cls(np.asarray(f(X, Y), dtype=np.float32), float(xmin), float(ymin), float(resolution))

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xmin, xmax, ymin, ymax = self.extent
        x, y = np.asarray(x), np.asarray(y)
        return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)

    def _cell(self, x, y):
        ny, nx = self.heights.shape
        fx = np.clip((np.asarray(x, dtype=np.float64) - self.x0) * (1.0 / self.resolution), 0.0, nx - 1.0)
        fy = np.clip((np.asarray(y, dtype=np.float64) - self.y0) * (1.0 / self.resolution), 0.0, ny - 1.0)
        i = np.minimum(fx.astype(np.int64), nx - 2)
        j = np.minimum(fy.astype(np.int64), ny - 2)
        tx = fx - i
        ty = fy - j
        idx = j * nx + i
        f = self._flat
        h00 = f[idx]
        h10 = f[idx + 1]
        h01 = f[idx + nx]
        h11 = f[idx + nx + 1]
        return tx, ty, h00, h10, h01, h11

    def height(self, x, y) -> np.ndarray:
        """Bilinear seabed height z at (x, y) (any matching shapes; outside the grid: clamped to the edge)."""
        tx, ty, h00, h10, h01, h11 = self._cell(x, y)
        a = h10 - h00
        b = h01 - h00
        c = h00 - h10 - h01 + h11
        return h00 + tx * a + ty * (b + tx * c)

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) of the bilinear surface at (x, y)."""
        tx, ty, h00, h10, h01, h11 = self._cell(x, y)
        c = h00 - h10 - h01 + h11
        return ((h10 - h00) + ty * c) / self.resolution, ((h01 - h00) + tx * c) / self.resolution

    def normal(self, x, y) -> np.ndarray:
        """Unit upward surface normal (..., 3)."""
        gx, gy = self.gradient(x, y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def backscatter_at(self, x, y) -> np.ndarray:
        """Seabed backscatter strength (dB) at (x, y); -25 dB everywhere if the terrain has none."""
        if self.backscatter is None:
            return np.full(np.shape(x), -25.0)
        ny, nx = self.heights.shape
        i = np.clip(np.rint((np.asarray(x) - self.x0) / self.resolution), 0, nx - 1).astype(np.int64)
        j = np.clip(np.rint((np.asarray(y) - self.y0) / self.resolution), 0, ny - 1).astype(np.int64)
        return self.backscatter.reshape(-1)[j * nx + i].astype(np.float64)

    @property
    def slope_bound(self) -> float:
        """Lipschitz bound on |grad z| for ray marching: 99th percentile of the slope after 3 m smoothing.

        Rays can step over the rare steeper sub-features (boulder flanks, furrow walls) only at large
        clearance: ~1e-4 of the beams get a slightly different (occluded) return, traded for a fast march.
        """
        if self._slope_bound is None:
            step = 2 if self.heights.size > 4_000_000 else 1
            h = ndimage.gaussian_filter(self.heights[::step, ::step].astype(np.float32),
                                        3.0 / (self.resolution * step))
            gy, gx = np.gradient(h, self.resolution * step)
            self._slope_bound = float(np.clip(np.quantile(np.hypot(gx, gy), 0.99), 0.05, 0.8))
        return self._slope_bound

    def depth_stats(self) -> dict:
        h = self.heights
        return {"depth_min_m": float(-h.max()), "depth_max_m": float(-h.min()), "depth_mean_m": float(-h.mean()),
                "relief_std_m": float(h.std())}


# ---------------------------------------------------------------------------------------------------------------
# Generation


def _kgrid(ny: int, nx: int, res: float):
    kx = np.fft.rfftfreq(nx, d=res).astype(np.float32)
    ky = np.fft.fftfreq(ny, d=res).astype(np.float32)
    return kx[None, :], ky[:, None]


def _spectral(ny: int, nx: int, res: float, amp_fn, rng: np.random.Generator) -> np.ndarray:
    """Real (ny, nx) field with spectrum amplitude ``amp_fn(kx, ky)``, normalised to unit RMS.

    Synthesised on a padded FFT-friendly grid (no wrap-around correlation across the cropped field).
    """
    pad = min(max(ny, nx) // 8, 512)
    nyp, nxp = sp_fft.next_fast_len(ny + pad, real=True), sp_fft.next_fast_len(nx + pad, real=True)
    kx, ky = _kgrid(nyp, nxp, res)
    amp = np.asarray(amp_fn(kx, ky), dtype=np.float32)
    amp[0, 0] = 0.0
    noise = rng.standard_normal((nyp, nxp), dtype=np.float32)
    spec = sp_fft.rfft2(noise)
    spec *= amp
    f = sp_fft.irfft2(spec, s=(nyp, nxp))[:ny, :nx].astype(np.float32)
    f -= f.mean()
    s = float(f.std())
    return f / s if s > 0 else f


def upsample(coarse: np.ndarray, factor: int, ny: int, nx: int) -> np.ndarray:
    """Separable linear interpolation of a grid at ``factor`` x the spacing onto the (ny, nx) fine grid."""
    if factor == 1:
        return coarse[:ny, :nx]

    def axis_weights(n, nc):
        u = np.arange(n) / factor
        i0 = np.minimum(u.astype(np.int64), nc - 2)
        return i0, (u - i0).astype(np.float32)

    i0, tx = axis_weights(nx, coarse.shape[1])
    rows = coarse[:, i0] * (1 - tx)[None, :] + coarse[:, i0 + 1] * tx[None, :]
    j0, ty = axis_weights(ny, coarse.shape[0])
    return (rows[j0] * (1 - ty)[:, None] + rows[j0 + 1] * ty[:, None]).astype(np.float32)


def _coarse_shape(ny: int, nx: int, factor: int) -> tuple[int, int]:
    return max(-(-(ny - 1) // factor) + 1, 2), max(-(-(nx - 1) // factor) + 1, 2)


def at_coarse(fn, ny: int, nx: int, res: float, factor: int) -> np.ndarray:
    """Evaluate ``fn(ny_c, nx_c, res_c)`` on a grid ``factor`` x coarser and upsample (smooth fields only)."""
    factor = max(int(factor), 1)
    if factor == 1:
        return fn(ny, nx, res)
    nyc, nxc = _coarse_shape(ny, nx, factor)
    return upsample(fn(nyc, nxc, res * factor), factor, ny, nx)


def smooth_noise(ny: int, nx: int, res: float, corr_len_m: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-RMS Gaussian-correlated noise with correlation length ``corr_len_m`` (made on a coarse grid)."""
    factor = int(np.clip(corr_len_m / (6.0 * res), 1, 32))

    def make(n1, n2, r):
        c = 0.5 * (2 * np.pi * corr_len_m) ** 2 / 4.0
        return _spectral(n1, n2, r, lambda kx, ky: np.exp(-c * (kx ** 2 + ky ** 2)), rng)

    return at_coarse(make, ny, nx, res, factor)


def fractal(ny, nx, res, beta, wl_max, wl_min, rng) -> np.ndarray:
    k0 = 1.0 / wl_max

    def amp(kx, ky):
        k2 = kx ** 2 + ky ** 2
        return (k2 + k0 ** 2) ** (-beta / 4.0) * np.exp(-k2 * wl_min ** 2)

    return _spectral(ny, nx, res, amp, rng)


def lineations(ny, nx, res, wavelength, aspect, direction_deg, rng) -> np.ndarray:
    th = math.radians(direction_deg)
    kl = 1.0 / wavelength

    def amp(kx, ky):
        k_along = kx * math.cos(th) + ky * math.sin(th)
        k_across = -kx * math.sin(th) + ky * math.cos(th)
        return (np.exp(-0.5 * ((np.abs(k_across) - kl) / (0.35 * kl)) ** 2)
                * np.exp(-0.5 * (k_along * aspect * wavelength) ** 2))

    f = _spectral(ny, nx, res, amp, rng)
    # Ridges are sharper-crested than the troughs between them (streamlined drumlin-like forms).
    f = np.where(f > 0, f * 1.3, f * 0.7)
    return f / max(float(f.std()), 1e-9)


def ploughmarks(ny, nx, res, cfg: TerrainConfig, rng) -> np.ndarray:
    area_km2 = ny * nx * res * res / 1e6
    n = int(rng.poisson(cfg.ploughmark_density_per_km2 * area_km2))
    trough = np.zeros((ny, nx), dtype=np.float32)
    berm = np.zeros((ny, nx), dtype=np.float32)
    if n == 0:
        return trough
    main_dir = rng.uniform(0, np.pi)  # icebergs drift with currents/wind: a loose preferred direction
    ds = 0.5 * res
    step_sigma = math.radians(cfg.ploughmark_curvature_deg_per_100m) * math.sqrt(ds / 100.0)
    for _ in range(n):
        w = cfg.ploughmark_width_m * rng.lognormal(0.0, 0.3)
        depth = cfg.ploughmark_depth_m * rng.lognormal(0.0, 0.35)
        bh = cfg.ploughmark_berm_m * rng.lognormal(0.0, 0.35)
        length = float(np.clip(cfg.ploughmark_length_m * rng.lognormal(0.0, 0.5), 50.0, 5 * cfg.ploughmark_length_m))
        m = max(int(length / ds), 2)
        heading = main_dir + rng.normal(0, 0.6) + (np.pi if rng.random() < 0.5 else 0.0)
        hd = heading + np.cumsum(rng.normal(0.0, step_sigma, m))
        x = rng.uniform(0, nx * res) + np.cumsum(np.cos(hd)) * ds
        y = rng.uniform(0, ny * res) + np.cumsum(np.sin(hd)) * ds
        # Window around the curve (furrow + berms reach ~1.2 w from the centre line).
        pad = int(math.ceil(1.5 * w / res)) + 2
        i = np.rint(x / res).astype(np.int64)
        j = np.rint(y / res).astype(np.int64)
        i0, i1 = max(i.min() - pad, 0), min(i.max() + pad + 1, nx)
        j0, j1 = max(j.min() - pad, 0), min(j.max() + pad + 1, ny)
        if i0 >= i1 or j0 >= j1:
            continue
        u = np.linspace(0.0, 1.0, m)
        tp = (np.clip(np.minimum(u, 1 - u) / 0.1, 0.0, 1.0) ** 0.5).astype(np.float32)  # tapered ends
        ok = (i >= i0) & (i < i1) & (j >= j0) & (j < j1)
        if not ok.any():
            continue
        seed = np.ones((j1 - j0, i1 - i0), dtype=bool)
        seed[j[ok] - j0, i[ok] - i0] = False
        taper = np.zeros(seed.shape, dtype=np.float32)
        taper[j[ok] - j0, i[ok] - i0] = tp[ok]
        dist, (jj, ii) = ndimage.distance_transform_edt(seed, sampling=res, return_indices=True)
        d = dist.astype(np.float32)
        hw = 0.5 * w
        tap = taper[jj, ii]
        tr = -depth * np.clip(1.0 - (d / hw) ** 2, 0.0, None) ** 1.5 * tap
        bm = bh * np.exp(-(((d - hw) / (0.22 * w)) ** 2)) * tap
        # Deepest cut wins, highest berm wins: crossing ploughmarks stay continuous.
        np.minimum(trough[j0:j1, i0:i1], tr, out=trough[j0:j1, i0:i1])
        np.maximum(berm[j0:j1, i0:i1], bm, out=berm[j0:j1, i0:i1])
    return trough + berm


def _phase_warp(ny, nx, res, lam, th, jitter, rng) -> np.ndarray:
    """Displacement (m) along the wave direction ``th`` whose derivative along it has RMS ``jitter / 2``.

    A phase ``2 pi (u + warp) / lam`` has the local wavenumber ``(1 + d warp / du) / lam``: the local wavelength
    varies smoothly by about +-``jitter`` (2 sigma) with a correlation length of 5 wavelengths.
    """
    m = smooth_noise(ny, nx, res, 5.0 * lam, rng)
    gy, gx = np.gradient(m, res)
    s = float((gx * math.cos(th) + gy * math.sin(th)).std())
    return m * np.float32(0.5 * jitter / s) if s > 0 else np.zeros_like(m)


def sandwaves(ny, nx, res, cfg: TerrainConfig, rng) -> np.ndarray:
    lam = cfg.sandwave_wavelength_m
    th = math.radians(cfg.sandwave_direction_deg)
    xs = (np.arange(nx, dtype=np.float32) * res)[None, :]
    ys = (np.arange(ny, dtype=np.float32) * res)[:, None]
    u = xs * math.cos(th) + ys * math.sin(th)
    meander = smooth_noise(ny, nx, res, 4.0 * lam, rng) * cfg.sandwave_sinuosity_m
    phase0 = rng.uniform(0, 2 * np.pi)
    patch = np.clip(0.6 + 0.5 * smooth_noise(ny, nx, res, 10.0 * lam, rng), 0.0, 1.2)
    if cfg.sandwave_wavelength_jitter > 0:  # drawn last: jitter 0 leaves the random stream as it was
        meander = meander + _phase_warp(ny, nx, res, lam, th, cfg.sandwave_wavelength_jitter, rng)
    phase = 2 * np.pi * (u + meander) / lam + phase0
    prof = np.sin(phase) + 0.3 * np.sin(2 * phase)  # asymmetric: steep lee face
    return (prof * patch / 1.05).astype(np.float32)


def megaripples(ny, nx, res, cfg: TerrainConfig, rng) -> np.ndarray:
    """Unit half-height megaripples: a smaller periodic bedform within +-20 deg of the sand waves, in patches."""
    lam = cfg.megaripple_wavelength_m
    th = math.radians(cfg.sandwave_direction_deg + rng.uniform(-20.0, 20.0))
    xs = (np.arange(nx, dtype=np.float32) * res)[None, :]
    ys = (np.arange(ny, dtype=np.float32) * res)[:, None]
    u = xs * math.cos(th) + ys * math.sin(th)
    meander = smooth_noise(ny, nx, res, 4.0 * lam, rng) * np.float32(0.15 * lam)
    if cfg.sandwave_wavelength_jitter > 0:
        meander = meander + _phase_warp(ny, nx, res, lam, th, cfg.sandwave_wavelength_jitter, rng)
    phase = 2 * np.pi * (u + meander) / lam + rng.uniform(0, 2 * np.pi)
    prof = (np.sin(phase) + 0.25 * np.sin(2 * phase)) / 1.1  # max of sin x + 0.25 sin 2x = 1.10
    patch = np.clip(0.6 + 0.5 * smooth_noise(ny, nx, res, 4.0 * cfg.sandwave_wavelength_m, rng), 0.0, 1.2)
    return (prof * patch).astype(np.float32)


def ridges(ny, nx, res, cfg: TerrainConfig, rng) -> np.ndarray:
    out = np.zeros((ny, nx), dtype=np.float32)
    area_km2 = ny * nx * res * res / 1e6
    n = int(rng.poisson(cfg.ridge_density_per_km2 * area_km2))
    W, H = nx * res, ny * res
    for _ in range(n):
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        th = rng.uniform(0, np.pi)
        length = float(np.clip(rng.lognormal(math.log(1500.0), 0.4), 300.0, 6000.0))
        w = cfg.ridge_width_m * rng.lognormal(0.0, 0.3)
        h = cfg.ridge_height_m * rng.lognormal(0.0, 0.35) * (1 if rng.random() < 0.8 else -1)
        escarp = rng.random() < 0.4
        reach = 0.5 * length + 6 * w
        i0, i1 = max(int((cx - reach) / res), 0), min(int((cx + reach) / res) + 1, nx)
        j0, j1 = max(int((cy - reach) / res), 0), min(int((cy + reach) / res) + 1, ny)
        if i0 >= i1 or j0 >= j1:
            continue
        X = (np.arange(i0, i1, dtype=np.float32) * res - cx)[None, :]
        Y = (np.arange(j0, j1, dtype=np.float32) * res - cy)[:, None]
        a = X * math.cos(th) + Y * math.sin(th)  # along
        d = -X * math.sin(th) + Y * math.cos(th)  # across
        env = np.cos(np.clip(a / (0.5 * length), -1.0, 1.0) * (np.pi / 2)) ** 2
        bend = 0.02 * length * np.sin(np.pi * a / length + rng.uniform(0, np.pi))  # gently curved crest
        dd = d - bend
        if escarp:
            across = np.clip((6 * w - np.abs(dd)) / (4 * w), 0.0, 1.0)
            prof = 0.5 * np.tanh(dd / w) * across * 2
        else:
            prof = np.exp(-(dd / (0.5 * w)) ** 2)
        out[j0:j1, i0:i1] += (h * env * prof).astype(np.float32)
    return out


def boulders(ny, nx, res, cfg: TerrainConfig, rng) -> np.ndarray:
    out = np.zeros((ny, nx), dtype=np.float32)
    field_noise = smooth_noise(ny, nx, res, 80.0, rng)
    frac = cfg.boulder_field_fraction
    if frac <= 0:
        return out
    thr = np.quantile(field_noise[::4, ::4], 1.0 - frac) if frac < 1 else -np.inf
    area_km2 = ny * nx * res * res / 1e6
    n = int(rng.poisson(cfg.boulder_density_per_km2 * area_km2))
    if n == 0:
        return out
    bx = rng.uniform(0, (nx - 1) * res, n)
    by = rng.uniform(0, (ny - 1) * res, n)
    keep = field_noise[np.rint(by / res).astype(int), np.rint(bx / res).astype(int)] > thr
    bx, by = bx[keep], by[keep]
    m = bx.size
    if m == 0:
        return out
    r = np.clip(cfg.boulder_radius_m * rng.lognormal(0.0, 0.4, m), 0.5 * res, 3 * cfg.boulder_radius_m)
    h = np.clip(cfg.boulder_height_m * rng.lognormal(0.0, 0.4, m), 0.05, 4 * cfg.boulder_height_m)
    K = int(math.ceil(r.max() / res))
    off = np.arange(-K, K + 1)
    oi, oj = np.meshgrid(off, off)
    ci = np.rint(bx / res).astype(np.int64)[:, None, None] + oi[None]
    cj = np.rint(by / res).astype(np.int64)[:, None, None] + oj[None]
    dx = ci * res - bx[:, None, None]
    dy = cj * res - by[:, None, None]
    q = 1.0 - (dx ** 2 + dy ** 2) / r[:, None, None] ** 2
    val = h[:, None, None] * np.sqrt(np.clip(q, 0.0, None))
    ok = (q > 0) & (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny)
    flat = out.reshape(-1)
    np.maximum.at(flat, (cj[ok] * nx + ci[ok]), val[ok].astype(np.float32))
    return out


def _factor(target_spacing_m: float, res: float, cap: int = 8) -> int:
    """Coarse-grid factor so that the coarse spacing is at most ``target_spacing_m`` (smooth families)."""
    return int(np.clip(math.floor(target_spacing_m / res), 1, cap))


def generate_terrain(cfg: TerrainConfig, extent: tuple[float, float, float, float],
                     rng: np.random.Generator) -> Terrain:
    """Height field over ``extent`` (xmin, xmax, ymin, ymax) snapped outwards to the grid resolution."""
    res = cfg.resolution_m
    xmin, xmax, ymin, ymax = extent
    x0 = math.floor(xmin / res) * res
    y0 = math.floor(ymin / res) * res
    nx = int(math.ceil((xmax - x0) / res)) + 1
    ny = int(math.ceil((ymax - y0) / res)) + 1
    weights = cfg.family_weights()
    # One child stream per family, so enabling one family does not change the others.
    streams = dict(zip(("fractal", "lineations", "ploughmarks", "sandwaves", "ridges", "boulders", "plain", "bs"),
                       rng.spawn(8)))
    # Families added later spawn after those: children 8, 9, ... (the first eight streams stay as they were).
    streams.update(zip(("trench", "pipeline"), rng.spawn(2)))
    if weights.get("dem", 0.0) > 0:  # its window stream, spawned only for a mission that has a DEM
        streams["dem"] = rng.spawn(1)[0]
    dem_info = None
    h = np.zeros((ny, nx), dtype=np.float32)
    comp_std: dict[str, float] = {}
    boulder_h = None
    for fam, w in weights.items():
        if w <= 0:
            continue
        r = streams[fam]
        if fam == "fractal":
            f = fractal(ny, nx, res, cfg.fractal_beta, cfg.fractal_max_wavelength_m, cfg.fractal_min_wavelength_m, r)
            f *= cfg.fractal_rms_m
        elif fam == "lineations":
            f = at_coarse(lambda a, b, rr: lineations(a, b, rr, cfg.lineation_wavelength_m, cfg.lineation_aspect,
                                                      cfg.lineation_direction_deg, r),
                          ny, nx, res, _factor(cfg.lineation_wavelength_m / 30.0, res)) * cfg.lineation_amplitude_m
        elif fam == "ploughmarks":
            f = at_coarse(lambda a, b, rr: ploughmarks(a, b, rr, cfg, r), ny, nx, res,
                          _factor(cfg.ploughmark_width_m / 15.0, res, 4))
        elif fam == "sandwaves":
            f = at_coarse(lambda a, b, rr: sandwaves(a, b, rr, cfg, r), ny, nx, res,
                          _factor(cfg.sandwave_wavelength_m / 20.0, res, 4)) * cfg.sandwave_amplitude_m
            if cfg.megaripple_amplitude_m > 0:
                f += at_coarse(lambda a, b, rr: megaripples(a, b, rr, cfg, r), ny, nx, res,
                               _factor(cfg.megaripple_wavelength_m / 20.0, res, 4)) * cfg.megaripple_amplitude_m
        elif fam == "ridges":
            f = at_coarse(lambda a, b, rr: ridges(a, b, rr, cfg, r), ny, nx, res,
                          _factor(cfg.ridge_width_m / 20.0, res))
        elif fam == "boulders":
            f = boulders(ny, nx, res, cfg, r)
            boulder_h = f
        elif fam == "plain":
            f = fractal(ny, nx, res, 2.5, 300.0, 3.0, r) * cfg.plain_rms_m
        elif fam == "trench":
            f = features.trench(ny, nx, res, cfg)
        elif fam == "pipeline":
            f = features.pipeline(ny, nx, res, cfg, r)
        elif fam == "dem":
            f, dem_info = dem_heights(cfg, ny, nx, res, r)
        else:  # pragma: no cover - validated by the config
            raise ValueError(fam)
        f *= np.float32(w)
        comp_std[fam] = float(f.std())
        h += f
    # Regional slope and base depth.
    th = math.radians(cfg.regional_slope_dir_deg)
    g = math.tan(math.radians(cfg.regional_slope_deg))
    xs = (x0 + np.arange(nx, dtype=np.float64) * res)
    ys = (y0 + np.arange(ny, dtype=np.float64) * res)
    cx, cy = 0.5 * (xs[0] + xs[-1]), 0.5 * (ys[0] + ys[-1])
    h += (-g * ((xs - cx) * math.cos(th))).astype(np.float32)[None, :]
    h += (-g * ((ys - cy) * math.sin(th))).astype(np.float32)[:, None]
    h += np.float32(-cfg.mean_depth_m)
    # Backscatter: sediment patches (+ harder boulders, softer furrow fill).
    rb = streams["bs"]
    bs = -27.0 + 3.5 * smooth_noise(ny, nx, res, 120.0, rb) + 1.0 * smooth_noise(ny, nx, res, 15.0, rb)
    if boulder_h is not None:
        bs += 8.0 * np.clip(boulder_h / max(cfg.boulder_height_m, 1e-3), 0.0, 1.0)
    terrain = Terrain(h, float(x0), float(y0), float(res), backscatter=bs.astype(np.float32))
    terrain.info = {"families": {k: float(v) for k, v in weights.items() if v > 0},
                    "family_std_m": comp_std, "grid_shape": [ny, nx], "resolution_m": res,
                    "extent_m": list(terrain.extent), **terrain.depth_stats()}
    if dem_info is not None:
        terrain.info["dem"] = dem_info
    axes = {fam: features.axis_info(fam, ny, nx, res, x0, y0, cfg) for fam in features.STRAIGHT_FAMILIES
            if weights.get(fam, 0.0) > 0}
    if axes:
        terrain.info["axes"] = axes
    return terrain

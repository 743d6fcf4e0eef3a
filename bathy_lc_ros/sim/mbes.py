"""Kongsberg EM 2040-like multibeam echosounder: beam fan, ping timing, vectorised ray casting, noise.

Sonar frame ``mbes_link``: same axes as ``base_link`` (x forward, y port, z up), mounted at the lever arm of
:class:`MbesConfig` (default 1 m forward, 0.5 m below base_link), optionally rotated by ``mount_rpy_deg``.
Beam angle theta runs from -half (port) to +half (starboard); beam direction in the sonar frame is
``(0, -sin theta, -cos theta)`` (the fan points straight down in the across-track plane). A return is the
point ``range * direction`` in the sonar frame.

Ray casting: each beam marches from the sonar with a conservative step ``clearance / (|d_z| + s |d_h|)``
(``s`` a bound on the seabed slope, at least ``march_min_step_m``) until it is below the seabed, then the bracket
is refined by bisection and a final regula-falsi step (exact on planar cells). All beams of a batch of pings
are processed together; only rays still marching are evaluated at each step.
"""
from __future__ import annotations

import math

import numpy as np

from .. import geometry as geo
from ..config.sim import MbesConfig
from .terrain import Terrain


def beam_angles(cfg: MbesConfig) -> np.ndarray:
    """(B,) across-track beam angles, rad, port (negative) to starboard (positive), equiangular."""
    half = math.radians(cfg.swath_deg) / 2.0
    return np.linspace(-half, half, cfg.num_beams)


def beam_directions(cfg: MbesConfig) -> np.ndarray:
    """(B, 3) unit beam directions in the sonar frame."""
    th = beam_angles(cfg)
    return np.column_stack([np.zeros_like(th), -np.sin(th), -np.cos(th)])


def T_base_sonar(cfg: MbesConfig) -> np.ndarray:
    """Fixed extrinsic base_link -> mbes_link (published on /tf_static)."""
    r, p, y = np.radians(cfg.mount_rpy_deg)
    return geo.make_T(geo.rpy_to_R(r, p, y), cfg.lever_arm_m)


def ping_interval(slant_range_m: np.ndarray, cfg: MbesConfig) -> np.ndarray:
    """Ping period: two-way travel time of the outer beam plus overhead (s)."""
    return 2.0 * np.minimum(slant_range_m, cfg.max_range_m) / cfg.sound_speed_mps + cfg.ping_overhead_s


def raycast(terrain: Terrain, origins: np.ndarray, dirs: np.ndarray, max_range: float, min_step: float = 0.5,
            bisection_iterations: int = 3, max_iterations: int = 200, slope: float | None = None) -> np.ndarray:
    """Slant range of each ray (N,) to its first seabed crossing; NaN = no return (beyond range / off the grid).

    ``origins`` (N, 3) and unit ``dirs`` (N, 3) in the world frame; rays must start above the seabed.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    N = len(o)
    s = terrain.slope_bound if slope is None else slope
    xmin, xmax, ymin, ymax = terrain.extent
    lo = np.full(N, np.nan)
    hi = np.full(N, np.nan)
    # Working set (compacted every iteration): ids, origin, direction, 1/denominator, range, previous range.
    ids = np.arange(N)
    ox, oy, oz = o[:, 0].copy(), o[:, 1].copy(), o[:, 2].copy()
    dx, dy, dz = d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy()
    inv = 1.0 / np.maximum(np.maximum(-dz, 0.0) + s * np.hypot(dx, dy), 1e-3)
    r = np.zeros(N)
    rp = np.zeros(N)
    for _ in range(max_iterations):
        if ids.size == 0:
            break
        px = ox + r * dx
        py = oy + r * dy
        c = oz + r * dz - terrain.height(px, py)
        inside = (px >= xmin) & (px <= xmax) & (py >= ymin) & (py <= ymax)
        crossed = (c <= 0.0) & inside
        if crossed.any():
            hi[ids[crossed]] = r[crossed]
            lo[ids[crossed]] = rp[crossed]
        rn = r + np.maximum(c * inv, min_step)
        keep = inside & ~crossed & (rn <= max_range)
        ids, ox, oy, oz, dx, dy, dz, inv, rp, r = (a[keep] for a in (ids, ox, oy, oz, dx, dy, dz, inv, r, rn))
    hit = np.flatnonzero(np.isfinite(hi))
    out = np.full(N, np.nan)
    if hit.size == 0:
        return out
    ox, oy, oz = o[hit, 0], o[hit, 1], o[hit, 2]
    dx, dy, dz = d[hit, 0], d[hit, 1], d[hit, 2]
    a, b = lo[hit], hi[hit]

    def clearance(rr):
        return oz + rr * dz - terrain.height(ox + rr * dx, oy + rr * dy)

    ca, cb = clearance(a), clearance(b)
    # Bisection, then false-position steps (exact on planar cells, superlinear on smooth bilinear ones).
    for k in range(bisection_iterations + 3):
        if k < bisection_iterations:
            m = 0.5 * (a + b)
        else:
            den = ca - cb
            ok = den > 1e-12
            m = a + np.clip(np.where(ok, ca / np.where(ok, den, 1.0), 0.5), 0.0, 1.0) * (b - a)
        cm = clearance(m)
        below = cm <= 0.0
        b = np.where(below, m, b)
        cb = np.where(below, cm, cb)
        a = np.where(below, a, m)
        ca = np.where(below, ca, cm)
    den = ca - cb
    ok = den > 1e-12
    frac = np.where(ok, ca / np.where(ok, den, 1.0), 1.0)
    out[hit] = a + np.clip(frac, 0.0, 1.0) * (b - a)
    return out


class MbesSimulator:
    """Ray-cast + noise model for batches of pings."""

    def __init__(self, cfg: MbesConfig, terrain: Terrain, rng: np.random.Generator, noise: bool = True):
        self.cfg = cfg
        self.terrain = terrain
        self.rng = rng
        self.noise = noise
        self.dirs_sonar = beam_directions(cfg)
        self.angles = beam_angles(cfg)
        self.T_base_sonar = T_base_sonar(cfg)

    def ping_batch(self, T_world_base: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
        """Returns per ping (points (n_i, 3) float32 sonar frame, intensity (n_i,) float32) and the ranges (P, B).

        ``T_world_base`` (P, 4, 4) is the true vehicle pose at each ping time.
        """
        cfg = self.cfg
        T_ws = T_world_base @ self.T_base_sonar  # (P, 4, 4)
        P, B = len(T_ws), len(self.dirs_sonar)
        dirs_w = np.einsum("pij,bj->pbi", T_ws[:, :3, :3], self.dirs_sonar).reshape(-1, 3)
        orig = np.repeat(T_ws[:, :3, 3], B, axis=0)
        rng_true = raycast(self.terrain, orig, dirs_w, cfg.max_range_m, cfg.march_min_step_m,
                           cfg.bisection_iterations, cfg.max_march_iterations)
        valid = np.isfinite(rng_true)
        r = np.where(valid, rng_true, 0.0)
        hitp = orig + r[:, None] * dirs_w
        nrm = self.terrain.normal(hitp[:, 0], hitp[:, 1])
        cos_inc = np.clip(np.abs(np.einsum("ij,ij->i", nrm, dirs_w)), 1e-3, 1.0)
        sin2 = 1.0 - cos_inc ** 2
        th = np.tile(self.angles, P)
        rr = r.copy()
        intensity = np.zeros(P * B)
        if self.noise:
            g = self.rng
            sigma = cfg.range_noise_m + cfg.range_noise_frac * r * (1.0 + cfg.incidence_noise_gain * sin2)
            rr = r + g.standard_normal(P * B) * sigma
            half = math.radians(cfg.swath_deg) / 2.0
            p_drop = cfg.dropout_prob + cfg.outer_dropout_prob * (np.abs(th) / half) ** 4
            valid &= g.random(P * B) >= p_drop
            outl = g.random(P * B) < cfg.outlier_prob
            lo_f, hi_f = cfg.outlier_range_frac
            rr = np.where(outl, r * g.uniform(lo_f, hi_f, P * B), rr)
            speckle = g.standard_normal(P * B) * 2.0
        else:
            outl = np.zeros(P * B, dtype=bool)
            speckle = 0.0
        if cfg.intensity:
            bs = self.terrain.backscatter_at(hitp[:, 0], hitp[:, 1])
            intensity = bs + 10.0 * np.log10(cos_inc ** 2 + 0.01) + speckle
            intensity = np.where(outl, -55.0 + 5.0 * np.tanh(speckle), intensity)
        pts = (rr[:, None] * np.tile(self.dirs_sonar, (P, 1))).astype(np.float32)
        valid = valid.reshape(P, B)
        counts = valid.sum(axis=1)
        flat = valid.reshape(-1)
        splits = np.cumsum(counts)[:-1]
        points = np.split(pts[flat], splits)
        inten = np.split(intensity[flat].astype(np.float32), splits)
        return points, inten, rng_true.reshape(P, B)

"""Streaming cylindrical submap builder (ROS-free): pings + DR poses -> submaps.

A submap is centred on a ping every ``spacing_m`` of DR travel. It holds every beam return within
``radius_m`` (xy) of the centre ping's vehicle position, from pings within ``window_m`` of DR travel before
and after the centre ping, downsampled (random, spike filter, then grid or farthest-point; or a mean grid)
to ``num_points`` and expressed in the submap frame = DR pose of base_link at the centre ping.
"""
from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .. import geometry as geo
from ..config.submaps import SubmapConfig
from ..types import Submap

log = logging.getLogger(__name__)


@dataclass
class _BufferedPing:
    stamp_ns: int
    travelled_m: float
    T_odom_base: np.ndarray
    points_odom: np.ndarray  # (B, 3) float64


def farthest_point_sample(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` farthest-point samples of (N, 3) ``points``, starting at index 0 (open3d, C++)."""
    import open3d as o3d  # local: heavy import

    if n >= len(points):
        return np.arange(len(points))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    sampled = np.asarray(pc.farthest_point_down_sample(n).points)
    # Map back to indices (FPS returns a subset of the input points, in sampling order).
    from scipy.spatial import cKDTree
    _, idx = cKDTree(points).query(sampled)
    return idx


def _row_median(a: np.ndarray) -> np.ndarray:
    """np.median(a, axis=1) for a few columns (a sort is ~5x faster than np.median's partition here)."""
    s = np.sort(a, axis=1)
    k = a.shape[1]
    return s[:, k // 2] if k % 2 else 0.5 * (s[:, k // 2 - 1] + s[:, k // 2])


def spike_mask(points: np.ndarray, k: int, min_dz: float, mad_factor: float) -> np.ndarray:
    """(N,) bool, True = keep: |z - median z of the k nearest xy neighbours| <= max(min_dz, mad_factor * sigma)."""
    from scipy.spatial import cKDTree

    if k <= 0 or len(points) <= k:
        return np.ones(len(points), dtype=bool)
    _, idx = cKDTree(points[:, :2]).query(points[:, :2], k=k + 1)
    zn = points[idx[:, 1:], 2]
    med = _row_median(zn)
    sigma = 1.4826 * _row_median(np.abs(zn - med[:, None]))
    return np.abs(points[:, 2] - med) <= np.maximum(min_dz, mad_factor * sigma)


def _cell_keys(xy: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) cell key and (N, 2) cell index of (N, 2) ``xy`` (>= 0) on square cells of size ``c``."""
    ij = np.floor(xy / c).astype(np.int64)
    return ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1], ij


def _count_cells(key: np.ndarray) -> int:
    """len(np.unique(key)) of (N,) keys >= 0: an occupancy array where the keys are dense (O(N), ~30x faster on a
    submap's 16 k points), np.unique where they are sparse (tiny cells: the array would be large)."""
    top = int(key.max(initial=-1)) + 1
    if top > 16 * len(key) + 1024:
        return len(np.unique(key))
    occupied = np.zeros(top, dtype=bool)
    occupied[key] = True
    return int(np.count_nonzero(occupied))


def _grid_cells(xy: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The largest xy cell size (bisection, 1 % tolerance) giving >= ``n`` occupied cells of (N, 2) ``xy``
    (>= 0); -> (cell key (N,), cell index (N, 2), cell size)."""
    extent = float(np.ptp(xy, axis=0).prod()) or 1.0
    lo, hi = 1e-6, 2.0 * np.sqrt(extent / n) + 1e-6  # hi: too coarse (< n cells) or the full box
    while _count_cells(_cell_keys(xy, hi)[0]) >= n:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 0.01 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _count_cells(_cell_keys(xy, mid)[0]) >= n else (lo, mid)
    key, ij = _cell_keys(xy, lo)
    return key, ij, lo


def grid_sample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` spatially even samples of (N, 3) ``points``: a fast stand-in for FPS on 2.5-D seabed.

    The xy cell size is the largest (bisection, 1 % tolerance) giving >= n occupied cells; each cell keeps the
    point nearest its centre; surplus cells are dropped at random. O(N log N) per step vs FPS's O(N n).
    """
    N = len(points)
    if n >= N:
        return np.arange(N)
    xy = points[:, :2] - points[:, :2].min(axis=0)
    key, ij, c = _grid_cells(xy, n)
    d2 = np.sum((xy - (ij + 0.5) * c) ** 2, axis=1)
    order = np.lexsort((d2, key))  # by cell, nearest the cell centre first
    first = order[np.concatenate([[True], np.diff(key[order]) != 0])]
    if len(first) > n:
        first = first[rng.choice(len(first), n, replace=False)]
    return np.sort(first)


def sounding_noise(points: np.ndarray, max_points: int = 30000) -> float:
    """Robust sigma (m) of the soundings' vertical noise in (N, 3) ``points`` (every k-th of them, at most
    ``max_points``: cost): the z differences of soundings that share an xy cell the size of the mean sounding
    spacing (1.4826 MAD / sqrt 2). The cells are small enough that relief adds little (a 10 % slope adds ~0.03 m
    in quadrature at 1 m spacing); nan with fewer than 100 such pairs."""
    P = np.asarray(points, dtype=np.float64)
    P = P[::max(1, -(-len(P) // max_points))]
    if len(P) < 200:
        return float("nan")
    xy = P[:, :2] - P[:, :2].min(axis=0)
    area = float(np.prod(np.maximum(np.ptp(xy, axis=0), 1e-6)))
    key, _ = _cell_keys(xy, np.sqrt(area / len(P)))
    order = np.argsort(key, kind="stable")
    k, z = key[order], P[order, 2]
    same = k[1:] == k[:-1]
    if same.sum() < 100:
        return float("nan")
    d = (z[1:] - z[:-1])[same]
    return float(1.4826 * np.median(np.abs(d)) / np.sqrt(2.0))


def grid_mean(points: np.ndarray, n: int, rng: np.random.Generator, clip_m: float = 3.0) -> np.ndarray:
    """``n`` cell points of (N, 3) ``points`` -> (min(n, N), 3): the grid of :func:`grid_sample`, each occupied
    cell's point = the mean of its points within ``clip_m`` (z) of the cell's median (a gridded surface, as
    hydrographic DTMs are built; the mean of xyz together is exact on a plane). With k points per cell the
    sonar's range noise falls ~sqrt(k)-fold, and a spike is outvoted where its cell holds three or more points.
    Surplus cells are dropped at random; the cells come in key order.
    """
    N = len(points)
    if n >= N:
        return np.asarray(points, dtype=np.float64).copy()
    xy = points[:, :2] - points[:, :2].min(axis=0)
    key, _, _ = _grid_cells(xy, n)
    order = np.lexsort((points[:, 2], key))  # by cell, then by z
    P, k_sorted = points[order], key[order]
    starts = np.flatnonzero(np.concatenate([[True], np.diff(k_sorted) != 0]))
    counts = np.diff(np.append(starts, N))
    median = P[starts + (counts - 1) // 2, 2]  # the lower median: one of the cell's points, so it always passes
    cell = np.repeat(np.arange(len(starts)), counts)
    w = (np.abs(P[:, 2] - median[cell]) <= clip_m).astype(np.float64)
    out = np.stack([np.bincount(cell, w * P[:, i]) for i in range(3)], axis=1) / np.bincount(cell, w)[:, None]
    if len(out) > n:
        out = out[np.sort(rng.choice(len(out), n, replace=False))]
    return out


def downsample(points: np.ndarray, cfg: SubmapConfig, rng: np.random.Generator) -> np.ndarray:
    """Random subsample to ``presample_points``, spike filter, ``cfg.downsample`` to ``num_points``;
    ``grid_mean`` grids the presample first and spike-filters the cells; with ``mean_noise_m`` > 0 the presample
    holds k = (sounding_noise / mean_noise_m)^2 soundings per cell (grid below ``mean_min_soundings``).

    (N, 3) -> (<= num_points, 3)."""
    mode, presample = cfg.downsample, cfg.presample_points
    if mode == "grid_mean" and cfg.mean_noise_m > 0:
        k = (sounding_noise(points) / cfg.mean_noise_m) ** 2  # nan (too few soundings): no averaging
        if k >= cfg.mean_min_soundings:
            presample = int(math.ceil(k * cfg.num_points))
        else:
            mode = "grid"
    if len(points) > presample:
        points = points[np.sort(rng.choice(len(points), presample, replace=False))]
    if mode == "grid_mean":
        if len(points) > cfg.num_points:
            points = grid_mean(points, cfg.num_points, rng, cfg.outlier_min_dz_m)
        return points[spike_mask(points, cfg.outlier_neighbors, cfg.outlier_min_dz_m, cfg.outlier_mad_factor)]
    points = points[spike_mask(points, cfg.outlier_neighbors, cfg.outlier_min_dz_m, cfg.outlier_mad_factor)]
    if len(points) > cfg.num_points:
        if mode == "fps":
            points = points[farthest_point_sample(points, cfg.num_points)]
        elif mode == "grid":
            points = points[grid_sample(points, cfg.num_points, rng)]
        else:
            points = points[np.sort(rng.choice(len(points), cfg.num_points, replace=False))]
    return points


class SubmapBuilder:
    """``add_ping(stamp, points_sonar, T_odom_base) -> Submap | None``; call ``flush()`` at the end.

    If two submaps complete on the same ping (a data gap), the second is returned by the next call:
    nothing is dropped. Pings are georeferenced with ``T_odom_base @ T_base_sonar`` unless already in odom.
    """

    def __init__(self, cfg: SubmapConfig | None = None, T_base_sonar: np.ndarray | None = None):
        self.cfg = cfg or SubmapConfig()
        self.T_base_sonar = np.eye(4) if T_base_sonar is None else np.asarray(T_base_sonar, dtype=float)
        if not geo.is_rigid(self.T_base_sonar, tol=1e-4):
            raise ValueError("T_base_sonar must be a finite rigid 4x4 transform")
        self._pings: deque[_BufferedPing] = deque()
        self._pending_centres: deque[_BufferedPing] = deque()
        self._ready: deque[Submap] = deque()
        self._travelled = 0.0
        self._next_centre_at = 0.0
        self._last_pos: np.ndarray | None = None
        self._last_stamp: int | None = None
        self._next_id = 0
        self.skipped: list[tuple[int, int]] = []  # (centre stamp, raw point count) of rejected centres
        self.pings_seen = 0

    def add_ping(self, stamp_ns: int, points: np.ndarray, T_odom_base: np.ndarray,
                 georeferenced: bool = False) -> Submap | None:
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"ping at {stamp_ns} ns: points must be (B, 3), got {points.shape}")
        if not geo.is_rigid(T_odom_base, tol=1e-4):
            raise ValueError(f"ping at {stamp_ns} ns: DR pose is not a finite rigid transform")
        if self._last_stamp is not None and stamp_ns <= self._last_stamp:
            raise ValueError(f"ping at {stamp_ns} ns is not after the previous ping ({self._last_stamp} ns)")
        points = points[np.all(np.isfinite(points), axis=1)]
        T_odom_sonar = np.asarray(T_odom_base) if georeferenced else np.asarray(T_odom_base) @ self.T_base_sonar
        pos = np.asarray(T_odom_base)[:3, 3]
        if self._last_pos is not None:
            self._travelled += float(np.linalg.norm(pos - self._last_pos))
        self._last_pos, self._last_stamp = pos.copy(), int(stamp_ns)
        self.pings_seen += 1
        ping = _BufferedPing(int(stamp_ns), self._travelled, np.asarray(T_odom_base, dtype=float).copy(),
                             points if georeferenced else geo.transform_points(T_odom_sonar, points))
        self._pings.append(ping)
        if self._travelled >= self._next_centre_at:
            self._pending_centres.append(ping)
            self._next_centre_at = self._travelled + self.cfg.spacing_m
        while self._pending_centres and self._travelled - self._pending_centres[0].travelled_m > self.cfg.window_m:
            self._emit(self._pending_centres.popleft())
        self._trim()
        return self._ready.popleft() if self._ready else None

    def flush(self) -> list[Submap]:
        """End of data: build the pending centres with the pings available and return all ready submaps."""
        while self._pending_centres:
            self._emit(self._pending_centres.popleft())
        out = list(self._ready)
        self._ready.clear()
        return out

    def _trim(self) -> None:
        oldest_needed = (self._pending_centres[0].travelled_m if self._pending_centres else self._travelled)
        while self._pings and self._pings[0].travelled_m < oldest_needed - self.cfg.window_m:
            self._pings.popleft()

    def _emit(self, centre: _BufferedPing) -> None:
        lo, hi = centre.travelled_m - self.cfg.window_m, centre.travelled_m + self.cfg.window_m
        members = [p for p in self._pings if lo <= p.travelled_m <= hi and len(p.points_odom)]
        if not members:
            self.skipped.append((centre.stamp_ns, 0))
            return
        pts = np.concatenate([p.points_odom for p in members])
        c_xy = centre.T_odom_base[:2, 3]
        pts = pts[np.sum((pts[:, :2] - c_xy) ** 2, axis=1) <= self.cfg.radius_m ** 2]
        if len(pts) < self.cfg.min_points:
            log.info("no submap at %d ns: %d points within %.0f m (< min_points %d)", centre.stamp_ns, len(pts),
                     self.cfg.radius_m, self.cfg.min_points)
            self.skipped.append((centre.stamp_ns, len(pts)))
            return
        rng = np.random.default_rng([self.cfg.seed, centre.stamp_ns % (2**63)])
        pts = downsample(pts, self.cfg, rng)
        T_odom_submap = centre.T_odom_base
        pts_submap = geo.transform_points(geo.inv(T_odom_submap), pts).astype(np.float32)
        self._ready.append(Submap(id=self._next_id, stamp_ns=centre.stamp_ns, T_odom_submap=T_odom_submap.copy(),
                                  first_ping_stamp_ns=members[0].stamp_ns, last_ping_stamp_ns=members[-1].stamp_ns,
                                  points=pts_submap, travelled_m=centre.travelled_m))
        self._next_id += 1

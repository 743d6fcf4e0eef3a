"""Terrain-correlation landscape: how well the registered source fits the target under every horizontal shift.

Both clouds (the source already registered into the target frame) are gridded into mean heights; for every shift
d of the source, ``cost(d)`` is the variance of the height difference over the overlapping cells (a free vertical
offset, as a registration would absorb it). FFT cross-correlations give every shift at once (six correlations of
masks and heights). Periodic seabed shows minima one wavelength apart; a trench or a flat plain a valley or a
plateau: the alternatives a registration must beat before it may be trusted.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.ndimage import minimum_filter


class Landscape(NamedTuple):
    shifts_x: np.ndarray  # (nx,) m
    shifts_y: np.ndarray  # (ny,) m
    cost: np.ndarray  # (ny, nx) m^2, nan where the overlap is too small
    overlap: np.ndarray  # (ny, nx) overlapping cells


class Alternative(NamedTuple):
    shift: np.ndarray  # (2,) m: move the source by this in the target frame
    cost: float
    overlap: int


def _grid(P: np.ndarray, x0: float, y0: float, cell: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Mean height per cell and the occupancy mask on a (ny, nx) grid anchored at (x0, y0)."""
    i = np.floor((P[:, 0] - x0) / cell).astype(np.int64)
    j = np.floor((P[:, 1] - y0) / cell).astype(np.int64)
    ok = (i >= 0) & (i < shape[1]) & (j >= 0) & (j < shape[0])
    flat = j[ok] * shape[1] + i[ok]
    cnt = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape).astype(float)
    s = np.bincount(flat, weights=P[ok, 2], minlength=shape[0] * shape[1]).reshape(shape)
    m = cnt > 0
    z = np.where(m, s / np.maximum(cnt, 1), 0.0)
    return z, m.astype(float)


def shift_landscape(target_points: np.ndarray, source_points_in_target: np.ndarray, cell_m: float = 2.0,
                    max_shift_m: float = 100.0, min_overlap_fraction: float = 0.3,
                    min_overlap_cells: int | None = None) -> Landscape:
    """The cost of every shift within +-max_shift_m (grid steps of cell_m) of the source against the target;
    nan where fewer cells overlap than ``min_overlap_fraction`` of those at zero shift (or, when given, than
    ``min_overlap_cells``)."""
    A, B = np.asarray(target_points, dtype=float), np.asarray(source_points_in_target, dtype=float)
    lo = np.minimum(A[:, :2].min(0), B[:, :2].min(0)) - cell_m
    hi = np.maximum(A[:, :2].max(0), B[:, :2].max(0)) + cell_m
    n = np.ceil((hi - lo) / cell_m).astype(int)
    k = int(np.ceil(max_shift_m / cell_m))
    shape = (int(n[1]), int(n[0]))
    zt, mt = _grid(A, lo[0], lo[1], cell_m, shape)
    zs, ms = _grid(B, lo[0], lo[1], cell_m, shape)
    fy, fx = (int(2 ** np.ceil(np.log2(s + k + 1))) for s in shape)  # zero padding: no wrap-around

    def F(a):
        return np.fft.rfft2(a, s=(fy, fx))

    Ft = {p: F(mt * zt ** p) for p in (0, 1, 2)}
    Fs = {p: F(ms * zs ** p) for p in (0, 1, 2)}

    def corr(p: int, q: int) -> np.ndarray:  # sum_x a_p(x + d) b_q(x), a = target, b = source
        return np.fft.irfft2(Ft[p] * np.conj(Fs[q]), s=(fy, fx))

    N = corr(0, 0)
    S1 = corr(1, 0) - corr(0, 1)
    S2 = corr(2, 0) - 2.0 * corr(1, 1) + corr(0, 2)
    idx = np.r_[np.arange(-k, k + 1)]
    sub = np.ix_(idx % fy, idx % fx)
    N, S1, S2 = np.rint(N[sub]), S1[sub], S2[sub]
    with np.errstate(invalid="ignore", divide="ignore"):
        cost = S2 / N - (S1 / N) ** 2
    need = min_overlap_fraction * N[k, k] if min_overlap_cells is None else min_overlap_cells
    cost = np.where(N >= max(need, 10), np.maximum(cost, 0.0), np.nan)
    shifts = idx * cell_m
    return Landscape(shifts, shifts.copy(), cost, N.astype(int))


def occupied_cells(points: np.ndarray, cell_m: float) -> int:
    """Number of distinct xy cells of size ``cell_m`` that ``points`` (N, 3) occupy."""
    ij = np.floor(np.asarray(points, dtype=float)[:, :2] / cell_m).astype(np.int64)
    return int(len(np.unique(ij, axis=0))) if len(ij) else 0


def local_minima(land: Landscape, min_separation_m: float, max_cost: float, neighbourhood_m: float = 10.0,
                 limit: int = 3, plausible=None) -> list[Alternative]:
    """Local minima of the landscape at least ``min_separation_m`` from zero shift with cost <= ``max_cost``,
    best first; ``plausible(shift (2,)) -> bool`` filters them (e.g. the DR gate)."""
    step = float(land.shifts_x[1] - land.shifts_x[0]) if len(land.shifts_x) > 1 else 1.0
    size = max(3, int(round(neighbourhood_m / step)) | 1)
    c = np.where(np.isfinite(land.cost), land.cost, np.inf)
    is_min = (c == minimum_filter(c, size=size, mode="constant", cval=np.inf)) & np.isfinite(c) & (c <= max_cost)
    X, Y = np.meshgrid(land.shifts_x, land.shifts_y)
    far = np.hypot(X, Y) >= min_separation_m
    jj, ii = np.nonzero(is_min & far)
    order = np.argsort(c[jj, ii], kind="stable")
    out = []
    for o in order:
        d = np.array([X[jj[o], ii[o]], Y[jj[o], ii[o]]])
        if plausible is not None and not plausible(d):
            continue
        out.append(Alternative(d, float(c[jj[o], ii[o]]), int(land.overlap[jj[o], ii[o]])))
        if len(out) >= limit:
            break
    return out


class CorrelationPeak(NamedTuple):
    T_target_source: np.ndarray  # (4, 4) the searched pose moved to the peak: an initial pose for GICP
    shift: np.ndarray  # (2,) m, in the target frame, after turning by yaw_deg
    yaw_deg: float  # turn of the source about its centroid (in the target frame)
    cost: float  # m^2: variance of the height difference over the overlap
    overlap: int  # overlapping cells
    contrast: float  # median cost of its landscape / its cost: ~1.5-2 on a flat bed, 3-6 low relief, 8+ rough


def turn_about(centre_xy: np.ndarray, yaw_deg: float) -> np.ndarray:
    """(4, 4) turn by ``yaw_deg`` about the vertical through ``centre_xy`` (2,)."""
    from ..geometry import make_T, rot_z

    R = rot_z(np.radians(yaw_deg))
    c = np.asarray(centre_xy, dtype=float)
    return make_T(R, np.r_[c - R[:2, :2] @ c, 0.0])


def correlation_search(target_points: np.ndarray, source_points: np.ndarray, T_target_source: np.ndarray,
                       max_shift_m: float, yaws_deg=(0.0,), cell_m: float = 2.0, min_overlap_fraction: float = 0.15,
                       min_separation_m: float = 5.0, limit: int = 3, plausible=None) -> list[CorrelationPeak]:
    """Terrain-correlation search around ``T_target_source`` (e.g. the DR relative pose): the source (N, 3, its own
    frame) turned about its centroid by each of ``yaws_deg`` and shifted within +-``max_shift_m``; the ``limit``
    best local minima of the height-difference variance, at least ``min_separation_m`` apart, best first.

    A shift counts only where at least ``min_overlap_fraction`` of the smaller cloud's cells overlap (the search
    starts far from the answer, so zero shift is no reference). ``plausible(T (4, 4)) -> bool`` filters the peaks
    (e.g. the DR gate). What it gives GICP is a basin, not a verified pose: periodic and flat seabed give several."""
    from ..geometry import make_T, transform_points

    A = np.asarray(target_points, dtype=float)
    B0 = transform_points(np.asarray(T_target_source, dtype=float), np.asarray(source_points, dtype=float))
    need = int(min_overlap_fraction * min(occupied_cells(A, cell_m), occupied_cells(B0, cell_m)))
    c = B0[:, :2].mean(0)
    found: list[CorrelationPeak] = []
    for yaw in yaws_deg:
        T_turn = turn_about(c, yaw)
        land = shift_landscape(A, transform_points(T_turn, B0), cell_m, max_shift_m, min_overlap_cells=need)
        if not np.isfinite(land.cost).any():
            continue
        median = float(np.nanmedian(land.cost))
        for alt in local_minima(land, 0.0, np.inf, neighbourhood_m=min_separation_m, limit=limit):
            T = make_T(t=[alt.shift[0], alt.shift[1], 0.0]) @ T_turn @ T_target_source
            if plausible is None or plausible(T):
                found.append(CorrelationPeak(T, alt.shift, float(yaw), alt.cost, alt.overlap,
                                             median / max(alt.cost, 1e-12)))
    found.sort(key=lambda p: p.cost)
    out: list[CorrelationPeak] = []
    for p in found:  # one peak per basin across the turns
        if all(np.linalg.norm(p.T_target_source[:2, 3] - q.T_target_source[:2, 3]) >= min_separation_m
               for q in out):
            out.append(p)
        if len(out) >= limit:
            break
    return out

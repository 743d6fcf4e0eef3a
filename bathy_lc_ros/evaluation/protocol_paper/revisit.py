"""Which pings lie on the revisit line(s): from the mission sidecar, or found with ground truth."""
from __future__ import annotations

import math

import numpy as np

from ...config.evaluation import RevisitConfig
from ..ground_truth import revisit_mask_from_gt
from .mission_data import MissionData


def revisit_pings(data: MissionData, cfg: RevisitConfig) -> tuple[np.ndarray, str]:
    """Mask (P,) of the pings on revisit lines and where it came from ('sidecar intervals', 'sidecar lines', 'gt')."""
    side = data.sidecar or {}
    if cfg.source in ("auto", "sidecar"):
        iv = side.get("revisit_intervals_ns") or (side.get("revisit") or {}).get("intervals_ns")
        if iv:
            s = data.ping_stamps_ns
            mask = np.zeros(len(s), dtype=bool)
            for a, b in iv:
                mask |= (s >= int(a)) & (s <= int(b))
            return mask, "sidecar revisit intervals"
        lines = (side.get("survey") or {}).get("revisit_lines")
        if lines and data.has_gt:
            return _mask_from_lines(data, lines, cfg), "sidecar revisit lines + GT"
        if cfg.source == "sidecar":
            raise ValueError(f"{data.name}: the sidecar names no revisit pings or lines (revisit.source=sidecar)")
    if not data.has_gt:
        raise ValueError(f"{data.name}: revisit pings need ground truth or a sidecar")
    half = cfg.swath_half_width_m
    if half <= 0:
        w = (side.get("survey") or {}).get("nominal_swath_width_m")
        half = float(w) / 2 if w else data.across_track_reach_m()
    mask = revisit_mask_from_gt(data.ping_stamps_ns, data.T_world_base, half, cfg.min_age_s,
                                cfg.min_heading_diff_deg, cfg.max_yaw_rate_deg_s, cfg.min_run_pings)
    return mask, f"GT (swath half-width {half:.0f} m, > {cfg.min_age_s:.0f} s earlier, > {cfg.min_heading_diff_deg:.0f} deg)"


def _mask_from_lines(data: MissionData, lines, cfg: RevisitConfig) -> np.ndarray:
    from ..ground_truth import _drop_short_runs

    xy = data.T_world_base[:, :2, 3]
    yaw = np.arctan2(data.T_world_base[:, 1, 0], data.T_world_base[:, 0, 0])
    mask = np.zeros(len(xy), dtype=bool)
    for p, q in lines:
        p, q = np.asarray(p, dtype=float)[:2], np.asarray(q, dtype=float)[:2]
        u = q - p
        L = np.linalg.norm(u)
        if L <= 0:
            continue
        u /= L
        s = np.clip((xy - p) @ u, 0.0, L)
        d = np.linalg.norm(xy - (p + s[:, None] * u), axis=1)
        dh = np.abs(np.sin(yaw - math.atan2(u[1], u[0])))  # either direction along the line
        mask |= (d <= cfg.line_tolerance_m) & (dh <= math.sin(math.radians(cfg.heading_tolerance_deg)))
    return _drop_short_runs(mask, cfg.min_run_pings)

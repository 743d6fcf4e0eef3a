"""Simulate a complete MBES survey mission and write it as a rosbag2 (+ JSON sidecar and PNG overview).

Bag topics (all stamps = the simulated time; bag log time = header stamp):

- ``/mbes/pings`` ``sensor_msgs/msg/PointCloud2``: one per ping, frame ``mbes_link``, float32 x y z
  [+ intensity (dB)], dense (dropped beams are omitted);
- ``/gt/odom`` and ``/dr/odom`` ``nav_msgs/msg/Odometry``: ``odom`` -> ``base_link`` at ``survey.odom_rate_hz``
  (ground truth: odom = world, which coincides with odom at mission start), twist = body velocity
  (true / DVL-measured);
  a repeat survey (``repeat`` config) keeps the prior mission's world and terrain: its plan is shifted
  across-track and DR may start off the true start (``repeat`` in the sidecar);
- ``/tf_static`` ``tf2_msgs/msg/TFMessage``: ``base_link`` -> ``mbes_link`` (see :mod:`bathy_lc_ros.sim.mbes`).

``BAG.mission.json`` (next to the bag directory) records the preset, seed, terrain, survey size, drift
statistics, revisit overlap and the full config; ``BAG.mission.png`` shows depth with the GT/DR tracks.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config.base import ConfigError, to_dict, validate
from ..config.sim import SimConfig
from ..types import Ping, Trajectory
from .dead_reckoning import drift_statistics, simulate_dr
from .mbes import MbesSimulator, ping_interval
from .survey import SurveyPlan, VehicleMotion, plan_survey, poses_from_state
from .terrain import Terrain, generate_terrain
from .terrain_features import axis_crosses_rectangle

PING_TOPIC = "/mbes/pings"
GT_TOPIC = "/gt/odom"
DR_TOPIC = "/dr/odom"
TF_STATIC_TOPIC = "/tf_static"
ODOM_FRAME, BASE_FRAME, SONAR_FRAME = "odom", "base_link", "mbes_link"


@dataclass
class Mission:
    config: SimConfig
    seed: int
    terrain: Terrain  # .height(x, y) vectorised; .extent; .resolution
    gt: Trajectory  # T_world_base at odometry rate
    dr: Trajectory  # T_odom_base at the same stamps
    pings: list[Ping]  # points in the sonar frame (float32), stamps ns
    intensities: list[np.ndarray] | None
    T_base_sonar: np.ndarray
    line_ids: np.ndarray  # per ping: survey line index (-1 in turns/transits); revisit lines flagged below
    is_revisit: np.ndarray  # per ping bool
    metadata: dict
    gt_ping_poses: np.ndarray | None = None  # (P, 4, 4) exact T_world_base at each ping stamp
    gt_twist: np.ndarray | None = None  # (K, 3) true body velocity at the odometry stamps
    dr_twist: np.ndarray | None = None  # (K, 3) DVL-measured body velocity
    plan: SurveyPlan | None = field(default=None, repr=False)

    @property
    def ping_stamps_ns(self) -> np.ndarray:
        return np.array([p.stamp_ns for p in self.pings], dtype=np.int64)


# ---------------------------------------------------------------------------------------------------------------
# Pose helpers (vectorised)


def R_to_quat_batch(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 4) quaternions xyzw with w >= 0."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    q = np.empty((len(R), 4))
    tr = m00 + m11 + m22
    cases = [tr > 0, (m00 > m11) & (m00 > m22), m11 > m22]
    done = np.zeros(len(R), dtype=bool)
    for ci, c in enumerate(cases + [np.ones(len(R), dtype=bool)]):
        m = c & ~done
        done |= m
        if not m.any():
            continue
        r = R[m]
        if ci == 0:
            s = np.sqrt(tr[m] + 1.0) * 2
            q[m] = np.column_stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                                    (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s])
        elif ci == 1:
            s = np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2]) * 2
            q[m] = np.column_stack([0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                                    (r[:, 2, 1] - r[:, 1, 2]) / s])
        elif ci == 2:
            s = np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2]) * 2
            q[m] = np.column_stack([(r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s,
                                    (r[:, 0, 2] - r[:, 2, 0]) / s])
        else:
            s = np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]) * 2
            q[m] = np.column_stack([(r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s,
                                    (r[:, 1, 0] - r[:, 0, 1]) / s])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:4] < 0, -q, q)


def quat_to_R_batch(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def interpolate_poses(traj: Trajectory, stamps_ns: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) of ``traj`` at ``stamps_ns``: linear position, normalised-lerp rotation (clamped ends)."""
    ts = np.asarray(traj.stamps_ns, dtype=np.int64)
    q = np.asarray(stamps_ns, dtype=np.int64)
    k = np.clip(np.searchsorted(ts, q, side="right") - 1, 0, len(ts) - 2)
    a = np.clip((q - ts[k]) / np.maximum(ts[k + 1] - ts[k], 1), 0.0, 1.0)
    P = traj.poses
    t = P[k, :3, 3] * (1 - a)[:, None] + P[k + 1, :3, 3] * a[:, None]
    q0 = R_to_quat_batch(P[k, :3, :3])
    q1 = R_to_quat_batch(P[k + 1, :3, :3])
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
    qq = q0 * (1 - a)[:, None] + q1 * a[:, None]
    out = np.zeros((len(q), 4, 4))
    out[:, :3, :3] = quat_to_R_batch(qq)
    out[:, :3, 3] = t
    out[:, 3, 3] = 1.0
    return out


# ---------------------------------------------------------------------------------------------------------------
# Simulation


def _progress(total: int, desc: str, enabled: bool):
    from ..progress import progress_bar  # a tqdm bar on a terminal, a line every 5 % in a log
    return progress_bar(total=total, desc=desc, unit="ping" if "ping" in desc else "msg", enabled=enabled,
                        leave=False)


def _lower_shoals(terrain, sv, plan) -> float:
    """Lower ``terrain`` (in place) so that the seabed along the track lies at least min_depth_m + min_altitude_m
    + 1 m deep (altitude mode with a depth envelope; survey.deepen_shoals) → metres lowered (0: deep enough)."""
    if sv.mode != "altitude" or sv.min_depth_m <= 0.0:
        return 0.0
    xy, _, _ = plan.path.sample(np.arange(0.0, plan.path.length + 1.0, 1.0))
    shortfall = float(terrain.height(xy[:, 0], xy[:, 1]).max()) + sv.min_depth_m + sv.min_altitude_m
    if shortfall <= 0.0:
        return 0.0
    terrain.heights -= np.float32(shortfall + 1.0)  # in place: the height lookups share the grid
    terrain.info.update(terrain.depth_stats())
    return shortfall + 1.0


def simulate_mission(cfg: SimConfig, seed: int, progress: bool = False) -> Mission:
    """Simulate terrain, survey, ground truth, dead reckoning and MBES pings for ``cfg`` (deterministic in seed)."""
    validate(cfg)
    t_wall = time.perf_counter()
    seed = int(seed)
    rp = cfg.repeat
    r_terrain, r_motion, r_dr, r_mbes = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))
    if rp.enabled:
        # The prior mission's terrain stream; motion/DR/MBES from a stream no plain mission uses (fresh noise
        # even when seed == of_seed).
        r_terrain = np.random.default_rng(np.random.SeedSequence(rp.of_seed).spawn(4)[0])
        r_motion, r_dr, r_mbes = (np.random.default_rng(s) for s in np.random.SeedSequence([seed, 1]).spawn(3))
    sv, mb = cfg.survey, cfg.mbes
    half = math.radians(mb.swath_deg) / 2.0
    if sv.mode == "altitude":
        plan_alt = sv.altitude_m
    else:
        plan_alt = cfg.terrain.mean_depth_m - sv.depth_m
        if plan_alt < sv.min_altitude_m:
            raise ConfigError(f"survey.depth_m: {sv.depth_m:g} m is {plan_alt:.1f} m above the mean seabed "
                              f"(terrain.mean_depth_m {cfg.terrain.mean_depth_m:g} m; min_altitude_m "
                              f"{sv.min_altitude_m:g} m)")
    plan = plan_survey(sv, mb.swath_deg, plan_alt)
    # Terrain extent: the track plus the swath half-width (at the deepest expected altitude) plus the margin;
    # a repeat uses the prior's (un-shifted) plan, so its terrain is the prior's grid.
    s = np.arange(0.0, plan.path.length + 5.0, 5.0)
    xy, _, _ = plan.path.sample(s)
    exp_alt = plan_alt + (0.0 if sv.mode == "altitude" else 60.0)
    reach = min(exp_alt * math.tan(half) * 1.15 + 2.0, mb.max_range_m) + cfg.terrain.margin_m
    extent = (xy[:, 0].min() - reach, xy[:, 0].max() + reach, xy[:, 1].min() - reach, xy[:, 1].max() + reach)
    terrain = generate_terrain(cfg.terrain, extent, r_terrain)
    terrain.info["lowered_m"] = _lower_shoals(terrain, sv, plan) if sv.deepen_shoals else 0.0  # the prior's plan
    if rp.enabled and rp.line_offset_m:  # the repeat's own lines, across-track on that terrain
        plan = plan_survey(sv, mb.swath_deg, plan_alt, line_offset_m=rp.line_offset_m)
    offset_xy = plan.rect[0]  # where line 0 starts: the true start
    footprint = survey_footprint(plan)
    for fam, axis in terrain.info.get("axes", {}).items():
        if not axis_crosses_rectangle(axis, footprint):
            raise ConfigError(f"terrain.{fam}_offset_m / {fam}_direction_deg: the {fam} axis (through "
                              f"({axis['point_xy'][0]:.0f}, {axis['point_xy'][1]:.0f}) at {axis['direction_deg']:g} "
                              f"deg) misses the surveyed area")
    t_terrain = time.perf_counter() - t_wall

    motion = VehicleMotion(sv, plan, terrain, r_motion)
    T = motion.duration
    K = int(math.floor(T * sv.odom_rate_hz)) + 1
    t_odom = np.arange(K) / sv.odom_rate_hz
    xyz, rpy, v_w, seg = motion.state(t_odom)
    gt_poses = poses_from_state(xyz, rpy)
    v_body = np.einsum("kji,kj->ki", gt_poses[:, :3, :3], v_w)
    dr = simulate_dr(cfg.dr, t_odom, xyz, rpy, v_w, v_body, r_dr)
    start_error_xy = np.zeros(2)
    if rp.enabled and rp.start_error_m:
        # A bad surface fix: DR (odom frame, origin nominally = world) starts start_error off the true start.
        h = math.radians(rp.start_error_heading_deg)
        start_error_xy = rp.start_error_m * np.array([math.cos(h), math.sin(h)])
        dr.xyz[:, :2] += start_error_xy
    dr_poses = poses_from_state(dr.xyz, dr.rpy)
    start_ns = int(round(sv.start_time_s * 1e9))
    if rp.enabled:
        start_ns += int(round(rp.delay_days * 86400.0 * 1e9))  # integer ns: the delay is exact
    odom_stamps = start_ns + np.round(t_odom * 1e9).astype(np.int64)

    # Ping times: the ping period follows the two-way time of the outer beam (flat seabed at the current
    # sonar altitude) plus overhead; pings fall where the integrated ping phase crosses an integer.
    T_bs = MbesSimulator(mb, terrain, r_mbes).T_base_sonar
    sonar_z = xyz[:, 2] + T_bs[2, 3]
    alt = np.maximum(sonar_z - terrain.height(xyz[:, 0], xyz[:, 1]), 1.0)
    interval = ping_interval(alt / math.cos(half), mb)
    phase = np.concatenate([[0.0], np.cumsum(0.5 * (1 / interval[1:] + 1 / interval[:-1]) * np.diff(t_odom))])
    n_raw = int(math.floor(phase[-1])) + 1
    t_ping = np.interp(np.arange(n_raw, dtype=float), phase, t_odom)[:: mb.ping_decimation]
    ping_stamps = start_ns + np.round(t_ping * 1e9).astype(np.int64)

    sim = MbesSimulator(mb, terrain, r_mbes)
    ping_poses = motion.poses(t_ping)
    _, _, _, ping_seg = motion.state(t_ping)
    seg_line, seg_rev = plan.path.segment_tags()
    per = max(mb.chunk_rays // mb.num_beams, 1)
    pings: list[Ping] = []
    intens: list[np.ndarray] = []
    with _progress(len(t_ping), "simulating pings", progress) as bar:
        for i0 in range(0, len(t_ping), per):
            pts, inten, _ = sim.ping_batch(ping_poses[i0:i0 + per])
            for j, (p, it) in enumerate(zip(pts, inten)):
                pings.append(Ping(int(ping_stamps[i0 + j]), p, SONAR_FRAME))
                intens.append(it)
            bar.update(len(pts))
    t_total = time.perf_counter() - t_wall

    mission = Mission(
        config=cfg, seed=seed, terrain=terrain,
        gt=Trajectory(odom_stamps, gt_poses), dr=Trajectory(odom_stamps.copy(), dr_poses),
        pings=pings, intensities=intens if mb.intensity else None, T_base_sonar=T_bs,
        line_ids=seg_line[ping_seg], is_revisit=seg_rev[ping_seg], metadata={},
        gt_ping_poses=ping_poses, gt_twist=v_body, dr_twist=dr.v_body, plan=plan)
    drift = drift_statistics(t_odom, xyz, rpy[:, 2], dr.xyz, dr.rpy[:, 2])
    n_pts = int(sum(len(p.points) for p in pings))
    world = (f"ENU world = the prior mission's world (seed {rp.of_seed}), odom origin nominally = world origin "
             f"(DR starts repeat.start_error_xy_m off the true start)" if rp.enabled else "ENU world = odom at start")
    mission.metadata = {
        "preset": cfg.name, "seed": seed, "description": _describe(cfg.name),
        "terrain": {**terrain.info, "surveyed": surveyed_terrain_stats(terrain, footprint)},
        "survey": {
            "mode": sv.mode, "num_lines": plan.num_lines, "num_revisit_lines": plan.num_revisit_lines,
            "line_length_m": sv.line_length_m, "line_spacing_m": plan.line_spacing_m,
            "nominal_swath_width_m": plan.swath_width_m,
            "surveyed_area_km2": sv.line_length_m * (plan.rect[3] + plan.swath_width_m) / 1e6,
            "terrain_area_km2": float((terrain.extent[1] - terrain.extent[0])
                                      * (terrain.extent[3] - terrain.extent[2]) / 1e6),
            "duration_s": float(T), "distance_m": float(plan.path.length), "speed_mps": sv.speed_mps,
            "altitude_min_m": motion.altitude_min_m, "altitude_max_m": motion.altitude_max_m,
            "revisit_lines": [[p.tolist(), q.tolist()] for p, q in plan.revisit_segments],
        },
        "mbes": {"num_pings": len(pings), "num_points": n_pts, "num_beams": mb.num_beams,
                 "mean_ping_rate_hz": float(n_raw / max(T, 1e-9)), "ping_decimation": mb.ping_decimation,
                 "points_per_ping": float(n_pts / max(len(pings), 1)),
                 "T_base_sonar": T_bs.tolist()},
        "dr_drift": drift,
        "revisit": {**revisit_statistics(mission),
                    "intervals_ns": _intervals(mission.ping_stamps_ns, mission.is_revisit)},
        "revisit_intervals_ns": _intervals(mission.ping_stamps_ns, mission.is_revisit),
        "lines": _line_table(mission),
        "odometry": {"rate_hz": sv.odom_rate_hz, "num_samples": int(K)},
        "frames": {"odom": ODOM_FRAME, "base": BASE_FRAME, "sonar": SONAR_FRAME,
                   "convention": world + "; base_link x fwd y left z up; mbes_link axes = "
                                 "base_link axes, beams (0, -sin th, -cos th), th port<0 starboard>0"},
        "topics": {PING_TOPIC: "sensor_msgs/msg/PointCloud2", GT_TOPIC: "nav_msgs/msg/Odometry",
                   DR_TOPIC: "nav_msgs/msg/Odometry", TF_STATIC_TOPIC: "tf2_msgs/msg/TFMessage"},
        "timing_s": {"terrain": t_terrain, "total": t_total},
        "config": to_dict(cfg),
    }
    if rp.enabled:
        mission.metadata["repeat"] = {
            "of_seed": rp.of_seed, "prior_preset": cfg.name, "line_offset_m": rp.line_offset_m,
            "line_offset_xy_m": offset_xy.tolist(), "start_error_m": rp.start_error_m,
            "start_error_heading_deg": rp.start_error_heading_deg, "start_error_xy_m": start_error_xy.tolist(),
            "delay_days": rp.delay_days, "prior_start_time_s": sv.start_time_s, "start_time_ns": start_ns}
    return mission


def survey_footprint(plan: SurveyPlan) -> np.ndarray:
    """Corners (4, 2) of the lawn-mower swath rectangle: the lines' length by their span +- half a nominal swath."""
    origin, (e, n), L, W = plan.rect
    half = 0.5 * plan.swath_width_m
    return np.array([origin + a * e + b * n for a, b in ((0.0, -half), (L, -half), (L, W + half), (0.0, W + half))])


def surveyed_terrain_stats(terrain: Terrain, footprint: np.ndarray) -> dict:
    """Seabed depth range and relief (max - min, regional slope included) over the grid nodes inside
    ``footprint`` (convex polygon, corners counter-clockwise)."""
    xmin, _, ymin, _ = terrain.extent
    ny, nx = terrain.shape
    res = terrain.resolution
    lo, hi = footprint.min(axis=0), footprint.max(axis=0)
    i0, i1 = max(int((lo[0] - xmin) // res), 0), min(int(math.ceil((hi[0] - xmin) / res)) + 1, nx)
    j0, j1 = max(int((lo[1] - ymin) // res), 0), min(int(math.ceil((hi[1] - ymin) / res)) + 1, ny)
    X = (xmin + np.arange(i0, i1) * res)[None, :]
    Y = (ymin + np.arange(j0, j1) * res)[:, None]
    inside = np.ones((j1 - j0, i1 - i0), dtype=bool)
    for p, q in zip(footprint, np.roll(footprint, -1, axis=0)):
        inside &= (q[0] - p[0]) * (Y - p[1]) - (q[1] - p[1]) * (X - p[0]) >= 0.0
    h = terrain.heights[j0:j1, i0:i1][inside]
    if h.size == 0:
        return {}
    return {"relief_m": float(h.max() - h.min()), "depth_min_m": float(-h.max()), "depth_max_m": float(-h.min()),
            "depth_mean_m": float(-h.mean()), "area_km2": float(h.size * res * res / 1e6)}


def _intervals(stamps: np.ndarray, mask: np.ndarray) -> list[list[int]]:
    """[[first_stamp_ns, last_stamp_ns], ...] of the runs of True in ``mask`` (ping stamps)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]])))
    return [[int(stamps[a]), int(stamps[b - 1])] for a, b in zip(edges[::2], edges[1::2])]


def _line_table(mission: "Mission") -> list[dict]:
    """Per survey line: id, revisit flag, first/last ping stamp and ping count."""
    out = []
    st = mission.ping_stamps_ns
    for lid in np.unique(mission.line_ids[mission.line_ids >= 0]):
        m = mission.line_ids == lid
        out.append({"id": int(lid), "revisit": bool(mission.is_revisit[m][0]), "first_ping_ns": int(st[m][0]),
                    "last_ping_ns": int(st[m][-1]), "num_pings": int(m.sum())})
    return out


def _describe(name: str) -> str:
    from .presets import DESCRIPTIONS
    return DESCRIPTIONS.get(name, "custom configuration (see 'config')")


def georeferenced_cloud(mission: Mission, use: str = "gt") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All returns in the world/odom frame: (points (M, 3) float64, ping_index (M,) int64, track_xy (P, 2)).

    ``use="gt"``: exact true poses at the ping stamps; ``use="dr"``: the DR trajectory interpolated at the ping
    stamps (what a pipeline reading /dr/odom gets). ``track_xy`` is base_link's xy at each ping.
    """
    if use == "gt":
        T_wb = mission.gt_ping_poses if mission.gt_ping_poses is not None else \
            interpolate_poses(mission.gt, mission.ping_stamps_ns)
    elif use == "dr":
        T_wb = interpolate_poses(mission.dr, mission.ping_stamps_ns)
    else:
        raise ValueError(f"use must be 'gt' or 'dr', got {use!r}")
    T_ws = T_wb @ mission.T_base_sonar
    counts = np.array([len(p.points) for p in mission.pings], dtype=np.int64)
    idx = np.repeat(np.arange(len(mission.pings), dtype=np.int64), counts)
    if counts.sum() == 0:
        return np.zeros((0, 3)), idx, T_wb[:, :2, 3].copy()
    P = np.concatenate([p.points for p in mission.pings]).astype(np.float64)
    out = np.empty_like(P)
    for i in range(3):
        out[:, i] = (T_ws[idx, i, 0] * P[:, 0] + T_ws[idx, i, 1] * P[:, 1] + T_ws[idx, i, 2] * P[:, 2]
                     + T_ws[idx, i, 3])
    return out, idx, T_wb[:, :2, 3].copy()


def revisit_statistics(mission: Mission, cell_m: float = 5.0) -> dict:
    """How much revisit pings overlap the earlier lines (from GT), and how far DR has them off.

    Coverage: a raster (``cell_m``) of every return from non-revisit pings earlier than the first revisit ping;
    ``footprint_overlap_fraction`` = fraction of revisit-ping returns falling on covered cells;
    ``overlap_length_m`` = revisit track length whose nadir lies on covered cells. ``dr_offset_*``: for revisit
    pings over covered ground, the horizontal DR error relative to the nearest (in GT) earlier ping, i.e. the
    correction a loop closure has to find.
    """
    from scipy.spatial import cKDTree

    rev = np.asarray(mission.is_revisit, dtype=bool)
    if not rev.any():
        return {"num_revisit_pings": 0}
    first = int(np.argmax(rev))
    earlier = np.zeros(len(rev), dtype=bool)
    earlier[:first] = True
    earlier &= ~rev
    pts, idx, track = georeferenced_cloud(mission, "gt")
    x0, _, y0, _ = mission.terrain.extent
    ci = np.floor((pts[:, 0] - x0) / cell_m).astype(np.int64)
    cj = np.floor((pts[:, 1] - y0) / cell_m).astype(np.int64)
    key = cj * 1_000_003 + ci
    covered = np.unique(key[earlier[idx]])
    rmask = rev[idx]
    frac_pts = float(np.isin(key[rmask], covered).mean()) if rmask.any() else 0.0
    # Nadir of each revisit ping: its base position projected on the seabed.
    rp = np.flatnonzero(rev)
    nk = (np.floor((track[rp, 1] - y0) / cell_m).astype(np.int64) * 1_000_003
          + np.floor((track[rp, 0] - x0) / cell_m).astype(np.int64))
    over = np.isin(nk, covered)
    step = np.linalg.norm(np.diff(track[rp], axis=0), axis=1)
    step = np.concatenate([step, [np.median(step) if step.size else 0.0]])
    out = {"num_revisit_pings": int(rev.sum()), "footprint_overlap_fraction": frac_pts,
           "nadir_overlap_fraction": float(over.mean()), "overlap_length_m": float(step[over].sum())}
    ep = np.flatnonzero(earlier)
    if ep.size and over.any():
        tree = cKDTree(track[ep])
        d, j = tree.query(track[rp[over]])
        T_dr = interpolate_poses(mission.dr, mission.ping_stamps_ns)
        gt = mission.gt_ping_poses
        a, b = rp[over], ep[j]
        rel_dr = T_dr[a, :3, 3] - T_dr[b, :3, 3]
        rel_gt = gt[a, :3, 3] - gt[b, :3, 3]
        off = np.linalg.norm((rel_dr - rel_gt)[:, :2], axis=1)
        out.update({"dr_offset_median_m": float(np.median(off)), "dr_offset_max_m": float(off.max()),
                    "dr_offset_min_m": float(off.min()),
                    "dr_offset_z_median_m": float(np.median(np.abs((rel_dr - rel_gt)[:, 2])))})
    return out


# ---------------------------------------------------------------------------------------------------------------
# Output


def odometry_cdr_batch(stamps_ns: np.ndarray, poses: np.ndarray, v_body: np.ndarray,
                       frame_id: str = ODOM_FRAME, child_frame_id: str = BASE_FRAME) -> np.ndarray:
    """CDR bytes (K, nbytes) of nav_msgs/Odometry for many poses at once (zero covariances).

    Equivalent to serialising :func:`bathy_lc_ros.io.messages.odometry` one by one (tested), ~50x faster: the
    layout is fixed once the frame names are, so a template is serialised with sentinel values to find the field
    offsets and the numbers are written in with numpy.
    """
    import struct

    from ..io import messages as M
    from ..io.typestore import typestore

    sent = [1.0e101 + i * 1.0e99 for i in range(13)]  # pos xyz, quat xyzw, v xyz, w xyz
    sec_s, nsec_s = 0x5A5A5A5A, 0x2C2C2C2C  # nanosec < 1e9
    T = np.eye(4)
    msg = M.odometry(sec_s * 1_000_000_000 + nsec_s, T, frame_id, child_frame_id, np.array(sent[7:10]))
    P = msg.pose.pose
    P.position.x, P.position.y, P.position.z = sent[0:3]
    P.orientation.x, P.orientation.y, P.orientation.z, P.orientation.w = sent[3:7]
    tw = msg.twist.twist
    tw.angular.x, tw.angular.y, tw.angular.z = sent[10:13]
    tpl = bytes(typestore().serialize_cdr(msg, "nav_msgs/msg/Odometry"))
    offs = [tpl.find(struct.pack("<d", v)) for v in sent]
    o_sec, o_nsec = tpl.find(struct.pack("<I", sec_s)), tpl.find(struct.pack("<I", nsec_s))
    if min(offs + [o_sec, o_nsec]) < 0 or tpl[:2] != b"\x00\x01":  # little-endian CDR expected
        raise RuntimeError("odometry template: cannot locate fields")
    K = len(stamps_ns)
    buf = np.tile(np.frombuffer(tpl, dtype=np.uint8), (K, 1))
    st = np.asarray(stamps_ns, dtype=np.int64)
    buf[:, o_sec:o_sec + 4] = (st // 1_000_000_000).astype("<u4").view(np.uint8).reshape(K, 4)
    buf[:, o_nsec:o_nsec + 4] = (st % 1_000_000_000).astype("<u4").view(np.uint8).reshape(K, 4)
    q = R_to_quat_batch(poses[:, :3, :3])
    vals = np.column_stack([poses[:, :3, 3], q, np.asarray(v_body, dtype=float), np.zeros((K, 3))])
    for c, off in enumerate(offs):
        buf[:, off:off + 8] = vals[:, c].astype("<f8").view(np.uint8).reshape(K, 8)
    return buf


SIDECAR_SUFFIXES = (".mission.json", ".mission.png")


def sidecar_paths(bag_path: str | Path) -> tuple[Path, Path]:
    """(``BAG.mission.json``, ``BAG.mission.png``) next to the bag directory."""
    p = Path(bag_path)
    return tuple(p.parent / f"{p.name}{s}" for s in SIDECAR_SUFFIXES)


def write_mission_bag(mission: Mission, path: str | Path, storage: str = "mcap", progress: bool = False,
                      overwrite: bool = False, figure: bool = True, staged=None) -> Path:
    """Write ``mission`` as a rosbag2 directory at ``path`` plus the JSON sidecar and PNG; returns ``path``.

    Staged (:func:`stage_mission_output`): written beside ``path`` and renamed into place when complete;
    ``overwrite`` replaces only a mission this tool wrote. ``staged``: a stage opened earlier (a command checks
    its output before simulating)."""
    path = Path(path)
    with staged or stage_mission_output(path, overwrite) as out:
        _write_mission_bag(mission, out.work_path, path, storage, progress, figure,
                           *(out.companion_work_path(s) for s in SIDECAR_SUFFIXES))
    return path


def stage_mission_output(path: str | Path, overwrite: bool = False, flag: str = "--output"):
    """The :class:`~bathy_lc_ros.io.outputs.StagedOutput` of a mission bag and its sidecars."""
    from ..io.outputs import StagedOutput

    return StagedOutput(path, "mission", overwrite=overwrite, companion_suffixes=SIDECAR_SUFFIXES,
                        command="simulate", flag=flag)


def _write_mission_bag(mission: Mission, work: Path, path: Path, storage: str, progress: bool, figure: bool,
                       js: Path, png: Path) -> None:
    from ..io import messages as M
    from ..io.bags import BagWriter

    t0 = time.perf_counter()
    gt, dr = mission.gt, mission.dr
    n_p, n_o = len(mission.pings), len(gt)
    # Global time order: tf_static, then odometry and pings merged by stamp.
    stamps = np.concatenate([gt.stamps_ns, mission.ping_stamps_ns])
    kinds = np.concatenate([np.zeros(n_o, dtype=np.int8), np.ones(n_p, dtype=np.int8)])
    index = np.concatenate([np.arange(n_o), np.arange(n_p)])
    order = np.lexsort((kinds, stamps))
    start = int(stamps.min()) if stamps.size else 0
    PC2, ODOM, TF = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
    gt_tw = mission.gt_twist if mission.gt_twist is not None else np.zeros((n_o, 3))
    dr_tw = mission.dr_twist if mission.dr_twist is not None else np.zeros((n_o, 3))
    with BagWriter(work, storage=storage) as w:
        for topic, typ in ((TF_STATIC_TOPIC, TF), (PING_TOPIC, PC2), (GT_TOPIC, ODOM), (DR_TOPIC, ODOM)):
            w.add_topic(topic, typ)
        w.write(TF_STATIC_TOPIC, start, M.tf_message(start, [(BASE_FRAME, SONAR_FRAME, mission.T_base_sonar)]), TF)
        gt_cdr = odometry_cdr_batch(gt.stamps_ns, gt.poses, gt_tw)
        dr_cdr = odometry_cdr_batch(dr.stamps_ns, dr.poses, dr_tw)
        with _progress(len(order), "writing bag", progress) as bar:
            for n, o in enumerate(order):
                i = int(index[o])
                if kinds[o] == 0:
                    st = int(gt.stamps_ns[i])
                    w.write_raw(GT_TOPIC, st, gt_cdr[i].tobytes(), ODOM)
                    w.write_raw(DR_TOPIC, st, dr_cdr[i].tobytes(), ODOM)
                else:
                    ping = mission.pings[i]
                    extra = None
                    if mission.intensities is not None:
                        extra = {"intensity": mission.intensities[i]}
                    w.write(PING_TOPIC, ping.stamp_ns, M.xyz_cloud(ping.stamp_ns, SONAR_FRAME, ping.points, extra), PC2)
                if n % 1000 == 999:
                    bar.update(1000)
            bar.update(len(order) % 1000)
    meta = dict(mission.metadata)
    meta["bag"] = {"path": str(path), "storage": storage,
                   "messages": {PING_TOPIC: n_p, GT_TOPIC: n_o, DR_TOPIC: n_o, TF_STATIC_TOPIC: 1},
                   "write_time_s": time.perf_counter() - t0}
    js.write_text(json.dumps(_jsonable(meta), indent=2))
    if figure:
        from .figures import plot_mission
        plot_mission(mission, png)


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return o


def load_sidecar(bag_path: str | Path) -> dict:
    js, _ = sidecar_paths(bag_path)
    return json.loads(js.read_text())


__all__ = ["Mission", "simulate_mission", "georeferenced_cloud", "write_mission_bag", "revisit_statistics",
           "survey_footprint", "surveyed_terrain_stats",
           "interpolate_poses", "odometry_cdr_batch", "sidecar_paths", "load_sidecar", "stage_mission_output"]

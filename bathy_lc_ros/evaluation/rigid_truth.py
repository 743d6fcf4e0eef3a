"""The best rigid relative pose two DR-distorted submaps can have: ground truth that a rigid registration can reach.

A submap's points are placed by DR within its window, so where DR drifts inside the window (a current, a course
bias, a DVL scale error) the cloud is a distorted copy of the seabed, and no rigid pose maps one submap onto the
other everywhere. The anchor truth ``gt.relative(target, source)`` (the true relative pose of the two centre
pings) then differs from the rigid fit of the two clouds by the lever arm of that distortion: a registration can
be exact and still metres off it. Here each point is carried to where it truly lies (the GT pose of its ping
instead of DR's), then into the target's cloud coordinates (the target's own distortion, inverted), and the
rigid pose that best maps the source cloud onto those is the *rigid truth* ``T_target_source``.

A point's ping is the one whose DR position (in the submap frame) lies nearest it horizontally: exact for a
straight track and a swath across it, an approximation in turns. Evaluation only (it needs the mission's DR and
GT trajectories); SIMULATION.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from .. import geometry as geo
from ..detection.registration import svd_align
from ..types import Submap, Trajectory
from .ground_truth import interpolate_poses


class RigidTruth(NamedTuple):
    T_target_source: np.ndarray  # (4, 4) best rigid fit of the truly placed source points in the target's cloud
    num_points: int  # source points used (those truly within ``max_distance_m`` of a target point)


class _Window(NamedTuple):
    xy_submap: np.ndarray  # (K, 2) DR positions of the window's pings, submap frame
    xy_world: np.ndarray  # (K, 2) their true positions
    C_world_submap: np.ndarray  # (K, 4, 4) per ping: submap-frame point -> its true world position


def _window(s: Submap, dr: Trajectory, gt: Trajectory) -> _Window:
    m = (dr.stamps_ns >= s.first_ping_stamp_ns) & (dr.stamps_ns <= s.last_ping_stamp_ns)
    if m.sum() < 2:
        raise ValueError(f"submap {s.id}: fewer than 2 DR poses within its pings' window "
                         f"[{s.first_ping_stamp_ns}, {s.last_ping_stamp_ns}] ns")
    T_odom_base = dr.poses[m]
    T_world_base = interpolate_poses(gt, dr.stamps_ns[m])
    C = T_world_base @ np.linalg.inv(T_odom_base) @ np.asarray(s.T_odom_submap, dtype=float)
    xy_submap = (geo.inv(np.asarray(s.T_odom_submap, dtype=float)) @ T_odom_base)[:, :2, 3]
    return _Window(xy_submap, T_world_base[:, :2, 3], C)


def _apply(C: np.ndarray, P: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", C[:, :3, :3], P) + C[:, :3, 3]


def true_points(s: Submap, dr: Trajectory, gt: Trajectory, window: _Window | None = None) -> np.ndarray:
    """(N, 3) world positions of ``s.points`` with each point's ping at its GT pose instead of DR's."""
    w = window or _window(s, dr, gt)
    P = np.asarray(s.points, dtype=float)
    k = cKDTree(w.xy_submap).query(P[:, :2])[1]
    return _apply(w.C_world_submap[k], P)


def rigid_truth(source: Submap, target: Submap, dr: Trajectory, gt: Trajectory,
                max_distance_m: float = 2.0) -> RigidTruth:
    """The rigid truth of a pair (module docstring). ``dr``: the DR odometry the submaps were built from
    (``T_odom_base``); ``gt``: the true trajectory (``T_world_base``, interpolated at DR's stamps; beyond its
    span a ValueError). ValueError when fewer than 3 source points
    truly lie within ``max_distance_m`` of the target's."""
    wt = _window(target, dr, gt)
    Ws = true_points(source, dr, gt)
    d, _ = cKDTree(true_points(target, dr, gt, wt)).query(Ws)
    inside = d <= max_distance_m
    if inside.sum() < 3:
        raise ValueError(f"submaps {source.id} and {target.id}: {int(inside.sum())} source points truly within "
                         f"{max_distance_m} m of the target's: no overlap to fit")
    k = cKDTree(wt.xy_world).query(Ws[inside, :2])[1]
    Xt = _apply(np.linalg.inv(wt.C_world_submap[k]), Ws[inside])  # where the target's DR put those places
    T = svd_align(np.asarray(source.points, dtype=float)[inside], Xt)
    return RigidTruth(T, int(inside.sum()))

"""Reading a mission bag per the input contract: DR odometry, sonar extrinsic, and pings (never /gt/odom)."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .. import geometry as geo
from ..config.topics import FramesConfig, TopicsConfig
from ..io import messages as M
from ..io.bags import BagError, BagReader
from ..io.pointcloud2 import PointCloud2Error, read_xyz
from ..types import Ping, Trajectory
from .health import InputHealth, format_span

log = logging.getLogger(__name__)
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"


@dataclass
class InputStats:
    pings: int = 0
    pings_bad: int = 0
    pings_without_dr: int = 0
    odom_bad: int = 0
    points: int = 0
    problems: list[str] = field(default_factory=list)  # first few bad-message descriptions
    suppressed: bool = False  # more problems than listed
    health: InputHealth = field(default_factory=InputHealth)  # DR and ping anomalies
    first_ping_ns: int | None = None
    last_ping_ns: int | None = None

    def note(self, text: str) -> None:
        """Keep and log the first 20 problems, then one line saying the rest are only counted."""
        if len(self.problems) < 20:
            self.problems.append(text)
            log.warning(text)
        elif not self.suppressed:
            self.suppressed = True
            log.warning("further bad messages are counted, not logged (see the summary)")


def extrinsic_from_config(frames: FramesConfig) -> np.ndarray:
    x, y, z, roll, pitch, yaw = frames.sonar_extrinsic
    return geo.make_T(geo.rpy_to_R(roll, pitch, yaw), [x, y, z])


def odometry_arrays(reader: BagReader, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every nav_msgs/Odometry pose of ``topic`` in bag order: stamps (M,) int64, (x, y, z, qx, qy, qz, qw)
    (M, 7) float64, and the messages' bag indices (M,)."""
    stamps, pq, index = [], [], []
    for m in reader.messages([topic]):
        p, q = m.msg.pose.pose.position, m.msg.pose.pose.orientation
        stamps.append(M.stamp_ns(m.msg.header.stamp))
        pq.append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
        index.append(m.index)
    return (np.asarray(stamps, dtype=np.int64), np.asarray(pq, dtype=float).reshape(-1, 7),
            np.asarray(index, dtype=np.int64))


def poses_from_arrays(stamps: np.ndarray, pq: np.ndarray,
                      health: InputHealth | None = None) -> tuple[np.ndarray, Trajectory]:
    """(valid (M,) bool, Trajectory of the valid poses sorted by stamp; duplicate stamps keep the first).

    Valid = finite position and a finite, non-zero quaternion (normalised here), as :func:`geometry.quat_to_R`.
    ``health``: counts backwards stamps, duplicates, gaps and jumps of the valid samples.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        ok = np.all(np.isfinite(pq[:, :3]), axis=1) & geo.valid_quats(pq[:, 3:])
    s, A = stamps[ok], pq[ok]
    if health is not None:
        health.check_dr_order(s, duplicates=False)
    order = np.argsort(s, kind="stable")
    s, A = s[order], A[order]
    if health is not None:
        keep = health.record_duplicates(s)
    else:
        keep = np.concatenate([[True], np.diff(s) > 0]) if len(s) else np.zeros(0, dtype=bool)
    s, A = s[keep], A[keep]
    if health is not None:
        health.check_dr_track(s, A[:, :3])
    T = np.tile(np.eye(4), (len(s), 1, 1))
    if len(s):
        T[:, :3, :3] = geo.quat_to_R(A[:, 3:])
        T[:, :3, 3] = A[:, :3]
    return ok, Trajectory(s, T)


def read_dr(reader: BagReader, topics: TopicsConfig, stats: InputStats) -> Trajectory:
    """All DR poses T_odom_base, sorted by header stamp; bad ones counted, described and skipped; anomalies
    (duplicate / backwards stamps, gaps, jumps) counted in ``stats.health``."""
    stamps, pq, index = odometry_arrays(reader, topics.dr_odom)
    ok, traj = poses_from_arrays(stamps, pq, stats.health)
    for i in np.flatnonzero(~ok):
        stats.odom_bad += 1
        stats.note(f"{topics.dr_odom}[{index[i]}]: bad odometry (non-finite position or zero/non-finite "
                   f"quaternion {pq[i, 3:].tolist()}); skipped")
    if not len(traj):
        raise BagError(f"bag {reader.path}: no usable DR odometry on {topics.dr_odom}")
    return traj


def read_extrinsic(reader: BagReader, topics: TopicsConfig, frames: FramesConfig,
                   sonar_frame: str) -> np.ndarray:
    """T_base_sonar from /tf_static (chained if needed) or the configured default; identity (unused) for
    georeferenced pings (``sonar_frame`` is the odom frame)."""
    if sonar_frame == frames.odom:
        return np.eye(4)
    if topics.tf_static in reader.topics:
        edges = {}
        for m in reader.messages([topics.tf_static]):
            for tf in m.msg.transforms:
                edges[tf.child_frame_id] = (tf.header.frame_id, M.T_from_transform_msg(tf.transform))
        T, frame, hops = np.eye(4), sonar_frame, 0
        while frame in edges and frame != frames.base and hops < 16:
            parent, T_parent_child = edges[frame]
            T, frame, hops = T_parent_child @ T, parent, hops + 1
        if frame == frames.base:
            return T
        log.info("no base_link -> %s chain on %s; using frames.sonar_extrinsic", sonar_frame, topics.tf_static)
    return extrinsic_from_config(frames)


def no_submap_reason(stats: InputStats, dr: Trajectory, topic: str, min_points: int,
                     densest: int | None = None) -> str:
    """Why a run produced no submap, for the error message: the ping and DR time spans when no ping had DR;
    ``densest``: the most raw points any submap centre had within its radius (a sparse sonar)."""
    if stats.pings and stats.pings_bad == stats.pings:
        return f"{topic}: none of the {stats.pings} pings could be decoded"
    with_dr = stats.pings - stats.pings_bad - stats.pings_without_dr
    spans = (f"pings {format_span(stats.first_ping_ns, stats.last_ping_ns)}, DR "
             f"{format_span(int(dr.stamps_ns[0]), int(dr.stamps_ns[-1]))}" if stats.first_ping_ns is not None
             and len(dr) else "")
    if with_dr <= 0:
        return (f"no ping lies inside the DR time span ({spans}): a clock offset between the sonar and the "
                f"navigation computer? Fix the stamps; this tool does not guess an offset")
    hint = (f"; the densest had {densest} points: a sparser sonar than that, lower submaps.min_points "
            f"(the network resamples a smaller submap to its input size)" if densest else "")
    return (f"the {with_dr} pings with DR never gave a submap (each needs submaps.min_points = {min_points} "
            f"points within its radius; {spans}){hint}")


def first_ping_frame(reader: BagReader, topics: TopicsConfig) -> str:
    for m in reader.messages([topics.pings]):
        return m.msg.header.frame_id
    raise BagError(f"bag {reader.path}: topic {topics.pings} has no messages (zero pings)")


def iter_pings(reader: BagReader, topics: TopicsConfig, stats: InputStats) -> Iterator[Ping]:
    """Decoded pings in bag order; undecodable ones are counted, described and skipped."""
    for m in reader.messages([topics.pings]):
        stats.pings += 1
        try:
            pts = read_xyz(m.msg, context=f"{topics.pings}[{m.index}]")
        except PointCloud2Error as exc:
            stats.pings_bad += 1
            stats.note(f"{exc}; ping skipped")
            continue
        stamp = M.stamp_ns(m.msg.header.stamp)
        stats.first_ping_ns = stamp if stats.first_ping_ns is None else min(stats.first_ping_ns, stamp)
        stats.last_ping_ns = stamp if stats.last_ping_ns is None else max(stats.last_ping_ns, stamp)
        pts = stats.health.check_ping(stamp, pts)
        stats.points += len(pts)
        yield Ping(stamp, pts, m.msg.header.frame_id)


def open_mission(path, topics: TopicsConfig) -> BagReader:
    reader = BagReader(path)
    reader.require({topics.pings: POINTCLOUD2, topics.dr_odom: ODOMETRY})
    if topics.tf_static in reader.topics:
        reader.require({topics.tf_static: TF_MESSAGE})
    return reader

"""Reading a mission bag per the input contract: DR odometry, sonar extrinsic, and pings (never /gt/odom)."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from . import geometry as geo
from .config.topics import FramesConfig, TopicsConfig
from .io import messages as M
from .io.bags import BagError, BagReader
from .io.pointcloud2 import PointCloud2Error, read_xyz
from .types import Ping, Trajectory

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


def read_dr(reader: BagReader, topics: TopicsConfig, stats: InputStats) -> Trajectory:
    """All DR poses T_odom_base, sorted by header stamp; bad ones counted and skipped."""
    stamps, poses = [], []
    for m in reader.messages([topics.dr_odom]):
        try:
            T = M.T_from_pose_msg(m.msg.pose.pose)
            if not geo.is_rigid(T, tol=1e-4):
                raise ValueError("non-finite pose")
        except ValueError as exc:
            stats.odom_bad += 1
            stats.note(f"{topics.dr_odom}[{m.index}]: bad odometry ({exc}); skipped")
            continue
        stamps.append(M.stamp_ns(m.msg.header.stamp))
        poses.append(T)
    if not stamps:
        raise BagError(f"bag {reader.path}: no usable DR odometry on {topics.dr_odom}")
    order = np.argsort(stamps, kind="stable")
    s = np.asarray(stamps, dtype=np.int64)[order]
    keep = np.concatenate([[True], np.diff(s) > 0])  # drop exact duplicate stamps (keep the first)
    return Trajectory(s[keep], np.asarray(poses)[order][keep])


def read_extrinsic(reader: BagReader, topics: TopicsConfig, frames: FramesConfig,
                   sonar_frame: str) -> np.ndarray:
    """T_base_sonar from /tf_static (chained if needed) or the configured default."""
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
        stats.points += len(pts)
        yield Ping(M.stamp_ns(m.msg.header.stamp), pts, m.msg.header.frame_id)


def open_mission(path, topics: TopicsConfig) -> BagReader:
    reader = BagReader(path)
    reader.require({topics.pings: POINTCLOUD2, topics.dr_odom: ODOMETRY})
    if topics.tf_static in reader.topics:
        reader.require({topics.tf_static: TF_MESSAGE})
    return reader

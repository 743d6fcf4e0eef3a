"""Input validation: decoded messages → core types, or :class:`BadMessage` (a reason key + detail).

A node counts each BadMessage under ``bad.<stream>.<reason>`` and reports it on /diagnostics.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..io import messages as M
from ..io.pointcloud2 import PointCloud2Error, read_xyz
from ..io.typestore import deserialize
from ..types import LoopClosure, Ping, Submap

# the message types the nodes decode
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
SUBMAP = "bathy_lc_msgs/msg/Submap"
LOOP_CLOSURE = "bathy_lc_msgs/msg/LoopClosure"
NS = 1_000_000_000  # nanoseconds per second
QUAT_NORM_TOL = 1e-3


class BadMessage(ValueError):
    """An input message that is dropped (or flagged); ``reason`` is the counter key."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason, self.detail = reason, detail


def decode(raw: bytes, msgtype: str):
    try:
        return deserialize(raw, msgtype)
    except Exception as exc:  # rosbags raises struct.error, IndexError, UnicodeDecodeError, ...
        raise BadMessage("decode", f"cannot deserialize {len(raw)} bytes as {msgtype}: "
                                   f"{type(exc).__name__}: {exc}") from None


def check_stamp(stamp: Any) -> int:
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0 or not 0 <= nsec < NS:
        raise BadMessage("bad_stamp", f"stamp sec={sec} nanosec={nsec} is not a valid time")
    return sec * NS + nsec


def check_quaternion(q: Any, what: str) -> None:
    v = np.array([q.x, q.y, q.z, q.w], dtype=float)
    n = float(np.linalg.norm(v))
    if not np.all(np.isfinite(v)) or n < 1e-9:
        raise BadMessage("bad_quaternion", f"{what}: zero or non-finite quaternion {v.tolist()}")
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise BadMessage("unnormalised_quaternion", f"{what}: quaternion norm {n:.6g} (must be 1 within "
                                                    f"{QUAT_NORM_TOL})")


def check_pose(pose: Any, what: str) -> np.ndarray:
    p = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=float)
    if not np.all(np.isfinite(p)):
        raise BadMessage("nan_pose", f"{what}: non-finite position {p.tolist()}")
    check_quaternion(pose.orientation, what)
    return M.T_from_pose_msg(pose)


def check_ping(msg: Any, max_points: int = 1_000_000) -> Ping:
    """A decoded PointCloud2 → Ping (NaN/Inf points removed). BadMessage for unusable pings.

    A ping left without a finite point raises ``BadMessage('empty')``; the caller may still use its stamp
    (``exc.ping``) for the DR track, as `bathy-lc process` does.
    """
    stamp = check_stamp(msg.header.stamp)
    frame = str(msg.header.frame_id)
    if not frame:
        raise BadMessage("wrong_frame", "empty header.frame_id")
    n = int(msg.height) * int(msg.width)
    if n > max_points:
        raise BadMessage("too_large", f"{msg.height}x{msg.width} points > ros.max_ping_points {max_points}")
    try:
        pts = read_xyz(msg, context="ping")
    except PointCloud2Error as exc:
        raise BadMessage("bad_cloud", str(exc)) from None
    ping = Ping(stamp, pts, frame)
    if len(pts) == 0:
        err = BadMessage("empty", f"ping at {stamp} ns has no finite point ({n} points in the message)")
        err.ping = ping
        raise err
    return ping


def check_odometry(msg: Any, odom_frame: str, base_frame: str) -> tuple[int, np.ndarray]:
    if msg.header.frame_id != odom_frame or msg.child_frame_id != base_frame:
        raise BadMessage("wrong_frame", f"odometry {msg.header.frame_id!r} -> {msg.child_frame_id!r}, expected "
                                        f"{odom_frame!r} -> {base_frame!r}")
    stamp = check_stamp(msg.header.stamp)
    return stamp, check_pose(msg.pose.pose, "odometry pose")


def check_submap(msg: Any, odom_frame: str) -> tuple[Submap, float | None]:
    """A decoded bathy_lc_msgs/Submap → (Submap, travelled_m from the message or None)."""
    if msg.header.frame_id != odom_frame:
        raise BadMessage("wrong_frame", f"submap {msg.id} in frame {msg.header.frame_id!r}, expected {odom_frame!r}")
    check_stamp(msg.header.stamp)
    check_pose(msg.pose, f"submap {msg.id} pose")
    try:
        sm = M.submap_from_msg(msg, context=f"submap {msg.id} cloud")
    except PointCloud2Error as exc:
        raise BadMessage("bad_cloud", str(exc)) from None
    if len(sm.points) < 10:
        raise BadMessage("too_few_points", f"submap {sm.id} has {len(sm.points)} finite points (< 10)")
    travelled = getattr(msg, "travelled_m", None)  # newer Submap definitions carry it
    if travelled is not None:
        travelled = float(travelled)
        if not np.isfinite(travelled):
            raise BadMessage("bad_travelled", f"submap {sm.id}: travelled_m {travelled}")
        sm.travelled_m = travelled
    return sm, travelled


def check_loop_closure(msg: Any, odom_frame: str) -> LoopClosure:
    if msg.header.frame_id != odom_frame:
        raise BadMessage("wrong_frame", f"closure {msg.source_id}->{msg.target_id} in frame "
                                        f"{msg.header.frame_id!r}, expected {odom_frame!r}")
    check_stamp(msg.source_stamp)
    check_stamp(msg.target_stamp)
    check_pose(msg.relative_pose.pose, f"closure {msg.source_id}->{msg.target_id} relative pose")
    cov = np.asarray(msg.relative_pose.covariance, dtype=float)
    if not np.all(np.isfinite(cov)):
        raise BadMessage("bad_covariance", f"closure {msg.source_id}->{msg.target_id}: non-finite covariance")
    try:
        lc = M.loop_closure_from_msg(msg)
    except ValueError as e:  # the distortion arrays' lengths
        raise BadMessage("bad_distortion", str(e)) from None
    if lc.distortion is not None and not (np.all(np.isfinite(lc.distortion))
                                          and np.all(np.isfinite(lc.distortion_covariance))):
        raise BadMessage("bad_distortion", f"closure {msg.source_id}->{msg.target_id}: non-finite distortion")
    return lc

"""Build and read ROS messages (rosbags typestore objects) from/to core types.

The same objects serve bags and live topics: nodes exchange CDR bytes with rclpy (raw pub/sub),
so this module is the one conversion layer, tested without ROS.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .. import geometry as geo
from ..types import LoopClosure, Submap, SubmapFeatures, Trajectory
from .pointcloud2 import FLOAT32, FieldSpec, PackedCloud, PointCloud2Error, pack_xyz, read_xyz
from .typestore import LOOP_CLOSURE, SUBMAP, SUBMAP_FEATURES, typestore


def _t(name: str):
    return typestore().types[name]


def time_msg(stamp_ns: int):
    stamp_ns = int(stamp_ns)
    return _t("builtin_interfaces/msg/Time")(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def stamp_ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(stamp: int, frame_id: str):
    return _t("std_msgs/msg/Header")(stamp=time_msg(stamp), frame_id=frame_id)


def pose_msg(T: np.ndarray):
    p, q = geo.pose_from_T(T)
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def T_from_pose_msg(pose: Any) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return geo.T_from_pose([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])


def transform_msg(T: np.ndarray):
    p, q = geo.pose_from_T(T)
    return _t("geometry_msgs/msg/Transform")(
        translation=_t("geometry_msgs/msg/Vector3")(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        rotation=_t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def T_from_transform_msg(tr: Any) -> np.ndarray:
    p, q = tr.translation, tr.rotation
    return geo.T_from_pose([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])


def pointcloud2(stamp: int, frame_id: str, packed: PackedCloud):
    fields = [_t("sensor_msgs/msg/PointField")(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
              for f in packed.fields]
    return _t("sensor_msgs/msg/PointCloud2")(
        header=header(stamp, frame_id), height=1, width=packed.width, fields=fields, is_bigendian=False,
        point_step=packed.point_step, row_step=packed.point_step * packed.width, data=packed.data, is_dense=True)


def xyz_cloud(stamp: int, frame_id: str, points: np.ndarray, extra: dict | None = None):
    return pointcloud2(stamp, frame_id, pack_xyz(points, extra))


def odometry(stamp: int, T_odom_base: np.ndarray, frame_id: str = "odom", child_frame_id: str = "base_link",
             v_body: np.ndarray | None = None):
    cov = np.zeros(36)
    twist = _t("geometry_msgs/msg/Twist")(
        linear=_t("geometry_msgs/msg/Vector3")(*(np.zeros(3) if v_body is None else np.asarray(v_body, float))),
        angular=_t("geometry_msgs/msg/Vector3")(0.0, 0.0, 0.0))
    return _t("nav_msgs/msg/Odometry")(
        header=header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=pose_msg(T_odom_base), covariance=cov),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=cov.copy()))


def tf_message(stamp: int, transforms: list[tuple[str, str, np.ndarray]]):
    """transforms: (parent_frame, child_frame, T_parent_child)."""
    tfs = [_t("geometry_msgs/msg/TransformStamped")(header=header(stamp, parent), child_frame_id=child,
                                                    transform=transform_msg(T)) for parent, child, T in transforms]
    return _t("tf2_msgs/msg/TFMessage")(transforms=tfs)


def submap_msg(sm: Submap, frame_id: str = "odom"):
    return _t(SUBMAP)(header=header(sm.stamp_ns, frame_id), id=int(sm.id), pose=pose_msg(sm.T_odom_submap),
                      first_ping_stamp=time_msg(sm.first_ping_stamp_ns), last_ping_stamp=time_msg(sm.last_ping_stamp_ns),
                      cloud=xyz_cloud(sm.stamp_ns, f"submap_{sm.id}", sm.points), travelled_m=float(sm.travelled_m))


def submap_from_msg(msg: Any, context: str = "Submap") -> Submap:
    pts = read_xyz(msg.cloud, context=context).astype(np.float32)
    return Submap(id=int(msg.id), stamp_ns=stamp_ns(msg.header.stamp), T_odom_submap=T_from_pose_msg(msg.pose),
                  first_ping_stamp_ns=stamp_ns(msg.first_ping_stamp), last_ping_stamp_ns=stamp_ns(msg.last_ping_stamp),
                  points=pts, travelled_m=float(getattr(msg, "travelled_m", 0.0)))


def loop_closure_msg(lc: LoopClosure, frame_id: str = "odom"):
    cov = np.asarray(lc.covariance, dtype=float).reshape(36)
    return _t(LOOP_CLOSURE)(
        header=header(lc.source_stamp_ns, frame_id), source_id=int(lc.source_id), target_id=int(lc.target_id),
        source_stamp=time_msg(lc.source_stamp_ns), target_stamp=time_msg(lc.target_stamp_ns),
        relative_pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=pose_msg(lc.T_target_source), covariance=cov),
        num_matches=int(lc.num_matches), consistency_rms_before=float(lc.consistency_rms_before),
        consistency_rms_after=float(lc.consistency_rms_after), target_map=str(lc.target_map),
        **_distortion_fields(lc))


def _distortion_fields(lc: LoopClosure) -> dict:
    """The closure's DR-distortion measurement as the message's two arrays (both empty without one)."""
    if lc.distortion is None or lc.distortion_covariance is None:
        return {"distortion": np.zeros(0), "distortion_covariance": np.zeros(0)}
    return {"distortion": np.asarray(lc.distortion, dtype=float).reshape(2),
            "distortion_covariance": np.asarray(lc.distortion_covariance, dtype=float).reshape(4)}


def distortion_from_msg(msg: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(distortion (2,), covariance (2, 2)) of a LoopClosure message, (None, None) when it carries none (both
    arrays empty, or a message of bathy_lc_msgs before 0.3.0); ValueError naming the problem for other lengths."""
    d = np.asarray(getattr(msg, "distortion", ()), dtype=float).reshape(-1)
    C = np.asarray(getattr(msg, "distortion_covariance", ()), dtype=float).reshape(-1)
    if len(d) == 0 and len(C) == 0:
        return None, None
    if len(d) != 2 or len(C) != 4:
        raise ValueError(f"closure {msg.source_id}->{msg.target_id}: distortion needs 2 values and "
                         f"distortion_covariance 4 (or both none), got {len(d)} and {len(C)}")
    return d, C.reshape(2, 2)


def loop_closure_from_msg(msg: Any) -> LoopClosure:
    return LoopClosure(
        source_id=int(msg.source_id), target_id=int(msg.target_id), source_stamp_ns=stamp_ns(msg.source_stamp),
        target_stamp_ns=stamp_ns(msg.target_stamp), T_target_source=T_from_pose_msg(msg.relative_pose.pose),
        covariance=np.asarray(msg.relative_pose.covariance, dtype=float).reshape(6, 6),
        num_matches=int(msg.num_matches), consistency_rms_before=float(msg.consistency_rms_before),
        consistency_rms_after=float(msg.consistency_rms_after),
        target_map=str(getattr(msg, "target_map", "")),  # absent in bags written before bathy_lc_msgs 0.2.0
        **dict(zip(("distortion", "distortion_covariance"), distortion_from_msg(msg))))


def submap_features_msg(submap_id: int, stamp: int, f: SubmapFeatures, weights_sha256: str, frame_id: str = "odom"):
    """Keypoints (K, 3), weights (K,), descriptors (K, W) as one float32 cloud: x y z weight descriptor[W]."""
    K, W = f.descriptors.shape
    rows = np.hstack([np.asarray(f.keypoints, np.float32).reshape(K, 3), np.asarray(f.weights, np.float32).reshape(K, 1),
                      np.asarray(f.descriptors, np.float32)]).astype("<f4")
    fields = [FieldSpec(n, 4 * i, FLOAT32, 1) for i, n in enumerate(("x", "y", "z", "weight"))]
    fields.append(FieldSpec("descriptor", 16, FLOAT32, W))
    packed = PackedCloud(fields, 4 * (4 + W), K, rows.view(np.uint8).reshape(-1).copy())
    return _t(SUBMAP_FEATURES)(header=header(stamp, frame_id), submap_id=int(submap_id),
                               weights_sha256=str(weights_sha256),
                               keypoints=pointcloud2(stamp, f"submap_{submap_id}", packed))


def submap_features_from_msg(msg: Any, context: str = "SubmapFeatures") -> tuple[int, str, SubmapFeatures]:
    """→ (submap_id, weights_sha256, features); PointCloud2Error naming the problem for a layout other than ours."""
    c = msg.keypoints
    by_name = {f.name: f for f in c.fields}
    d = by_name.get("descriptor")
    want = [("x", 0), ("y", 4), ("z", 8), ("weight", 12)]
    if (d is None or any(n not in by_name or by_name[n].offset != o or by_name[n].datatype != FLOAT32 for n, o in want)
            or d.offset != 16 or d.datatype != FLOAT32 or c.point_step != 4 * (4 + d.count) or c.is_bigendian):
        raise PointCloud2Error(f"{context}: expected float32 fields x y z weight descriptor[W], got "
                               f"{[(f.name, f.offset, f.datatype, f.count) for f in c.fields]}")
    n = int(c.width) * int(c.height)
    data = np.asarray(c.data, dtype=np.uint8)
    if data.size != n * c.point_step:
        raise PointCloud2Error(f"{context}: {data.size} data bytes for {n} points of {c.point_step} bytes")
    rows = data.view("<f4").reshape(n, 4 + d.count).astype(np.float32)
    f = SubmapFeatures(rows[:, :3].copy(), rows[:, 3].copy(), rows[:, 4:].copy())
    return int(msg.submap_id), str(msg.weights_sha256), f


def path_msg(stamp: int, traj: Trajectory, frame_id: str = "map"):
    poses = [_t("geometry_msgs/msg/PoseStamped")(header=header(int(s), frame_id), pose=pose_msg(T))
             for s, T in zip(traj.stamps_ns, traj.poses)]
    return _t("nav_msgs/msg/Path")(header=header(stamp, frame_id), poses=poses)


def trajectory_from_path(msg: Any) -> Trajectory:
    stamps = np.array([stamp_ns(p.header.stamp) for p in msg.poses], dtype=np.int64)
    poses = np.array([T_from_pose_msg(p.pose) for p in msg.poses]).reshape(-1, 4, 4)
    return Trajectory(stamps, poses)


def pose_array_msg(stamp: int, poses: list[np.ndarray], frame_id: str = "map"):
    return _t("geometry_msgs/msg/PoseArray")(header=header(stamp, frame_id), poses=[pose_msg(T) for T in poses])


def clock_msg(stamp: int):
    return _t("rosgraph_msgs/msg/Clock")(clock=time_msg(stamp))

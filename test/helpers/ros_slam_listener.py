"""Stand-in for a SLAM stack: subscribes with the rosidl-generated types (not our typestore) and prints every
received Submap, LoopClosure, Path, PoseArray, TFMessage, DiagnosticArray, MarkerArray (/loop_closures/markers) and
PointCloud2 (/slam/map_cloud) as one JSON line on stdout.

Usage: python ros_slam_listener.py TIMEOUT_S   (stops on SIGINT/SIGTERM or after TIMEOUT_S)
"""
import hashlib
import json
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def qos(depth, latched):
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def emit(d):
    sys.stdout.write(json.dumps(d) + "\n")
    sys.stdout.flush()


def pose(p):
    return [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
            p.orientation.w]


def stamp(t):
    return t.sec * 10**9 + t.nanosec


def main():
    from bathy_lc_msgs.msg import LoopClosure, Submap
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Path

    timeout = float(sys.argv[1]) if len(sys.argv) > 1 else 120.0
    rclpy.init()
    node = rclpy.create_node("slam_stack_stand_in")
    node.create_subscription(Submap, "/submaps", lambda m: emit({
        "topic": "submaps", "id": m.id, "stamp": stamp(m.header.stamp), "frame": m.header.frame_id,
        "pose": pose(m.pose), "first": stamp(m.first_ping_stamp), "last": stamp(m.last_ping_stamp),
        "n": m.cloud.width * m.cloud.height, "sha": hashlib.sha1(bytes(m.cloud.data)).hexdigest()}), qos(100, True))
    node.create_subscription(LoopClosure, "/loop_closures", lambda m: emit({
        "topic": "loop_closures", "source_id": m.source_id, "target_id": m.target_id,
        "source_stamp": stamp(m.source_stamp), "target_stamp": stamp(m.target_stamp),
        "pose": pose(m.relative_pose.pose), "cov": list(m.relative_pose.covariance), "num_matches": m.num_matches,
        "rms": [m.consistency_rms_before, m.consistency_rms_after], "frame": m.header.frame_id,
        "target_map": m.target_map}), qos(100, True))
    node.create_subscription(Path, "/slam/path", lambda m: emit({
        "topic": "path", "frame": m.header.frame_id, "n": len(m.poses),
        "stamps": [stamp(p.header.stamp) for p in m.poses], "frames": sorted({p.header.frame_id for p in m.poses})}),
        qos(1, True))
    node.create_subscription(PoseArray, "/slam/submap_poses", lambda m: emit({
        "topic": "submap_poses", "frame": m.header.frame_id, "n": len(m.poses),
        "xyz": [[p.position.x, p.position.y, p.position.z] for p in m.poses]}), qos(1, True))
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    node.create_subscription(MarkerArray, "/loop_closures/markers", lambda m: emit({
        "topic": "markers", "frame": sorted({x.header.frame_id for x in m.markers if x.action == 0}),
        "lines": [{"text": x.text, "points": [[p.x, p.y, p.z] for p in x.points], "rgb": [x.color.r, x.color.g,
                                                                                         x.color.b]}
                  for x in m.markers if x.ns == "loop_closures" and x.action == 0]}), qos(1, True))
    node.create_subscription(PointCloud2, "/slam/map_cloud", lambda m: emit({
        "topic": "map_cloud", "frame": m.header.frame_id, "n": m.width * m.height,
        "fields": [f.name for f in m.fields]}), qos(1, True))
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: [emit({
        "topic": "diagnostics", "name": s.name, "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes)
        else int(s.level), "message": s.message, "values": {kv.key: kv.value for kv in s.values}})
        for s in m.status], qos(50, False))
    try:
        from tf2_msgs.msg import TFMessage

        node.create_subscription(TFMessage, "/tf", lambda m: [emit({
            "topic": "tf", "parent": t.header.frame_id, "child": t.child_frame_id, "stamp": stamp(t.header.stamp)})
            for t in m.transforms], qos(100, False))
    except ImportError:
        pass
    emit({"topic": "ready"})
    deadline = time.monotonic() + timeout
    try:
        while rclpy.ok() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

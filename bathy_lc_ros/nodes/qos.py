"""QoS profiles of the nodes' topics (rclpy is imported only when a profile is made)."""
from __future__ import annotations


def _qos(depth: int, latched: bool = False):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def qos_sensor(depth: int = 1000):
    """Pings and odometry: RELIABLE, KEEP_LAST 1000, VOLATILE (a replay must lose nothing)."""
    return _qos(depth)


def qos_submaps(depth: int = 100):
    """/submaps and /loop_closures: RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL (a late detector/back-end or SLAM
    stack still gets the last 100)."""
    return _qos(depth, latched=True)


def qos_latched():
    """/slam/path and /slam/submap_poses: RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL (the latest estimate)."""
    return _qos(1, latched=True)


def qos_tf_static():
    """/tf_static: RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL (as tf2's static broadcaster)."""
    return _qos(100, latched=True)


def qos_tf():
    """/tf: RELIABLE, KEEP_LAST 100, VOLATILE (as tf2's broadcaster)."""
    return _qos(100)


def qos_diagnostics():
    return _qos(10)

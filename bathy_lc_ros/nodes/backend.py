"""``backend`` node: submaps + loop closures → gtsam iSAM2 pose graph → corrected trajectory and map → odom.

Subscribes:
  - ``/submaps`` bathy_lc_msgs/Submap and ``/loop_closures`` bathy_lc_msgs/LoopClosure — RELIABLE,
    KEEP_LAST 100, TRANSIENT_LOCAL (a late start still gets the last 100 of each).
  - ``/dr/odom`` nav_msgs/Odometry — RELIABLE, KEEP_LAST 1000, VOLATILE: the DR trajectory that /slam/path
    corrects (decimated to ``ros.path_stride_s``), and the travelled distance between submaps.
Publishes (at most every ``ros.path_period_s``, and after the last update):
  - ``/slam/path`` nav_msgs/Path — the corrected base_link trajectory in ``map``: the DR poses through the
    interpolated map → odom correction plus every submap centre's optimised pose. RELIABLE, KEEP_LAST 1,
    TRANSIENT_LOCAL (latched: a late subscriber gets the latest estimate).
  - ``/slam/submap_poses`` geometry_msgs/PoseArray — the optimised submap poses in ``map``, ordered by id;
    RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL.
  - ``/tf`` tf2_msgs/TFMessage ``map`` → ``odom`` (correction at the newest submap), stamped with the newest DR
    stamp — RELIABLE, KEEP_LAST 100, VOLATILE (as tf2 broadcasters); only where tf2_msgs is installed.
  - ``/diagnostics``.

Closures arriving before their submaps wait (at most ``ros.closure_wait``). The graph is the same
:class:`~bathy_lc_ros.backend.PoseGraph` as `bathy-lc process`.
"""
from __future__ import annotations

import threading
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node

from ..io import messages as M
from ..io.typestore import serialize
from .backend_core import BackendCore
from .diagnostics import Counters, DiagnosticsPublisher
from .params import declare_parameters
from .qos import qos_latched, qos_sensor, qos_submaps, qos_tf
from .runtime import Worker, spin_node
from .submap_builder import tf_message_type
from .validation import LOOP_CLOSURE, ODOMETRY, SUBMAP, TF_MESSAGE, BadMessage, decode

PATH = "nav_msgs/msg/Path"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"


class BackendNode(Node):
    def __init__(self, name: str = "backend", **kwargs):
        super().__init__(name, **kwargs)
        from bathy_lc_msgs.msg import LoopClosure as LoopClosureMsg
        from bathy_lc_msgs.msg import Submap as SubmapMsg
        from geometry_msgs.msg import PoseArray
        from nav_msgs.msg import Odometry, Path

        params = declare_parameters(self)
        self.cfg, self.ros = params.pipeline, params.ros
        t = self.cfg.topics
        self.counters = Counters(log=self.get_logger().warning, throttle_s=self.ros.log_throttle_s)
        self.core = BackendCore(self.cfg, self.ros, self.counters)
        self._lock = threading.Lock()
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(SubmapMsg, t.submaps, self._on_submap, qos_submaps(), callback_group=group,
                                 raw=True)
        self.create_subscription(LoopClosureMsg, t.loop_closures, self._on_closure, qos_submaps(),
                                 callback_group=group, raw=True)
        self.create_subscription(Odometry, t.dr_odom, self._on_odom,
                                 qos_sensor(self.ros.sensor_qos_depth), callback_group=group, raw=True)
        self.path_pub = self.create_publisher(Path, t.path, qos_latched())
        self.poses_pub = self.create_publisher(PoseArray, t.submap_poses, qos_latched())
        TFMessage = tf_message_type()
        self.tf_pub = self.create_publisher(TFMessage, "/tf", qos_tf()) if TFMessage is not None else None
        if self.tf_pub is None:
            self.get_logger().warning("tf2_msgs is not installed: map -> odom is not published on /tf")
        self._published_version = 0
        self._last_publish = 0.0
        self._last_tf_stamp = -1
        self._last_tf_wall = 0.0
        self.counters.gauge("queue.submaps", lambda: self.core.queued)
        self.counters.gauge("queue.loop_closures_waiting", lambda: len(self.core.pending))
        self.counters.gauge("graph.submaps", lambda: len(self.core.order))
        self.counters.gauge("graph.loop_closures", lambda: len(self.core.closures))
        self.diagnostics = DiagnosticsPublisher(self, self.counters, t.diagnostics, self.ros.diagnostics_period_s,
                                                callback_group=MutuallyExclusiveCallbackGroup())
        self.worker = Worker("backend_worker", self._work, self._on_worker_error, idle_s=0.2).start()
        self.get_logger().info(f"backend: {t.submaps} + {t.loop_closures} -> {t.path}, {t.submap_poses}")

    def _intake(self, raw: bytes, stream: str, msgtype: str, add) -> None:
        self.counters.inc(f"received.{stream}")
        try:
            msg = decode(raw, msgtype)
            with self._lock:
                add(msg)
            if stream == "odom":
                self.counters.inc("processed.odom")
        except BadMessage as exc:
            self.counters.bad(stream, exc.reason, exc.detail)
        self.worker.kick()

    def _on_submap(self, raw: bytes) -> None:
        self._intake(raw, "submaps", SUBMAP, self.core.add_submap)

    def _on_closure(self, raw: bytes) -> None:
        self._intake(raw, "loop_closures", LOOP_CLOSURE, self.core.add_loop_closure)

    def _on_odom(self, raw: bytes) -> None:
        self._intake(raw, "odom", ODOMETRY, self.core.add_odometry)

    def _work(self) -> None:
        with self._lock:
            self.core.step()
            due = (bool(self.core.order) and self.core.version != self._published_version
                   and time.monotonic() - self._last_publish >= self.ros.path_period_s)
            if due:
                self._published_version = self.core.version
                out = self._outputs()
            stamp, T_map_odom = self.core.latest_stamp(), self.core.graph.T_map_odom()
        if due:
            self._last_publish = time.monotonic()
            path_raw, poses_raw, n_path = out
            self.path_pub.publish(path_raw)
            self.poses_pub.publish(poses_raw)
            self.counters.inc("published.path")
            self.counters.set_info("path.poses", str(n_path))
        if self.tf_pub is not None and self.core.order and stamp != self._last_tf_stamp and \
                (due or time.monotonic() - self._last_tf_wall >= self.ros.path_period_s):
            self._last_tf_stamp, self._last_tf_wall = stamp, time.monotonic()
            f = self.cfg.frames
            self.tf_pub.publish(serialize(M.tf_message(stamp, [(f.map, f.odom, T_map_odom)]), TF_MESSAGE))
            self.counters.inc("published.tf")

    def _outputs(self) -> tuple[bytes, bytes, int]:
        f = self.cfg.frames
        path = self.core.path()
        stamp = self.core.latest_stamp()
        ids, poses = self.core.submap_poses()
        return (serialize(M.path_msg(stamp, path, f.map), PATH),
                serialize(M.pose_array_msg(stamp, poses, f.map), POSE_ARRAY), len(path))

    def _on_worker_error(self, exc: BaseException) -> None:
        self.counters.inc("errors")
        self.get_logger().error(f"back-end update failed: {type(exc).__name__}: {exc}")

    def destroy_node(self) -> None:
        self.worker.stop()
        super().destroy_node()


def main(args=None) -> int:
    return spin_node(BackendNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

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
  - ``/loop_closures/markers`` visualization_msgs/MarkerArray — one line per closure offered to the graph between
    the two submap centres in ``map``, coloured by verdict (kept / held out / rejected, the reason in the text);
    with the path. RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL.
  - ``/slam/map_cloud`` sensor_msgs/PointCloud2 — the corrected mosaic of all submaps (voxel-downsampled,
    bounded: ``viz.*``), rebuilt when the poses changed, at most every ``viz.cloud_period_s``. RELIABLE,
    KEEP_LAST 1, TRANSIENT_LOCAL.
  - ``/tf`` tf2_msgs/TFMessage ``map`` → ``odom`` (correction at the newest submap), stamped with the newest DR
    stamp — RELIABLE, KEEP_LAST 100, VOLATILE (as tf2 broadcasters); only where tf2_msgs is installed.
  - ``/diagnostics``.

Callbacks only decode and queue; the worker thread runs the graph (no lock shared with the callbacks during an
iSAM2 update). On SIGINT/SIGTERM the node takes in what is still arriving and publishes its final estimate.
Closures arriving before their submaps wait (at most ``ros.closure_wait``). The graph is the same
:class:`~bathy_lc_ros.backend.PoseGraph` as `bathy-lc process`.
"""
from __future__ import annotations

import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node

from ..io import messages as M
from ..io.typestore import serialize
from ..products.viewer import map_cloud_msg
from .backend_core import BackendCore
from .diagnostics import Counters, DiagnosticsPublisher
from .params import declare_parameters
from .qos import qos_latched, qos_sensor, qos_submaps, qos_tf
from .runtime import UPSTREAM_QUIET_S, Worker, spin_node
from .submap_builder import tf_message_type
from .validation import LOOP_CLOSURE, ODOMETRY, SUBMAP, TF_MESSAGE, BadMessage, decode

PATH = "nav_msgs/msg/Path"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


class BackendNode(Node):
    def __init__(self, name: str = "backend", **kwargs):
        super().__init__(name, **kwargs)
        from bathy_lc_msgs.msg import LoopClosure as LoopClosureMsg
        from bathy_lc_msgs.msg import Submap as SubmapMsg
        from geometry_msgs.msg import PoseArray
        from nav_msgs.msg import Odometry, Path
        from sensor_msgs.msg import PointCloud2
        from visualization_msgs.msg import MarkerArray

        params = declare_parameters(self)
        self.cfg, self.ros = params.pipeline, params.ros
        t = self.cfg.topics
        self.counters = Counters(log=self.get_logger().warning, throttle_s=self.ros.log_throttle_s)
        self.core = BackendCore(self.cfg, self.ros, self.counters)
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(SubmapMsg, t.submaps, self._on_submap, qos_submaps(), callback_group=group,
                                 raw=True)
        self.create_subscription(LoopClosureMsg, t.loop_closures, self._on_closure, qos_submaps(),
                                 callback_group=group, raw=True)
        self.create_subscription(Odometry, t.dr_odom, self._on_odom,
                                 qos_sensor(self.ros.sensor_qos_depth), callback_group=group, raw=True)
        self.path_pub = self.create_publisher(Path, t.path, qos_latched())
        self.poses_pub = self.create_publisher(PoseArray, t.submap_poses, qos_latched())
        self.markers_pub = self.create_publisher(MarkerArray, t.closure_markers, qos_latched())
        self.cloud_pub = self.create_publisher(PointCloud2, t.map_cloud, qos_latched())
        TFMessage = tf_message_type()
        self.tf_pub = self.create_publisher(TFMessage, "/tf", qos_tf()) if TFMessage is not None else None
        if self.tf_pub is None:
            self.get_logger().warning("tf2_msgs is not installed: map -> odom is not published on /tf")
        self._published_version = 0
        self._cloud_version = 0
        self._last_publish = 0.0
        self._last_cloud = 0.0
        self._last_tf_stamp = -1
        self._last_tf_wall = 0.0
        self.counters.gauge("queue.submaps", lambda: self.core.queued)
        self.counters.gauge("queue.inbox", lambda: self.core.inbox)
        self.counters.gauge("queue.loop_closures_waiting", lambda: len(self.core.pending))
        self.counters.gauge("graph.submaps", lambda: len(self.core.order))
        self.counters.gauge("graph.loop_closures", lambda: len(self.core.closures))
        self.diagnostics = DiagnosticsPublisher(self, self.counters, t.diagnostics, self.ros.diagnostics_period_s,
                                                callback_group=MutuallyExclusiveCallbackGroup())
        self.worker = Worker("backend_worker", self._work, self._on_worker_error, idle_s=0.2).start()
        self.get_logger().info(f"backend: {t.submaps} + {t.loop_closures} -> {t.path}, {t.submap_poses}, "
                               f"{t.closure_markers}, {t.map_cloud}")

    # ---- callbacks: decode and hand to the worker's inbox (never wait for the graph)
    def _intake(self, raw: bytes, stream: str, msgtype: str) -> None:
        self.counters.inc(f"received.{stream}")
        try:
            self.core.submit(stream, decode(raw, msgtype))
        except BadMessage as exc:
            self.counters.bad(stream, exc.reason, exc.detail)
        self.worker.kick()

    def _on_submap(self, raw: bytes) -> None:
        self._intake(raw, "submaps", SUBMAP)

    def _on_closure(self, raw: bytes) -> None:
        self._intake(raw, "loop_closures", LOOP_CLOSURE)

    def _on_odom(self, raw: bytes) -> None:
        self._intake(raw, "odom", ODOMETRY)

    # ---- worker: the graph, and the outputs (only this thread touches the core past the inbox)
    def _work(self) -> None:
        self.core.step()
        self._publish()

    def _publish(self, force: bool = False) -> None:
        """Path, poses and markers when the estimate changed (at most every ``ros.path_period_s``), the map cloud at
        most every ``viz.cloud_period_s``, map -> odom on /tf; ``force``: all of them now (shutdown)."""
        core = self.core
        if not core.order:
            return
        now = time.monotonic()
        stamp = core.latest_stamp()
        due = core.version != self._published_version and (
            force or now - self._last_publish >= self.ros.path_period_s)
        if due:
            self._published_version, self._last_publish = core.version, now
            f = self.cfg.frames
            path = core.path()
            ids, poses = core.submap_poses()
            self.path_pub.publish(serialize(M.path_msg(stamp, path, f.map), PATH))
            self.poses_pub.publish(serialize(M.pose_array_msg(stamp, poses, f.map), POSE_ARRAY))
            self.markers_pub.publish(serialize(core.closure_markers(stamp), MARKER_ARRAY))
            self.counters.inc("published.path")
            self.counters.inc("published.markers")
            self.counters.set_info("path.poses", str(len(path)))
        if core.version != self._cloud_version and (force or now - self._last_cloud >= self.cfg.viz.cloud_period_s):
            self._cloud_version, self._last_cloud = core.version, now
            pts = core.map_cloud()
            self.cloud_pub.publish(serialize(map_cloud_msg(pts, stamp, self.cfg.frames.map), POINTCLOUD2))
            self.counters.inc("published.map_cloud")
            self.counters.set_info("map_cloud.points", str(len(pts)))
        if self.tf_pub is not None and stamp != self._last_tf_stamp and \
                (due or force or now - self._last_tf_wall >= self.ros.path_period_s):
            self._last_tf_stamp, self._last_tf_wall = stamp, now
            f = self.cfg.frames
            self.tf_pub.publish(serialize(M.tf_message(stamp, [(f.map, f.odom, core.graph.T_map_odom())]),
                                          TF_MESSAGE))
            self.counters.inc("published.tf")

    def _on_worker_error(self, exc: BaseException) -> None:
        self.counters.inc("errors")
        self.get_logger().error(f"back-end update failed: {type(exc).__name__}: {exc}")

    def finish(self, fin) -> None:
        """SIGINT/SIGTERM: take in the submaps and closures still arriving (the detector finishes its queue now),
        add them (no waiting for missing ids or DR), publish the final estimate (path, poses, map -> odom,
        markers, map cloud) whatever ``ros.path_period_s`` says, and wait for the acknowledgements."""
        activity = lambda: tuple(self.counters.get(f"received.{s}") for s in ("submaps", "loop_closures"))  # noqa
        fin.spin_until(lambda: self.core.inbox == 0 and not self.worker.busy, activity, quiet_s=UPSTREAM_QUIET_S)
        self.worker.stop(timeout=max(fin.left, 2.0))
        self.core.step(force=True)
        self._published_version = -1  # the last estimate goes out even if it was published already
        self._cloud_version = -1
        self._publish(force=True)
        acked = fin.wait_acked([self.path_pub, self.poses_pub, self.markers_pub, self.cloud_pub])
        self.get_logger().info(f"stopping: final estimate published ({len(self.core.order)} submaps, "
                               f"{len(self.core.closures)} loop closures in the graph); "
                               f"{'all' if acked else 'NOT all'} acknowledged")
        self._finished = True

    def destroy_node(self) -> None:
        self.worker.stop(timeout=2.0 if getattr(self, "_finished", False) else 30.0)
        super().destroy_node()


def main(args=None) -> int:
    return spin_node(BackendNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

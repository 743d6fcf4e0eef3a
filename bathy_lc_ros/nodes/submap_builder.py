"""``submap_builder`` node: MBES pings + dead reckoning → bathymetric submaps.

Subscribes (names from ``topics.*``; ``--ros-args -r`` remaps them as usual):
  - ``/mbes/pings`` sensor_msgs/PointCloud2 — RELIABLE, KEEP_LAST 1000, VOLATILE: deep enough for a burst of
    a replay at ``--rate 0``; the callback only decodes, validates and queues.
  - ``/dr/odom`` nav_msgs/Odometry (``odom`` → ``base_link``) — RELIABLE, KEEP_LAST 1000, VOLATILE.
  - ``/tf_static`` tf2_msgs/TFMessage — RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL (latched, as tf2 publishes it):
    the ``base_link`` → sonar-frame extrinsic; without it (or without tf2_msgs) ``frames.sonar_extrinsic``.
Publishes:
  - ``/submaps`` bathy_lc_msgs/Submap — RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL: a detector or back-end that
    starts late (the detector loads a network) still receives the last 100 submaps.
  - ``/diagnostics`` diagnostic_msgs/DiagnosticArray every ``ros.diagnostics_period_s``: received / processed /
    ``bad.<stream>.<reason>`` counts, queue depths, the extrinsic in use.

Pings wait (bounded, ``ros.ping_queue``) until DR covers their stamp, are interpolated like `bathy-lc process`
does and fed to the same :class:`~bathy_lc_ros.ingest.submaps.SubmapBuilder`, so the submaps are identical on the same
stream. Bad messages are logged (throttled), counted and dropped; the node keeps running. With
``use_sim_time`` a backwards jump of /clock (a looped replay) starts a new session (submap ids keep growing).
"""
from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node

from ..io import messages as M
from ..io.typestore import serialize
from .builder_core import BuilderCore
from .diagnostics import Counters, DiagnosticsPublisher
from .params import declare_parameters
from .qos import qos_sensor, qos_submaps, qos_tf_static
from .runtime import Worker, spin_node
from .validation import ODOMETRY, POINTCLOUD2, SUBMAP, TF_MESSAGE, BadMessage, decode


def tf_message_type():
    """tf2_msgs.msg.TFMessage, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class SubmapBuilderNode(Node):
    def __init__(self, name: str = "submap_builder", **kwargs):
        super().__init__(name, **kwargs)
        from bathy_lc_msgs.msg import Submap as SubmapMsg
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import PointCloud2

        params = declare_parameters(self)
        self.cfg, self.ros = params.pipeline, params.ros
        t = self.cfg.topics
        self.counters = Counters(log=self.get_logger().warning, throttle_s=self.ros.log_throttle_s)
        TFMessage = tf_message_type()
        self.core = BuilderCore(self.cfg, self.ros, self.counters, tf_available=TFMessage is not None)
        self._reset = threading.Event()
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(PointCloud2, t.pings, self._on_ping,
                                 qos_sensor(self.ros.sensor_qos_depth), callback_group=group, raw=True)
        self.create_subscription(Odometry, t.dr_odom, self._on_odom,
                                 qos_sensor(self.ros.sensor_qos_depth), callback_group=group, raw=True)
        if TFMessage is not None:
            self.create_subscription(TFMessage, t.tf_static, self._on_tf_static, qos_tf_static(),
                                     callback_group=group, raw=True)
        else:
            self.get_logger().warning(f"tf2_msgs is not installed: {t.tf_static} is not read; the sonar extrinsic "
                                      f"is frames.sonar_extrinsic {list(self.cfg.frames.sonar_extrinsic)}")
        self.pub = self.create_publisher(SubmapMsg, t.submaps, qos_submaps())
        self.counters.gauge("queue.pings_waiting_for_dr", lambda: self.core.queued)
        self.counters.gauge("dr.samples", lambda: len(self.core.dr))
        self.counters.gauge("dr.latest_ns", lambda: self.core.dr.latest_ns or 0)
        self.diagnostics = DiagnosticsPublisher(self, self.counters, t.diagnostics, self.ros.diagnostics_period_s,
                                                callback_group=MutuallyExclusiveCallbackGroup())
        self._jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(seconds=-1), on_clock_change=False),
            post_callback=lambda jump: (self._reset.set(), self.worker.kick()))
        self.worker = Worker("submap_builder_worker", self._work, self._on_worker_error, idle_s=0.2).start()
        self.get_logger().info(f"submap_builder: {t.pings} + {t.dr_odom} -> {t.submaps} (spacing "
                               f"{self.cfg.submaps.spacing_m} m, radius {self.cfg.submaps.radius_m} m)")

    def _now_ns(self) -> int:
        """Wall-clock now for the far-future check; 0 (no check) with a simulated clock, which may lag a backlog."""
        clock = self.get_clock()
        return 0 if getattr(clock, "ros_time_is_active", False) else clock.now().nanoseconds

    # ---- callbacks: decode, validate, queue (never block on the building)
    def _on_ping(self, raw: bytes) -> None:
        self.counters.inc("received.pings")
        try:
            self.core.add_ping(decode(raw, POINTCLOUD2), self._now_ns())
        except BadMessage as exc:
            self.counters.bad("pings", exc.reason, exc.detail)
        self.worker.kick()

    def _on_odom(self, raw: bytes) -> None:
        self.counters.inc("received.odom")
        try:
            self.core.add_odometry(decode(raw, ODOMETRY), self._now_ns())
            self.counters.inc("processed.odom")
        except BadMessage as exc:
            self.counters.bad("odom", exc.reason, exc.detail)
        self.worker.kick()

    def _on_tf_static(self, raw: bytes) -> None:
        self.counters.inc("received.tf_static")
        try:
            self.core.add_tf_static(decode(raw, TF_MESSAGE))
            self.counters.inc("processed.tf_static")
        except BadMessage as exc:
            self.counters.bad("tf_static", exc.reason, exc.detail)
        self.worker.kick()

    # ---- worker
    def _work(self) -> None:
        if self._reset.is_set():
            self._reset.clear()
            self.core.reset()
            self.get_logger().warning("the clock jumped back: new session (DR, pings and pending submaps cleared)")
        for sm in self.core.step() + self.core.flush_if_idle():
            self.publish(sm)

    def publish(self, sm) -> None:
        self.pub.publish(serialize(M.submap_msg(sm, self.cfg.frames.odom), SUBMAP))
        self.counters.inc("published.submaps")
        self.counters.set_info("last_submap_id", str(sm.id))
        self.get_logger().info(f"submap {sm.id}: {len(sm.points)} points, centre stamp {sm.stamp_ns} ns, "
                               f"travelled {sm.travelled_m:.1f} m")

    def _on_worker_error(self, exc: BaseException) -> None:
        self.counters.inc("errors")
        self.get_logger().error(f"submap building failed: {type(exc).__name__}: {exc}")

    def finish(self, fin) -> None:
        """SIGINT/SIGTERM: take in the pings and DR still arriving, build from them, flush the partial submaps (they
        would otherwise wait ``ros.flush_idle_s``), publish them and wait for the subscribers' acknowledgements."""
        received = lambda: (self.counters.get("received.pings"), self.counters.get("received.odom"))  # noqa: E731
        fin.spin_until(lambda: True, received, quiet_s=0.3)
        self.worker.stop(timeout=max(fin.left, 2.0))
        subs, dropped = self.core.finish()
        for sm in subs:
            self.publish(sm)
        acked = fin.wait_acked([self.pub])
        ids = f" (ids {subs[0].id}-{subs[-1].id})" if subs else ""
        self.get_logger().info(f"stopping: {len(subs)} submap(s) built and flushed{ids}, {dropped} ping(s) without DR "
                               f"dropped; {'all' if acked else 'NOT all'} acknowledged by the subscribers")

    def destroy_node(self) -> None:
        self.worker.stop()
        super().destroy_node()


def main(args=None) -> int:
    return spin_node(SubmapBuilderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

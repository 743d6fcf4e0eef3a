"""``detector`` node: submaps → learned-descriptor matching → RANSAC/SVD + GICP → loop closures.

Subscribes:
  - ``/submaps`` bathy_lc_msgs/Submap — RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL (so the submaps published
    while the network was loading are still delivered; a publisher must offer TRANSIENT_LOCAL, ours does).
  - ``/dr/odom`` nav_msgs/Odometry — RELIABLE, KEEP_LAST 1000, VOLATILE: the travelled distance at each submap
    centre (the search radius grows with it) when the Submap message does not carry it.
Publishes:
  - ``/loop_closures`` bathy_lc_msgs/LoopClosure — RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL.
  - ``/diagnostics`` (counts per reason, queue depth, per-stage times).

The network (``embedding.weights``; empty = the shipped default weights) is loaded once at start. Each
submap is embedded once; the callbacks only decode, validate and queue (an unbounded in-memory queue, so no
input is lost while a submap is computed) and one worker thread processes the submaps strictly in id order
with the same :class:`~bathy_lc_ros.detection.detector.LoopClosureDetector` as `bathy-lc process`.
"""
from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node

from ..ingest.prior_map import to_message_ids
from ..io import messages as M
from ..io.typestore import serialize
from .detector_core import DetectorCore
from .diagnostics import Counters, DiagnosticsPublisher
from .params import declare_parameters
from .qos import qos_sensor, qos_submaps
from .runtime import UPSTREAM_QUIET_S, Worker, spin_node
from .validation import LOOP_CLOSURE, ODOMETRY, SUBMAP, BadMessage, decode


class DetectorNode(Node):
    def __init__(self, name: str = "detector", embed=None, **kwargs):
        """``embed``: a Submap → SubmapFeatures callable (tests); default: the network of ``embedding.*``."""
        super().__init__(name, **kwargs)
        from bathy_lc_msgs.msg import LoopClosure as LoopClosureMsg
        from bathy_lc_msgs.msg import Submap as SubmapMsg
        from nav_msgs.msg import Odometry

        params = declare_parameters(self)
        self.cfg, self.ros = params.pipeline, params.ros
        t = self.cfg.topics
        self.counters = Counters(log=self.get_logger().warning, throttle_s=self.ros.log_throttle_s)
        if embed is None:
            from ..pipeline import default_embedder

            w = self.cfg.embedding.weights or "the shipped default weights"
            self.get_logger().info(f"loading the network ({w}, device {self.cfg.embedding.device})")
            embed = default_embedder(self.cfg)
        self.core = DetectorCore(self.cfg, self.ros, embed, self.counters)
        self._lock = threading.Lock()
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(SubmapMsg, t.submaps, self._on_submap, qos_submaps(), callback_group=group,
                                 raw=True)
        self.create_subscription(Odometry, t.dr_odom, self._on_odom,
                                 qos_sensor(self.ros.sensor_qos_depth), callback_group=group, raw=True)
        self.pub = self.create_publisher(LoopClosureMsg, t.loop_closures, qos_submaps())
        self.counters.gauge("queue.submaps", lambda: self.core.queued)
        self.counters.gauge("busy", lambda: int(self.worker.busy))
        self.diagnostics = DiagnosticsPublisher(self, self.counters, t.diagnostics, self.ros.diagnostics_period_s,
                                                callback_group=MutuallyExclusiveCallbackGroup())
        self.worker = Worker("detector_worker", self._work, self._on_worker_error, idle_s=0.2).start()
        self.get_logger().info(f"detector: {t.submaps} -> {t.loop_closures}")

    def _on_submap(self, raw: bytes) -> None:
        self.counters.inc("received.submaps")
        try:
            msg = decode(raw, SUBMAP)
            with self._lock:
                self.core.add_submap(msg)
        except BadMessage as exc:
            self.counters.bad("submaps", exc.reason, exc.detail)
        self.worker.kick()

    def _on_odom(self, raw: bytes) -> None:
        self.counters.inc("received.odom")
        try:
            msg = decode(raw, ODOMETRY)
            with self._lock:
                self.core.add_odometry(msg)
            self.counters.inc("processed.odom")
        except BadMessage as exc:
            self.counters.bad("odom", exc.reason, exc.detail)
        self.worker.kick()

    def _work(self) -> None:
        while not self.worker.stopping:
            with self._lock:
                sm = self.core.next_submap()
            if sm is None:
                return
            try:
                closures = self.core.process(sm)  # the heavy part, outside the lock
            except BadMessage as exc:
                self.counters.bad("submaps", exc.reason, exc.detail)
                continue
            st = self.core.detector.stats.last_time_s
            self.counters.set_info("last_submap", f"{sm.id} ({st.get('total', 0.0):.2f} s, embed "
                                                  f"{st.get('embed', 0.0):.2f} s)")
            for lc in closures:
                lc = to_message_ids(lc, self.core.prior_maps)  # onto a prior map: its own id + target_map
                self.pub.publish(serialize(M.loop_closure_msg(lc, self.cfg.frames.odom), LOOP_CLOSURE))
                self.counters.inc("published.loop_closures")
                onto = f" ({lc.target_map})" if lc.target_map else ""
                self.get_logger().info(f"loop closure {lc.source_id} -> {lc.target_id}{onto}: {lc.num_matches} matches, "
                                       f"consistency {lc.consistency_rms_before:.2f} -> "
                                       f"{lc.consistency_rms_after:.2f} m")

    def _on_worker_error(self, exc: BaseException) -> None:
        self.counters.inc("errors")
        self.get_logger().error(f"detection failed: {type(exc).__name__}: {exc}")

    def finish(self, fin) -> None:
        """SIGINT/SIGTERM: keep taking in submaps (the builder flushes its last ones now) and process the queue
        (no waiting for missing ids or DR) until it is empty or ``ros.shutdown_timeout_s`` is up; report how many
        were finished and how many queued submaps are dropped."""
        with self._lock:
            self.core.flushing = True
        done0 = self.counters.get("processed.submaps")
        self.worker.kick()
        idle = lambda: self.core.queued == 0 and not self.worker.busy  # noqa: E731
        fin.spin_until(idle, lambda: (self.counters.get("received.submaps"), self.counters.get("processed.submaps")),
                       quiet_s=UPSTREAM_QUIET_S)
        stopped = self.worker.stop(timeout=fin.left)
        with self._lock:
            left = self.core.queued_ids()
        finished = self.counters.get("processed.submaps") - done0
        acked = fin.wait_acked([self.pub])
        busy = "" if stopped else " (one more was being processed; its closures are lost)"
        msg = (f"stopping: {finished} queued submap(s) finished at shutdown; {len(left)} queued submap(s) dropped"
               + (f" (ids {', '.join(map(str, left[:10]))}{' ...' if len(left) > 10 else ''})" if left else "")
               + busy + f"; {self.counters.get('processed.submaps')} submaps processed in all, closures "
               f"{'all' if acked else 'NOT all'} acknowledged")
        (self.get_logger().warning if left or not stopped else self.get_logger().info)(msg)
        self._finished = True

    def destroy_node(self) -> None:
        self.worker.stop(timeout=2.0 if getattr(self, "_finished", False) else 30.0)
        super().destroy_node()


def main(args=None) -> int:
    return spin_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

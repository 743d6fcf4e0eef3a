"""Bag replay over ROS 2 (``bathy-lc replay``): a bag's CDR bytes published raw with their recorded timing.

What ``ros2 bag play`` does, for the pip environment that has no rosbag2: messages in log-time order, the
gaps between their log times divided by ``rate`` (``rate 0``: as fast as possible, order kept), optional
``/clock`` (rosgraph_msgs/Clock, the bag's log time). QoS: RELIABLE, KEEP_LAST 1000, VOLATILE; /tf_static
TRANSIENT_LOCAL (latched); bathy_lc_msgs topics TRANSIENT_LOCAL depth 100 like the nodes' own publishers.
The writers' depth (``qos_depth``) is what a momentarily starved subscriber can still get repaired (resent)
by the reliable protocol; a subscriber that stays behind by more than its own queue depth loses the oldest.
Before the first message it waits until every ``wait_for`` topic has a matched subscriber (``wait_timeout_s``);
at the end it waits until every subscriber acknowledged every message, so a replay loses nothing.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..io import messages as M
from ..io.bags import BagError, BagReader
from ..io.typestore import serialize
from .qos import qos_sensor, qos_submaps, qos_tf_static
from .validation import NS

CLOCK = "rosgraph_msgs/msg/Clock"


@dataclass
class ReplayOptions:
    rate: float = 1.0  # 0 = as fast as possible
    loop: bool = False
    topics: list[str] | None = None  # None = all
    clock: bool = False
    clock_hz: float = 40.0
    wait_for: list[str] | None = None  # None = the pipeline inputs (pings, DR) present in the bag
    wait_timeout_s: float = 30.0
    ack_timeout_s: float = 30.0
    settle_s: float = 0.5  # after matching: let the subscribers' side of discovery finish
    qos_depth: int = 1000  # KEEP_LAST depth of the sensor-topic writers (what a slow reader can still repair)
    dr_tf: str | None = None  # an Odometry topic to broadcast on /tf too (odom -> base_link), for viewers


@dataclass
class ReplayStats:
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    bag_duration_s: float = 0.0
    wall_s: float = 0.0
    loops: int = 0
    clock_messages: int = 0
    skipped_topics: dict[str, str] = field(default_factory=dict)
    unmatched: list[str] = field(default_factory=list)
    all_acked: bool = True

    @property
    def speed(self) -> float:
        """Bag time replayed per wall second (the achieved rate)."""
        return self.bag_duration_s * max(self.loops, 1) / self.wall_s if self.wall_s > 0 else float("inf")

    def summary(self) -> str:
        return (f"replayed {self.messages} messages on {len(self.per_topic)} topics "
                f"({self.bag_duration_s:.1f} s of bag{f' x {self.loops}' if self.loops > 1 else ''}) in "
                f"{self.wall_s:.1f} s: {self.messages / max(self.wall_s, 1e-9):.0f} msg/s, {self.speed:.2f}x real time")


def message_class(msgtype: str):
    """'pkg/msg/Name' → the rclpy (rosidl) class; ImportError when the package is not installed."""
    pkg, _, name = msgtype.split("/")
    mod = importlib.import_module(f"{pkg}.msg")
    return getattr(mod, name)


def qos_for(topic: str, msgtype: str, depth: int = 1000):
    if msgtype == "tf2_msgs/msg/TFMessage" and topic.rstrip("/").endswith("tf_static"):
        return qos_tf_static()
    if msgtype.startswith("bathy_lc_msgs/"):
        return qos_submaps()
    return qos_sensor(depth)


class BagReplayer:
    """Publishes ``bag`` through ``node`` (an rclpy Node); ``run()`` → :class:`ReplayStats`."""

    def __init__(self, node, bag: str | Path, opts: ReplayOptions | None = None, log=print):
        self.node, self.path, self.opts, self.log = node, Path(bag), opts or ReplayOptions(), log
        if self.opts.rate < 0:
            raise ValueError(f"--rate must be >= 0, got {self.opts.rate}")
        self.stats = ReplayStats()
        with BagReader(self.path) as r:
            types = r.topics
            self.start_ns, self.end_ns = r.start_ns, r.end_ns
        missing = [t for t in (self.opts.topics or []) if t not in types]
        if missing:
            raise BagError(f"bag {self.path}: no topic(s) {missing} (has: {', '.join(sorted(types))})")
        self.pubs = {}
        for topic, msgtype in sorted(types.items()):
            if self.opts.topics is not None and topic not in self.opts.topics:
                continue
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                self.stats.skipped_topics[topic] = f"{msgtype} is not installed ({exc})"
                self.log(f"replay: skipping {topic}: {msgtype} is not available here")
                continue
            self.pubs[topic] = node.create_publisher(cls, topic, qos_for(topic, msgtype, self.opts.qos_depth))
        if not self.pubs:
            raise BagError(f"bag {self.path}: nothing to replay")
        self.tf_pub = None
        if self.opts.dr_tf is not None:
            if types.get(self.opts.dr_tf) != "nav_msgs/msg/Odometry":
                raise BagError(f"bag {self.path}: --dr-tf {self.opts.dr_tf} is not a nav_msgs/msg/Odometry topic here")
            from tf2_msgs.msg import TFMessage

            from .qos import qos_tf

            self.tf_pub = node.create_publisher(TFMessage, "/tf", qos_tf())
        self.clock_pub = None
        if self.opts.clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", qos_sensor(100))
        self.stats.bag_duration_s = (self.end_ns - self.start_ns) / NS

    def default_wait_topics(self) -> list[str]:
        from ..config.topics import TopicsConfig

        t = TopicsConfig()
        return [x for x in (t.pings, t.dr_odom) if x in self.pubs]

    def _outputs(self) -> list[tuple[str, object]]:
        """(topic, publisher) of everything this replay publishes: the bag's topics, and /tf with --dr-tf."""
        return [*self.pubs.items(), *([("/tf", self.tf_pub)] if self.tf_pub is not None else [])]

    def wait_for_subscribers(self) -> list[str]:
        """Block until each ``wait_for`` topic (``TOPIC`` or ``TOPIC=N``: at least N) has its matched subscribers
        → the topics that still lack them after ``wait_timeout_s``."""
        specs = self.opts.wait_for if self.opts.wait_for is not None else self.default_wait_topics()
        pubs = dict(self._outputs())
        want: dict[str, int] = {}
        for spec in specs:
            topic, _, n = spec.partition("=")
            if topic not in pubs:
                raise BagError(f"--wait-for {topic}: not a replayed topic (replayed: {', '.join(sorted(pubs))})")
            try:
                want[topic] = int(n) if n else 1
            except ValueError:
                raise BagError(f"--wait-for {spec}: expected TOPIC or TOPIC=COUNT") from None
        topics = list(want)
        if not topics or self.opts.wait_timeout_s <= 0:
            return []
        deadline = time.monotonic() + self.opts.wait_timeout_s
        todo = list(topics)
        while todo and time.monotonic() < deadline:
            todo = [t for t in todo if pubs[t].get_subscription_count() < want[t]]
            if todo:
                time.sleep(0.05)
        if todo:
            self.log(f"replay: no subscriber on {todo} after {self.opts.wait_timeout_s} s; starting anyway")
        else:
            self.log(f"replay: subscribers matched on {', '.join(f'{t} ({want[t]})' for t in topics)}")
            time.sleep(self.opts.settle_s)
        return todo

    def _publish_clock(self, stamp_ns: int) -> None:
        if self.clock_pub is not None:
            self.clock_pub.publish(serialize(M.clock_msg(stamp_ns), CLOCK))
            self.stats.clock_messages += 1

    def _sleep_until(self, t_wall: float, t0_wall: float, stamp0: int) -> None:
        """Sleep until ``t_wall``, publishing /clock at clock_hz meanwhile (bag time = scaled wall time)."""
        period = 1.0 / self.opts.clock_hz if self.clock_pub is not None else None
        while True:
            now = time.monotonic()
            if now >= t_wall:
                return
            if period is None:
                time.sleep(t_wall - now)
                return
            if now - self._last_clock_wall >= period:
                self._publish_clock(stamp0 + int((now - t0_wall) * self.opts.rate * NS))
                self._last_clock_wall = now
            time.sleep(min(t_wall - now, period))

    def run(self) -> ReplayStats:
        st, opts = self.stats, self.opts
        st.unmatched = self.wait_for_subscribers()
        t_start = time.monotonic()
        self._last_clock_wall = -1e9
        try:
            while True:
                self._play_once()
                st.loops += 1
                if not opts.loop:
                    break
        finally:
            st.wall_s = time.monotonic() - t_start
            st.all_acked = self.wait_acked()
        return st

    def _play_once(self) -> None:
        st, opts = self.stats, self.opts
        t0 = time.monotonic()
        last_clock_stamp = None
        last_stamp = self.start_ns
        self._publish_clock(self.start_ns)
        with BagReader(self.path) as reader:
            for topic, _msgtype, stamp, raw in reader.raw_messages(list(self.pubs)):
                if opts.rate > 0:
                    self._sleep_until(t0 + (stamp - self.start_ns) / NS / opts.rate, t0, self.start_ns)
                elif self.clock_pub is not None:
                    now = time.monotonic()
                    # as fast as possible: /clock follows the messages (at clock_hz, or every second of bag time)
                    if (now - self._last_clock_wall >= 1.0 / opts.clock_hz or last_clock_stamp is None
                            or stamp - last_clock_stamp >= NS):
                        self._publish_clock(stamp)
                        self._last_clock_wall, last_clock_stamp = now, stamp
                self.pubs[topic].publish(raw)
                if self.tf_pub is not None and topic == opts.dr_tf:
                    self._publish_dr_tf(raw)
                last_stamp = stamp
                st.messages += 1
                st.per_topic[topic] = st.per_topic.get(topic, 0) + 1
        self._publish_clock(last_stamp)  # the bag's end time (rosbags' end_ns is one past the last stamp)

    def _publish_dr_tf(self, raw: bytes) -> None:
        """The odometry as a /tf transform (header.frame_id -> child_frame_id), so viewers can place the pings."""
        from ..io.typestore import deserialize

        od = deserialize(raw, "nav_msgs/msg/Odometry")
        T = M.T_from_pose_msg(od.pose.pose)
        msg = M.tf_message(M.stamp_ns(od.header.stamp), [(od.header.frame_id, od.child_frame_id, T)])
        self.tf_pub.publish(serialize(msg, "tf2_msgs/msg/TFMessage"))

    def wait_acked(self) -> bool:
        from rclpy.duration import Duration

        ok = True
        deadline = time.monotonic() + self.opts.ack_timeout_s
        for topic, pub in self._outputs():
            left = max(deadline - time.monotonic(), 0.0)
            if pub.get_subscription_count() and not pub.wait_for_all_acked(Duration(seconds=left)):
                self.log(f"replay: not every subscriber of {topic} acknowledged every message")
                ok = False
        return ok


def replay_main(bag, opts: ReplayOptions, ros_args: list[str] | None = None, log=print) -> ReplayStats:
    """Init rclpy, replay, shut down (Ctrl-C stops the replay cleanly)."""
    import rclpy

    rclpy.init(args=["bathy-lc-replay", "--ros-args", *ros_args] if ros_args else ["bathy-lc-replay"])
    node = rclpy.create_node("bathy_lc_replay")
    try:
        rep = BagReplayer(node, bag, opts, log=log)
        try:
            stats = rep.run()
        except KeyboardInterrupt:
            stats = rep.stats
            log("replay: interrupted")
        log(f"replay: {stats.summary()}")
        return stats
    finally:
        node.destroy_node()
        rclpy.try_shutdown()

"""What the nodes share, testable without spinning: parameters, QoS, input validation and the node cores.

The cores (:class:`BuilderCore`, :class:`DetectorCore`, :class:`BackendCore`) hold all of a node's logic on core
types and typestore messages; the rclpy classes in ``submap_builder.py``, ``detector.py`` and ``backend.py`` only
decode, lock, call a core and publish. Bad input raises :class:`BadMessage` (a reason key + detail) which the
node counts under ``bad.<stream>.<reason>`` and reports on /diagnostics.

Parameters are the typed :class:`~bathy_lc_ros.config.pipeline.PipelineConfig` (dotted names, defaults and
help text from ``bathy_lc_ros/config``) plus the ROS-only :class:`RosConfig` section ``ros.*``.
"""
from __future__ import annotations

import array
import bisect
import dataclasses
import heapq
import threading
import time
import typing
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..config.base import ConfigError, describe, flatten, from_dict, param, unflatten
from ..config.pipeline import PipelineConfig
from ..io import messages as M
from ..io.pointcloud2 import PointCloud2Error, read_xyz
from ..io.typestore import deserialize
from ..mission_input import extrinsic_from_config
from ..odometry import OdometryBuffer
from ..types import LoopClosure, Ping, Submap, Trajectory

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
SUBMAP = "bathy_lc_msgs/msg/Submap"
LOOP_CLOSURE = "bathy_lc_msgs/msg/LoopClosure"
NS = 1_000_000_000
DR_MAX_GAP_NS = 10 * NS  # the same interpolation gap limit as `bathy-lc process` (pipeline.py)
QUAT_NORM_TOL = 1e-3


# ---------------------------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class RosConfig:
    """ROS-only settings of the nodes (queues, waits, periods); not used by `bathy-lc process`."""

    dr_window_s: float = param(120.0, min=1.0, help="DR buffer window: odometry and pings arriving older than the "
                               "newest DR sample minus this are dropped as stale (queued pings keep their DR)")
    max_future_s: float = param(30.0, min=0.0, help="drop pings/odometry stamped more than this ahead of their "
                                "stream's newest stamp (unless the next message confirms the jump) or of the wall "
                                "clock (not checked against a simulated clock)")
    sensor_qos_depth: int = param(1000, min=1, help="KEEP_LAST depth of the ping and odometry subscriptions")
    ping_queue: int = param(5000, min=1, help="pings waiting for DR to cover their stamp (oldest dropped beyond)")
    max_ping_points: int = param(1_000_000, min=1, help="drop pings that claim more points than this")
    tf_static_wait_s: float = param(2.0, min=0.0, help="after the first ping, wait this long (wall time) for "
                                    "/tf_static before using frames.sonar_extrinsic")
    flush_idle_s: float = param(10.0, min=0.0, help="no ping and no DR for this long (wall time): finish the "
                                "pending submaps as at the end of a bag (0 = never)")
    reorder_window: int = param(100, min=1, help="submaps held while waiting for a missing id (then it is skipped)")
    reorder_timeout_s: float = param(5.0, min=0.0, help="wait this long (wall time) for a missing submap id")
    travel_wait_s: float = param(10.0, min=0.0, help="wait this long (wall time) for DR to cover a submap stamp when "
                                 "the Submap message has no travelled distance (then estimate it from centres)")
    closure_wait: int = param(1000, min=1, help="loop closures waiting for their submaps (oldest dropped beyond)")
    path_stride_s: float = param(1.0, min=0.0, help="/slam/path: one DR pose per this many seconds (+ every "
                                 "submap centre), like `bathy-lc process`")
    path_period_s: float = param(1.0, min=0.0, help="publish /slam/path, /slam/submap_poses and map->odom at most "
                                 "this often (wall time; always after the last update)")
    diagnostics_period_s: float = param(1.0, min=0.05, help="/diagnostics period (wall time)")
    log_throttle_s: float = param(5.0, min=0.0, help="log each kind of bad message at most this often")


@dataclass(frozen=True)
class NodeParams:
    """Everything a node reads from its parameters."""

    pipeline: PipelineConfig
    ros: RosConfig


def _field_meta(cls: type, dotted: str) -> dict:
    hints = typing.get_type_hints(cls)
    head, _, rest = dotted.partition(".")
    f = {f.name: f for f in dataclasses.fields(cls)}[head]
    return _field_meta(hints[head], rest) if rest else dict(f.metadata)


def constraint_text(cls: type, dotted: str) -> str:
    meta = _field_meta(cls, dotted)
    parts = []
    if meta.get("min") is not None:
        parts.append(f">= {meta['min']}")
    if meta.get("max") is not None:
        parts.append(f"<= {meta['max']}")
    if meta.get("choices") is not None:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    return "; ".join(parts)


def parameter_specs() -> list[tuple[str, Any, str, str]]:
    """(dotted name, default, help, constraints) of every node parameter, PipelineConfig first."""
    out = []
    for cls, prefix in ((PipelineConfig, ""), (RosConfig, "ros.")):
        helps = describe(cls)
        for key, value in flatten(from_dict(cls, {})).items():
            out.append((prefix + key, value, helps.get(key, ""), constraint_text(cls, key)))
    return out


def _from_ros(value: Any) -> Any:
    if isinstance(value, array.array):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return list(value)
    return value


def declare_parameters(node) -> NodeParams:
    """Declare every parameter (typed default, description, range) on ``node`` and read them back.

    Declared read-only with dynamic typing: ROS accepts any override type (so ``100`` for a float works) and
    the typed config validates it — a bad value raises :class:`ConfigError` naming the dotted key.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values: dict[str, dict[str, Any]] = {"": {}, "ros.": {}}
    for name, default, help_text, constraints in parameter_specs():
        desc = ParameterDescriptor(name=name, description=help_text, additional_constraints=constraints,
                                   read_only=True, dynamic_typing=True)
        node.declare_parameter(name, default, desc)
        prefix = "ros." if name.startswith("ros.") else ""
        values[prefix][name[len(prefix):]] = _from_ros(node.get_parameter(name).value)
    pipeline = from_dict(PipelineConfig, unflatten(values[""]))
    ros = from_dict(RosConfig, unflatten(values["ros."]), prefix="ros")
    return NodeParams(pipeline, ros)


def params_markdown_table() -> str:
    """The parameters table of docs/ros.md, generated from the config's ``describe()``."""
    rows = ["| parameter | default | description | valid |", "|---|---|---|---|"]
    for name, default, help_text, constraints in parameter_specs():
        d = repr(default) if isinstance(default, str) else str(default).replace("True", "true")
        d = d.replace("False", "false")
        rows.append(f"| `{name}` | `{d}` | {help_text.replace('|', '/')} | {constraints} |")
    return "\n".join(rows) + "\n"


# ---------------------------------------------------------------------------------------------- QoS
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


# ---------------------------------------------------------------------------------------------- validation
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
    return M.loop_closure_from_msg(msg)


# ---------------------------------------------------------------------------------------------- /tf_static
class TfStaticCache:
    """child frame → (parent, T_parent_child) from /tf_static; ``chain(base, frame)`` → T_base_frame or None."""

    def __init__(self):
        self.edges: dict[str, tuple[str, np.ndarray]] = {}
        self.received = 0

    def add(self, msg: Any) -> int:
        """Add a decoded TFMessage; bad transforms raise BadMessage after the good ones are stored."""
        self.received += 1
        bad = None
        for tf in msg.transforms:
            try:
                r = tf.transform.rotation
                check_quaternion(r, f"/tf_static {tf.header.frame_id}->{tf.child_frame_id}")
                tr = tf.transform.translation
                if not np.all(np.isfinite([tr.x, tr.y, tr.z])):
                    raise BadMessage("nan_pose", f"/tf_static {tf.child_frame_id}: non-finite translation")
                if not tf.child_frame_id or not tf.header.frame_id:
                    raise BadMessage("wrong_frame", "/tf_static transform with an empty frame name")
            except BadMessage as exc:
                bad = bad or exc
                continue
            self.edges[tf.child_frame_id] = (tf.header.frame_id, M.T_from_transform_msg(tf.transform))
        if bad is not None:
            raise bad
        return len(msg.transforms)

    def chain(self, base: str, frame: str) -> np.ndarray | None:
        T, f, hops = np.eye(4), frame, 0
        while f in self.edges and f != base and hops < 16:
            parent, T_pc = self.edges[f]
            T, f, hops = T_pc @ T, parent, hops + 1
        return T if f == base else None


# ---------------------------------------------------------------------------------------------- submap builder
class DrBuffer(OdometryBuffer):
    """The core's DR buffer, trimmed to the window behind the newest sample *or* the oldest waiting ping,
    whichever is older, so a ping queued while the worker was busy never loses the DR it needs."""

    def __init__(self, window_ns: int, max_gap_ns: int):
        super().__init__(max_age_ns=2**62, max_gap_ns=max_gap_ns)
        self.window_ns = int(window_ns)

    def trim(self, oldest_needed_ns: int | None) -> None:
        if not self._stamps:
            return
        cutoff = self._stamps[-1] - self.window_ns
        if oldest_needed_ns is not None:
            cutoff = min(cutoff, int(oldest_needed_ns))
        k = bisect.bisect_left(self._stamps, cutoff)
        if k > 1:  # keep one sample before the cutoff so a stamp at the cutoff still interpolates
            del self._stamps[:k - 1]
            del self._poses[:k - 1]


class JumpGuard:
    """Rejects a stamp more than ``max_jump_ns`` ahead of its stream's newest one (``future_stamp``), unless the
    next stamp confirms the jump (a stream resuming after an outage loses one message, not all of them)."""

    def __init__(self, max_jump_ns: int):
        self.max_jump_ns = int(max_jump_ns)
        self.newest: int | None = None
        self._candidate: int | None = None

    def check(self, stamp: int) -> None:
        if self.newest is None or stamp <= self.newest + self.max_jump_ns:
            self.newest = stamp if self.newest is None else max(self.newest, stamp)
            self._candidate = None
            return
        cand, self._candidate = self._candidate, stamp
        if cand is not None and 0 < stamp - cand <= self.max_jump_ns:
            self.newest, self._candidate = stamp, None
            return
        raise BadMessage("future_stamp", f"{stamp} ns is {(stamp - self.newest) / NS:.1f} s ahead of the stream's "
                                         f"newest stamp (ros.max_future_s {self.max_jump_ns / NS:g} s)")


class BuilderCore:
    """Pings + DR → submaps, with the same decisions as `bathy-lc process` on the same stream.

    Pings wait in a bounded FIFO (``ros.ping_queue``) until the DR buffer covers their stamp (the buffer keeps
    what the oldest waiting ping needs); they are then interpolated and fed to
    :class:`~bathy_lc_ros.submaps.SubmapBuilder` in arrival order (a ping not after the previous one is
    dropped as ``out_of_order``, one without bracketing DR as ``no_dr``, as `bathy-lc process` skips them).
    On arrival, a ping or DR sample older than the newest DR sample minus ``ros.dr_window_s`` is
    ``stale_stamp``; one further than ``ros.max_future_s`` ahead of its own stream (unless the next one
    confirms the jump) or of the wall clock is ``future_stamp``.
    Extrinsic: a ping in the odom frame is georeferenced; otherwise T_base_sonar comes from /tf_static when it
    has a base → sonar chain, else (after ``ros.tf_static_wait_s``) from ``frames.sonar_extrinsic`` for pings
    in ``frames.sonar``; pings in any other frame are ``wrong_frame``.
    Every outcome is counted in ``counters`` (``bad(stream, reason, detail)`` / ``inc(key)``).

    Threads: the ``add_*`` intake methods (subscription callbacks) and :meth:`step` / :meth:`flush` (one worker)
    may run concurrently; the intake state is guarded by ``self.lock``, which the worker does not hold while
    it builds a submap (farthest-point sampling), so intake never waits for it.
    """

    def __init__(self, cfg: PipelineConfig, ros: RosConfig, counters, tf_available: bool = True,
                 clock: Callable[[], float] = time.monotonic):
        self.lock = threading.RLock()
        self.cfg, self.ros, self.counters = cfg, ros, counters
        self.tf = TfStaticCache()
        self.tf_available = tf_available
        self.clock = clock
        self._reset_state()
        self.id_offset = 0
        self.next_id = 0  # the id after the last submap returned

    def _reset_state(self) -> None:
        self.dr = DrBuffer(int(self.ros.dr_window_s * NS), DR_MAX_GAP_NS)
        self.pending: deque[tuple[Ping, bool]] = deque()  # (ping, has_points)
        self.builder = None
        self.sonar_frame: str | None = None
        self.georeferenced = False
        self.extrinsic_source = ""
        self.last_ping_stamp: int | None = None
        self.guards = {k: JumpGuard(int(self.ros.max_future_s * NS)) for k in ("odom", "pings")}
        self.first_ping_wall: float | None = None
        self.last_input_wall: float | None = None  # newest ping or DR message
        self.last_ping_wall: float | None = None
        self.flushed = True

    def reset(self) -> None:
        """New session (clock jumped back): forget DR, pings and pending submaps; ids keep increasing."""
        with self.lock:
            self.id_offset = self.next_id
            self._reset_state()
        self.counters.inc("session_resets")

    # ---- intake (cheap; called from subscription callbacks)
    def _check_time(self, stamp: int, stream: str, now_ns: int = 0) -> None:
        """future: far ahead of the stream's own newest stamp (unless the next one confirms the jump) or of the
        wall clock (``now_ns`` > 0); stale: older than the newest DR sample minus the DR window."""
        fut = int(self.ros.max_future_s * NS)
        if now_ns > 0 and stamp > now_ns + fut:
            raise BadMessage("future_stamp", f"{stamp} ns is {(stamp - now_ns) / NS:.1f} s ahead of the node clock")
        latest = self.dr.latest_ns
        if latest is not None and stamp < latest - self.dr.window_ns:
            raise BadMessage("stale_stamp", f"{stamp} ns is {(latest - stamp) / NS:.1f} s behind the newest DR "
                                            f"sample (window {self.ros.dr_window_s} s)")
        self.guards[stream].check(stamp)

    def add_odometry(self, msg: Any, now_ns: int = 0) -> None:
        stamp, T = check_odometry(msg, self.cfg.frames.odom, self.cfg.frames.base)
        with self.lock:
            self._check_time(stamp, "odom", now_ns)
            try:
                self.dr.add(stamp, T)
            except ValueError as exc:
                raise BadMessage("nan_pose", str(exc)) from None
            self.last_input_wall = self.clock()
            self.dr.trim(self.pending[0][0].stamp_ns if self.pending else None)

    def add_ping(self, msg: Any, now_ns: int = 0) -> None:
        """Validate and queue a decoded ping. An empty ping is queued for its pose, then reported (BadMessage)."""
        empty = None
        try:
            ping = check_ping(msg, self.ros.max_ping_points)
        except BadMessage as exc:
            if exc.reason != "empty":
                raise
            ping, empty = exc.ping, exc
        with self.lock:
            self._check_time(ping.stamp_ns, "pings", now_ns)
            if self.sonar_frame is not None and ping.frame_id != self.sonar_frame:
                raise BadMessage("wrong_frame", f"ping in frame {ping.frame_id!r}, the sonar frame is "
                                                f"{self.sonar_frame!r}")
            wall = self.clock()
            if self.first_ping_wall is None:
                self.first_ping_wall = wall
            self.last_ping_wall = self.last_input_wall = wall
            if len(self.pending) >= self.ros.ping_queue:
                old, had_points = self.pending.popleft()
                if had_points:
                    self.counters.bad("pings", "queue_overflow", f"ping at {old.stamp_ns} ns dropped: "
                                      f"{self.ros.ping_queue} pings wait for DR (newest DR: {self.dr.latest_ns})")
            self.pending.append((ping, empty is None))
        if empty is not None:
            raise empty

    def add_tf_static(self, msg: Any) -> None:
        with self.lock:
            self.tf.add(msg)
            builder, frame = self.builder, self.sonar_frame
        if builder is not None and not self.georeferenced and frame is not None:
            T = self.tf.chain(self.cfg.frames.base, frame)
            if T is not None and not np.allclose(T, builder.T_base_sonar, atol=1e-6):
                self.counters.bad("tf_static", "extrinsic_changed", f"{self.cfg.frames.base} -> {frame} changed "
                                  f"after the first pings; keeping the extrinsic in use")

    @property
    def queued(self) -> int:
        """Pings with points waiting for DR (empty ones are already counted as bad)."""
        with self.lock:
            return sum(1 for _, has_points in self.pending if has_points)

    # ---- processing (worker thread)
    def _ensure_builder(self, frame: str) -> str:
        """Create the builder from the first usable ping's frame → 'ok', 'wait' (for /tf_static) or 'wrong'.

        The sonar frame is the odom frame (georeferenced pings), a frame /tf_static chains to base_link, or
        ``frames.sonar`` (then ``frames.sonar_extrinsic``); a ping in any other frame is dropped, so one bad
        frame_id cannot decide the sonar frame.
        """
        if self.builder is not None:
            return "ok"
        from ..submaps import SubmapBuilder

        f = self.cfg.frames
        if frame == f.odom:
            self.georeferenced, T, src = True, np.eye(4), "georeferenced pings (odom frame)"
        else:
            T = self.tf.chain(f.base, frame)
            src = f"/tf_static {f.base} -> {frame}"
            if T is None:
                waited = 0.0 if self.first_ping_wall is None else self.clock() - self.first_ping_wall
                if self.tf_available and waited < self.ros.tf_static_wait_s:
                    return "wait"
                if frame != f.sonar:
                    return "wrong"
                T, src = extrinsic_from_config(f), f"frames.sonar_extrinsic {list(f.sonar_extrinsic)}"
        self.builder = SubmapBuilder(self.cfg.submaps, T_base_sonar=T)
        self.sonar_frame, self.extrinsic_source = frame, src
        self.counters.set_info("sonar_frame", frame)
        self.counters.set_info("extrinsic_source", src)
        return "ok"

    def step(self) -> list[Submap]:
        """Process the pings DR now covers → the submaps completed (ids already offset). Worker thread only."""
        out: list[Submap] = []
        while True:
            with self.lock:
                item = self._next_ping()
            if item is None:
                return out
            ping, T = item
            sm = self.builder.add_ping(ping.stamp_ns, ping.points, T, georeferenced=self.georeferenced)
            if sm is not None:
                out.append(self._offset(sm))

    def _next_ping(self) -> tuple[Ping, np.ndarray] | None:
        """Pop pending pings until one is ready to build with (→ it and its DR pose), or none can be yet."""
        self.dr.trim(self.pending[0][0].stamp_ns if self.pending else None)
        while self.pending:
            ping, has_points = self.pending[0]
            latest = self.dr.latest_ns
            if latest is None or ping.stamp_ns > latest:
                return None  # wait for DR to reach this ping
            state = self._ensure_builder(ping.frame_id)
            if state == "wait":
                return None  # wait for /tf_static
            self.pending.popleft()
            # an empty ping was already counted as bad.pings.empty: count each message once
            drop = (lambda reason, detail: self.counters.bad("pings", reason, detail)) if has_points else \
                (lambda reason, detail: None)
            if state == "wrong":
                drop("wrong_frame", f"ping in frame {ping.frame_id!r}: not frames.sonar "
                                    f"({self.cfg.frames.sonar!r}), not {self.cfg.frames.odom!r}, not in /tf_static")
                continue
            if ping.frame_id != self.sonar_frame:
                drop("wrong_frame", f"ping in frame {ping.frame_id!r}, the sonar frame is {self.sonar_frame!r}")
                continue
            if self.last_ping_stamp is not None and ping.stamp_ns <= self.last_ping_stamp:
                drop("out_of_order", f"ping at {ping.stamp_ns} ns not after the previous one "
                                     f"({self.last_ping_stamp} ns)")
                continue
            T = self.dr.pose_at(ping.stamp_ns)
            if T is None:
                if ping.stamp_ns < latest - self.dr.window_ns:
                    drop("stale_stamp", f"ping at {ping.stamp_ns} ns is older than the DR window")
                else:
                    drop("no_dr", f"no DR around {ping.stamp_ns} ns (before the first sample or in a gap > "
                                  f"{DR_MAX_GAP_NS / NS:.0f} s)")
                continue
            self.last_ping_stamp = ping.stamp_ns
            self.flushed = False
            if has_points:
                self.counters.inc("processed.pings")
            return ping, T
        return None

    def flush_if_idle(self) -> list[Submap]:
        """After ``ros.flush_idle_s`` without pings and DR, finish the pending submaps (end of a bag / long gap).

        Pings still waiting then can no longer get DR: they are dropped as ``no_dr`` (`bathy-lc process` skips
        pings after the last DR sample the same way).
        """
        with self.lock:
            idle = (self.ros.flush_idle_s > 0 and not self.flushed and self.builder is not None
                    and self.last_input_wall is not None
                    and self.clock() - self.last_input_wall >= self.ros.flush_idle_s)
            if idle:
                while self.pending:
                    ping, has_points = self.pending.popleft()
                    if has_points:
                        self.counters.bad("pings", "no_dr", f"ping at {ping.stamp_ns} ns: no DR after it "
                                                            f"({self.ros.flush_idle_s} s without input)")
        return self.flush() if idle else []

    def flush(self) -> list[Submap]:
        self.flushed = True
        if self.builder is None:
            return []
        self.counters.inc("flushes")
        return [self._offset(s) for s in self.builder.flush()]

    def _offset(self, sm: Submap) -> Submap:
        if self.id_offset:
            sm = dataclasses.replace(sm, id=sm.id + self.id_offset)
        self.next_id = max(self.next_id, sm.id + 1)
        return sm


# ---------------------------------------------------------------------------------------------- travel (DR)
class TravelOdometer:
    """Cumulative DR distance travelled, interpolated at any covered stamp.

    Used when a Submap message carries no travelled distance (the current bathy_lc_msgs/Submap): the
    detector's search radius and temporal exclusion, and the back-end's DR noise, use differences of
    ``travelled_m``. Summing the DR polyline reproduces the builder's sum over ping poses up to the corner
    cutting between DR samples (millimetres per 100 m on smooth tracks).
    """

    def __init__(self, max_age_ns: int = 3600 * NS):
        self.max_age_ns = int(max_age_ns)
        self._stamps: list[int] = []
        self._dist: list[float] = []
        self._last_pos: np.ndarray | None = None

    @property
    def latest_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_ns(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def add(self, stamp_ns: int, position: np.ndarray) -> bool:
        """Add the next DR position; False (ignored) if not after the previous stamp."""
        stamp_ns = int(stamp_ns)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return False
        p = np.asarray(position, dtype=float)[:3]
        d = self._dist[-1] + float(np.linalg.norm(p - self._last_pos)) if self._stamps else 0.0
        self._stamps.append(stamp_ns)
        self._dist.append(d)
        self._last_pos = p.copy()
        if len(self._stamps) > 4096 and self._stamps[0] < stamp_ns - self.max_age_ns - self.max_age_ns // 8:
            k = bisect.bisect_left(self._stamps, stamp_ns - self.max_age_ns)  # trim in chunks, not per sample
            del self._stamps[:max(k - 1, 0)]
            del self._dist[:max(k - 1, 0)]
        return True

    def covers(self, stamp_ns: int) -> bool:
        return bool(self._stamps) and self._stamps[0] <= stamp_ns <= self._stamps[-1]

    def at(self, stamp_ns: int) -> float | None:
        if not self.covers(stamp_ns):
            return None
        i = bisect.bisect_left(self._stamps, int(stamp_ns))
        if self._stamps[i] == stamp_ns:
            return self._dist[i]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        a = (stamp_ns - t0) / (t1 - t0)
        return self._dist[i - 1] + a * (self._dist[i] - self._dist[i - 1])


class TravelResolver:
    """Gives each submap its ``travelled_m``: the message's, else the DR odometer's, else (after a wait) the
    previous submap's plus the distance between the two centres."""

    def __init__(self, ros: RosConfig, clock: Callable[[], float] = time.monotonic):
        self.ros = ros
        self.odometer = TravelOdometer(max_age_ns=int(max(3600.0, 4 * ros.dr_window_s) * NS))
        self.clock = clock
        self._waiting_since: dict[int, float] = {}
        self._prev: tuple[float, np.ndarray, str] | None = None  # (travelled, centre, source) of the previous one
        self._offset = 0.0  # added to DR distances (keeps them continuous after centre estimates)
        self.source = ""

    def reset(self) -> None:
        """New session: forget the odometer and the previous submap."""
        self.odometer = TravelOdometer(max_age_ns=self.odometer.max_age_ns)
        self._prev = None
        self._offset = 0.0
        self._waiting_since.clear()

    def add_odometry(self, stamp_ns: int, T: np.ndarray) -> bool:
        return self.odometer.add(stamp_ns, np.asarray(T)[:3, 3])

    def resolve(self, sm: Submap, from_msg: float | None) -> str | None:
        """Set ``sm.travelled_m``; → its source ('message', 'dr', 'centres') or None (wait and retry)."""
        centre = sm.T_odom_submap[:3, 3]
        by_centres = 0.0 if self._prev is None else self._prev[0] + float(np.linalg.norm(centre - self._prev[1]))
        if from_msg is not None:
            src = "message"
        else:
            d = self.odometer.at(sm.stamp_ns)
            first = self.odometer.oldest_ns
            if d is not None:
                if self._prev is not None and self._prev[2] != "dr":
                    self._offset = by_centres - d  # continue from the centre estimates
                sm.travelled_m, src = d + self._offset, "dr"
            else:
                never = first is not None and sm.stamp_ns < first  # DR started after this submap
                since = self._waiting_since.setdefault(sm.id, self.clock())
                if not never and self.clock() - since < self.ros.travel_wait_s:
                    return None
                sm.travelled_m, src = by_centres, "centres"
        self._waiting_since.pop(sm.id, None)
        self._prev = (sm.travelled_m, centre.copy(), src)
        self.source = src
        return src


# ---------------------------------------------------------------------------------------------- ordering
class SubmapSequencer:
    """Releases submaps strictly in increasing id order.

    The next id after ``n`` is ``n + 1``; a submap after a gap waits until the gap fills, or until
    ``window`` submaps wait or the oldest waited ``timeout_s`` (then the gap is skipped, counted as missing).
    Ids at or below the last released one are duplicates.
    """

    def __init__(self, window: int = 100, timeout_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.window, self.timeout_s, self.clock = int(window), float(timeout_s), clock
        self._heap: list[tuple[int, float, int, Any]] = []
        self._ids: set[int] = set()
        self._seq = 0
        self.last_id: int | None = None
        self.missing = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, submap_id: int, item: Any) -> None:
        if (self.last_id is not None and submap_id <= self.last_id) or submap_id in self._ids:
            raise BadMessage("duplicate_id", f"submap {submap_id} already received (last in order: {self.last_id})")
        self._seq += 1
        heapq.heappush(self._heap, (submap_id, self.clock(), self._seq, item))
        self._ids.add(submap_id)

    def pop(self) -> Any | None:
        if not self._heap:
            return None
        sid, t, _, item = self._heap[0]
        ready = (self.last_id is None or sid == self.last_id + 1 or len(self._heap) > self.window
                 or self.clock() - min(h[1] for h in self._heap) >= self.timeout_s)
        if not ready:
            return None
        heapq.heappop(self._heap)
        self._ids.discard(sid)
        if self.last_id is not None:
            self.missing += sid - self.last_id - 1
        self.last_id = sid
        return item

    def peek_id(self) -> int | None:
        return self._heap[0][0] if self._heap else None


def restarted(sequencer: SubmapSequencer, submap_id: int, stamp_ns: int, last_stamp: int | None) -> bool:
    """A submap id at or below the last one but stamped after the last submap: the builder restarted (its ids
    start again while time goes on). The caller starts a new session with a fresh sequencer."""
    return (sequencer.last_id is not None and submap_id <= sequencer.last_id and last_stamp is not None
            and stamp_ns > last_stamp)


# ---------------------------------------------------------------------------------------------- detector
class DetectorCore:
    """Submaps (in id order) → loop closures; the same detector and embedding as `bathy-lc process`.

    A submap stamped before the previous one (a new mission / a looped bag) starts a new detector session.
    """

    def __init__(self, cfg: PipelineConfig, ros: RosConfig, embed, counters, clock=time.monotonic):
        from ..detection.detector import LoopClosureDetector

        self.cfg, self.ros, self.embed, self.counters = cfg, ros, embed, counters
        self._make = lambda: LoopClosureDetector(cfg.detection, embed)
        self.detector = self._make()
        self.sequencer = SubmapSequencer(ros.reorder_window, ros.reorder_timeout_s, clock)
        self.travel = TravelResolver(ros, clock)
        self._head: Submap | None = None
        self._head_travel: float | None = None
        self._last_stamp: int | None = None
        self._renew = False

    def add_submap(self, msg: Any) -> None:
        sm, travelled = check_submap(msg, self.cfg.frames.odom)
        restart = restarted(self.sequencer, sm.id, sm.stamp_ns, self._last_stamp)
        if restart:
            self.sequencer = SubmapSequencer(self.ros.reorder_window, self.ros.reorder_timeout_s, self.sequencer.clock)
        self.sequencer.push(sm.id, (sm, travelled, restart))

    def add_odometry(self, msg: Any) -> None:
        stamp, T = check_odometry(msg, self.cfg.frames.odom, self.cfg.frames.base)
        if not self.travel.add_odometry(stamp, T):
            raise BadMessage("out_of_order", f"odometry at {stamp} ns not after the previous one (ignored for the "
                                             f"travelled distance)")

    @property
    def queued(self) -> int:
        return len(self.sequencer) + (self._head is not None)

    def next_submap(self) -> Submap | None:
        """The next submap in order whose travelled distance is known (None: nothing ready yet)."""
        if self._head is None:
            item = self.sequencer.pop()
            if item is None:
                return None
            self._head, self._head_travel, restart = item
            if self._last_stamp is not None and self._head.stamp_ns <= self._last_stamp:
                self.travel.reset()  # time went back (a new mission): travelled distances start afresh
                self._renew = True
            elif restart:  # the builder restarted: same DR, new submap ids
                self._renew = True
        src = self.travel.resolve(self._head, self._head_travel)
        if src is None:
            return None
        sm, self._head = self._head, None
        self._last_stamp = sm.stamp_ns
        self.counters.set_info("travelled_source", src)
        if src == "centres":
            self.counters.flag("submaps", "travel_estimated", f"submap {sm.id}: no DR covers {sm.stamp_ns} ns after "
                              f"{self.ros.travel_wait_s} s; travelled distance estimated from submap centres")
        return sm

    def process(self, sm: Submap) -> list[LoopClosure]:
        """Detect the closures of ``sm`` (from :meth:`next_submap`); the heavy part, no shared state."""
        if self._renew:
            self._renew = False
            self.detector = self._make()
            self.counters.inc("session_resets")
        try:
            closures = self.detector.add_submap(sm)
        except ValueError as exc:
            raise BadMessage("rejected", str(exc)) from None
        self.counters.inc("processed.submaps")
        return closures


# ---------------------------------------------------------------------------------------------- back-end
class BackendCore:
    """Submaps + loop closures (+ DR) → iSAM2 pose graph → corrected path, submap poses, map → odom.

    Closures whose submaps have not arrived yet wait (at most ``ros.closure_wait``); a closure naming a
    submap id that can no longer arrive (below the newest one in the graph and absent) is rejected.
    """

    def __init__(self, cfg: PipelineConfig, ros: RosConfig, counters, clock=time.monotonic):
        self.cfg, self.ros, self.counters = cfg, ros, counters
        self.travel = TravelResolver(ros, clock)
        self.sequencer = SubmapSequencer(ros.reorder_window, ros.reorder_timeout_s, clock)
        self._new_session()
        self._head = None

    def _new_session(self, why: str = "") -> None:
        """A fresh graph. ``why='back'`` (time went back): forget the DR trajectory, keep waiting closures (ids
        keep growing); ``why='restart'`` (the builder restarted, ids start again): keep the DR, drop the closures
        waiting for the old ids."""
        from ..backend import PoseGraph

        self.graph = PoseGraph(self.cfg.backend)
        self.submaps: dict[int, Submap] = {}
        self.order: list[int] = []
        self.closures: list[LoopClosure] = []
        if why != "back":
            self.pending: deque[LoopClosure] = deque()
        if why != "restart":
            self.dr_stamps: list[int] = []  # DR decimated to ros.path_stride_s (the kept samples)
            self.dr_poses: list[np.ndarray] = []
            self.dr_tail: tuple[int, np.ndarray] | None = None  # the newest sample when not kept
        self.version = getattr(self, "version", 0) + 1  # bumped on every graph change

    # ---- intake
    def add_submap(self, msg: Any) -> None:
        sm, travelled = check_submap(msg, self.cfg.frames.odom)
        sm.points = sm.points[:0]  # the back-end needs poses only
        last = self.submaps[self.order[-1]].stamp_ns if self.order else None
        restart = restarted(self.sequencer, sm.id, sm.stamp_ns, last)
        if restart:
            self.sequencer = SubmapSequencer(self.ros.reorder_window, self.ros.reorder_timeout_s, self.sequencer.clock)
        self.sequencer.push(sm.id, (sm, travelled, restart))

    def add_odometry(self, msg: Any) -> None:
        stamp, T = check_odometry(msg, self.cfg.frames.odom, self.cfg.frames.base)
        if not self.travel.add_odometry(stamp, T):
            raise BadMessage("out_of_order", f"odometry at {stamp} ns not after the previous one")
        # decimated as `process` does: a sample >= path_stride_s after the last kept one, plus the newest
        if not self.dr_stamps or stamp - self.dr_stamps[-1] >= self.ros.path_stride_s * NS:
            self.dr_stamps.append(stamp)
            self.dr_poses.append(T)
            self.dr_tail = None
        else:
            self.dr_tail = (stamp, T)

    def add_loop_closure(self, msg: Any) -> None:
        lc = check_loop_closure(msg, self.cfg.frames.odom)
        if len(self.pending) >= self.ros.closure_wait:
            old = self.pending.popleft()
            self.counters.bad("loop_closures", "queue_overflow", f"closure {old.source_id}->{old.target_id} dropped: "
                                                                 f"{self.ros.closure_wait} wait for their submaps")
        self.pending.append(lc)

    @property
    def queued(self) -> int:
        return len(self.sequencer) + (self._head is not None)

    # ---- processing
    def step(self) -> bool:
        """Add the ready submaps and closures to the graph; True if the estimate changed."""
        changed = False
        while True:
            if self._head is None:
                item = self.sequencer.pop()
                if item is None:
                    break
                sm, travelled, restart = item
                back = bool(self.order) and sm.stamp_ns <= self.submaps[self.order[-1]].stamp_ns
                if back:  # time went back (a new mission): travelled distances start afresh
                    self.travel.reset()
                renew = "back" if back else ("restart" if restart and self.order else "")
                self._head = (sm, travelled, renew)
            sm, travelled, renew = self._head
            if self.travel.resolve(sm, travelled) is None:
                break
            self._head = None
            if renew:
                self._new_session(renew)
                self.counters.inc("session_resets")
            try:
                self.graph.add_submap(sm.id, sm.stamp_ns, sm.T_odom_submap, travelled_m=sm.travelled_m)
            except (ValueError, RuntimeError) as exc:
                self.counters.bad("submaps", "rejected", str(exc))
                continue
            self.submaps[sm.id] = sm
            self.order.append(sm.id)
            self.counters.inc("processed.submaps")
            changed = True
            changed |= self._closures()
        changed |= self._closures()
        if changed:
            self.version += 1
        return changed

    def _closures(self) -> bool:
        changed, keep = False, deque()
        newest = self.order[-1] if self.order else -1
        while self.pending:
            lc = self.pending.popleft()
            known = lc.source_id in self.submaps and lc.target_id in self.submaps
            if not known and max(lc.source_id, lc.target_id) > newest:
                keep.append(lc)  # wait for the submap
                continue
            if self.graph.add_loop_closure(lc):
                self.closures.append(lc)
                self.counters.inc("processed.loop_closures")
                changed = True
            else:
                reasons = self.graph.stats["closures_rejected"]
                self.counters.bad("loop_closures", "rejected", f"closure {lc.source_id}->{lc.target_id} rejected by "
                                                               f"the pose graph ({dict(reasons)})")
        self.pending = keep
        return changed

    # ---- outputs
    def submap_poses(self) -> tuple[list[int], list[np.ndarray]]:
        poses = self.graph.optimized_poses() if self.order else {}
        ids = sorted(poses)
        return ids, [poses[i] for i in ids]

    def path(self) -> Trajectory:
        """Corrected DR (decimated) merged with every submap centre's optimised pose (as `process` writes)."""
        ids, submap_poses = self.submap_poses()
        by_stamp: dict[int, np.ndarray] = {}
        if self.dr_stamps and self.order:
            dr_stamps, dr_poses = list(self.dr_stamps), list(self.dr_poses)
            if self.dr_tail is not None:
                dr_stamps.append(self.dr_tail[0])
                dr_poses.append(self.dr_tail[1])
            dr = Trajectory(np.asarray(dr_stamps, dtype=np.int64), np.asarray(dr_poses))
            cor = self.graph.corrected_trajectory(dr)
            by_stamp.update({int(s): T for s, T in zip(cor.stamps_ns, cor.poses)})
        for i, T in zip(ids, submap_poses):
            by_stamp[int(self.submaps[i].stamp_ns)] = T
        stamps = np.array(sorted(by_stamp), dtype=np.int64)
        return Trajectory(stamps, np.array([by_stamp[int(s)] for s in stamps]).reshape(-1, 4, 4))

    def latest_stamp(self) -> int:
        s = [self.dr_tail[0] if self.dr_tail is not None else self.dr_stamps[-1]] if self.dr_stamps else []
        if self.order:
            s.append(self.submaps[self.order[-1]].stamp_ns)
        return max(s) if s else 0


# ---------------------------------------------------------------------------------------------- worker
class Worker:
    """One background thread running ``fn()`` when kicked (and every ``idle_s``), so callbacks never block."""

    def __init__(self, name: str, fn: Callable[[], None], on_error: Callable[[BaseException], None],
                 idle_s: float = 0.2):
        self._fn, self._on_error, self._idle_s = fn, on_error, idle_s
        self._cv = threading.Condition()
        self._kicked = False
        self._stop = False
        self.busy = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "Worker":
        self._thread.start()
        return self

    def kick(self) -> None:
        with self._cv:
            self._kicked = True
            self._cv.notify()

    @property
    def stopping(self) -> bool:
        return self._stop

    def stop(self, timeout: float = 30.0) -> bool:
        """Ask the thread to stop after the current item and wait for it → False if it is still running."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            with self._cv:
                if not self._kicked and not self._stop:
                    self._cv.wait(self._idle_s)
                if self._stop:
                    return
                self._kicked = False
            self.busy = True
            try:
                self._fn()
            except Exception as exc:  # never let the worker die silently: report, keep going
                self._on_error(exc)
            finally:
                self.busy = False


def spin_node(node_factory: Callable[[], Any], args=None, executor_factory=None) -> int:
    """The ros2/examples main(): init, build, spin; Ctrl-C / external shutdown end cleanly; ConfigError → 2."""
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    rc = 0
    try:
        node = node_factory()
        if executor_factory is None:
            rclpy.spin(node)
        else:
            ex = executor_factory()
            ex.add_node(node)
            ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f"error: bad parameter: {exc}", file=sys.stderr)
        rc = 2
    except _user_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        rc = 2
    finally:
        _quiet_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _quiet_signals() -> None:
    """Shutting down: a second SIGINT/SIGTERM (e.g. from a launcher) must not reach rclpy's handler, whose
    guard condition is being destroyed (that crashes); ignore further signals while cleaning up."""
    import signal

    from rclpy.signals import uninstall_signal_handlers

    try:
        uninstall_signal_handlers()
    except Exception:
        pass
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread
            pass


def _user_errors() -> tuple[type[BaseException], ...]:
    out: list[type[BaseException]] = [FileNotFoundError]
    try:
        from ..learning.weights import WeightsError

        out.append(WeightsError)
    except ImportError:
        pass
    return tuple(out)


DOCS_BEGIN, DOCS_END = "<!-- params:begin -->\n", "<!-- params:end -->"


def update_docs_table(path) -> bool:
    """Rewrite the parameters table between the markers of ``path`` (docs/ros.md) → whether it changed."""
    from pathlib import Path

    path = Path(path)
    text = path.read_text()
    i, j = text.index(DOCS_BEGIN) + len(DOCS_BEGIN), text.index(DOCS_END)
    new = text[:i] + params_markdown_table() + text[j:]
    if new != text:
        path.write_text(new)
    return new != text


if __name__ == "__main__":  # python -m bathy_lc_ros.nodes.common: regenerate the table in docs/ros.md
    from pathlib import Path

    docs = Path(__file__).resolve().parents[2] / "docs" / "ros.md"
    print(f"{docs}: {'updated' if update_docs_table(docs) else 'up to date'}")

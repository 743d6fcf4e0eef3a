"""The submap builder node's logic without ROS: pings + DR → submaps, as `bathy-lc process` builds them."""
from __future__ import annotations

import bisect
import dataclasses
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np

from ..config.pipeline import PipelineConfig
from ..ingest.mission_bag import extrinsic_from_config
from ..ingest.health import InputHealth
from ..ingest.odometry import OdometryBuffer
from ..types import Ping, Submap
from .params import RosConfig
from .tf_static import TfStaticCache
from .validation import NS, BadMessage, check_odometry, check_ping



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
    :class:`~bathy_lc_ros.ingest.submaps.SubmapBuilder` in arrival order (a ping not after the previous one is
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
        # DR gaps / jumps / duplicate or backwards stamps and oversized pings: warned once each, counted as
        # input.<kind> in /diagnostics; kept across session resets
        self.health = InputHealth(cfg.input, streaming=True, seed=cfg.submaps.seed,
                                  warn=counters.warn)
        for kind in InputHealth.KINDS:
            counters.gauge(f"input.{kind}", lambda k=kind: self.health.anomalies[k].count)
        self._reset_state()
        self.id_offset = 0
        self.next_id = 0  # the id after the last submap returned
        self.no_wait = False  # shutting down: no more waiting for /tf_static

    def _reset_state(self) -> None:
        self.dr = DrBuffer(int(self.ros.dr_window_s * NS), int(self.cfg.input.dr_max_gap_s * NS))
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
            self.health.check_dr(np.array([stamp]), T[:3, 3][None])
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
            if empty is None:
                ping = dataclasses.replace(ping, points=self.health.check_ping(ping.stamp_ns, ping.points))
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
        from ..ingest.submaps import SubmapBuilder

        f = self.cfg.frames
        if frame == f.odom:
            self.georeferenced, T, src = True, np.eye(4), "georeferenced pings (odom frame)"
        else:
            T = self.tf.chain(f.base, frame)
            src = f"/tf_static {f.base} -> {frame}"
            if T is None:
                waited = 0.0 if self.first_ping_wall is None else self.clock() - self.first_ping_wall
                if self.tf_available and waited < self.ros.tf_static_wait_s and not self.no_wait:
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
                                  f"{self.cfg.input.dr_max_gap_s:g} s)")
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

    def finish(self) -> tuple[list[Submap], int]:
        """Shutdown: build from every ping DR covers, drop the pings still waiting for DR (counted ``no_dr``) and
        flush the partial submaps → (the submaps, pings dropped). Worker stopped; called from one thread."""
        self.no_wait = True
        out = self.step()
        dropped = 0
        with self.lock:
            while self.pending:
                ping, has_points = self.pending.popleft()
                if has_points:
                    dropped += 1
                    self.counters.bad("pings", "no_dr", f"ping at {ping.stamp_ns} ns: no DR after it at shutdown")
        return out + self.flush(), dropped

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

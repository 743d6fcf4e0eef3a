"""The back-end node's logic without ROS: submaps + loop closures (+ DR) → pose graph → corrected path."""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np

from ..config.pipeline import PipelineConfig
from ..types import LoopClosure, Submap, Trajectory
from ..products.viewer import closure_lines, closure_marker_array, map_mosaic, reduce_submap
from .params import RosConfig
from .sequencing import SubmapSequencer, push_submap
from .travel import TravelResolver
from .validation import NS, BadMessage, check_loop_closure, check_odometry, check_submap


STREAMS = ("submaps", "loop_closures", "odom")


class BackendCore:
    """Submaps + loop closures (+ DR) → iSAM2 pose graph → corrected path, submap poses, map → odom, and the
    visualisation outputs (closure markers, the corrected map cloud: :mod:`bathy_lc_ros.products.viewer`).

    Closures whose submaps have not arrived yet wait (at most ``ros.closure_wait``); a closure naming a
    submap id that can no longer arrive (below the newest one in the graph and absent) is rejected.

    Threads: subscription callbacks only :meth:`submit` decoded messages to an inbox (its own short lock);
    :meth:`step` (one worker thread) takes them in arrival order and runs the graph, so an iSAM2 update never
    blocks intake. Every other method belongs to the worker thread.
    """

    def __init__(self, cfg: PipelineConfig, ros: RosConfig, counters, clock=time.monotonic):
        from ..ingest.prior_map import load_prior_maps

        self.cfg, self.ros, self.counters = cfg, ros, counters
        self.prior_maps = load_prior_maps(cfg.prior_map.bags, cfg.topics)  # poses only; held fixed in every session
        self._prior_ids = {t.id for pm in self.prior_maps for t in pm.submaps}
        self.travel = TravelResolver(ros, clock)
        self.sequencer = SubmapSequencer(ros.reorder_window, ros.reorder_timeout_s, clock)
        self._inbox: deque[tuple[str, Any]] = deque()
        self._inbox_lock = threading.Lock()
        self._new_session()
        self._head = None

    # ---- intake from callbacks (any thread)
    def submit(self, stream: str, msg: Any) -> None:
        """Queue a decoded message of ``stream`` (submaps / loop_closures / odom) for :meth:`step`."""
        if stream not in STREAMS:
            raise ValueError(f"unknown stream {stream!r}")
        with self._inbox_lock:
            self._inbox.append((stream, msg))

    @property
    def inbox(self) -> int:
        return len(self._inbox)

    def _take_inbox(self) -> None:
        add = {"submaps": self.add_submap, "loop_closures": self.add_loop_closure, "odom": self.add_odometry}
        while True:
            with self._inbox_lock:
                if not self._inbox:
                    return
                stream, msg = self._inbox.popleft()
            try:
                add[stream](msg)
                if stream == "odom":
                    self.counters.inc("processed.odom")
            except BadMessage as exc:
                self.counters.bad(stream, exc.reason, exc.detail)

    def _new_session(self, why: str = "") -> None:
        """A fresh graph. ``why='back'`` (time went back): forget the DR trajectory, keep waiting closures (ids
        keep growing); ``why='restart'`` (the builder restarted, ids start again): keep the DR, drop the closures
        waiting for the old ids."""
        from ..backend import PoseGraph
        from ..backend.self_check import SelfCheckedGraph

        self.graph = PoseGraph(self.cfg.backend, self.cfg.drift)
        for pm in self.prior_maps:
            self.graph.add_prior_map(pm.submaps, self.cfg.prior_map, pm.dr, pm.closures)
        old = getattr(self, "self_check", None)
        self.self_check = SelfCheckedGraph(self.cfg.backend, self.cfg.submaps.radius_m)
        if old is not None and why == "restart":  # the grids of submaps still to come stay useful
            self.self_check.check.grids = old.check.grids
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
        self.self_check.add_submap(sm)  # a small height grid for the map self-check
        sm.points = reduce_submap(sm.points, self.cfg.viz)  # only for /slam/map_cloud (the graph needs poses)
        last = self.submaps[self.order[-1]].stamp_ns if self.order else None
        self.sequencer = push_submap(self.sequencer, sm, travelled, last)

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
        from ..ingest.prior_map import from_message_ids

        try:
            lc = from_message_ids(check_loop_closure(msg, self.cfg.frames.odom), self.prior_maps)
        except ValueError as exc:
            raise BadMessage("unknown_prior_map", str(exc)) from None
        if len(self.pending) >= self.ros.closure_wait:
            old = self.pending.popleft()
            self.counters.bad("loop_closures", "queue_overflow", f"closure {old.source_id}->{old.target_id} dropped: "
                                                                 f"{self.ros.closure_wait} wait for their submaps")
        self.pending.append(lc)

    @property
    def queued(self) -> int:
        return len(self.sequencer) + (self._head is not None)

    # ---- processing
    def step(self, force: bool = False) -> bool:
        """Take in the inbox, add the ready submaps and closures to the graph; True if the estimate changed.
        ``force`` (shutdown): no waiting for missing submap ids or for DR."""
        self._take_inbox()
        changed = False
        while True:
            if self._head is None:
                item = self.sequencer.pop(force=force)
                if item is None:
                    break
                sm, travelled, restart = item
                back = bool(self.order) and sm.stamp_ns <= self.submaps[self.order[-1]].stamp_ns
                if back:  # time went back (a new mission): travelled distances start afresh
                    self.travel.reset()
                renew = "back" if back else ("restart" if restart and self.order else "")
                self._head = (sm, travelled, renew)
            sm, travelled, renew = self._head
            if self.travel.resolve(sm, travelled, force=force) is None:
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
        changed, keep, added = False, deque(), []
        newest = self.order[-1] if self.order else -1
        while self.pending:
            lc = self.pending.popleft()
            prior = lc.target_id in self._prior_ids
            known = lc.source_id in self.submaps and (prior or lc.target_id in self.submaps)
            if not known and max(lc.source_id, -1 if prior else lc.target_id) > newest:
                keep.append(lc)  # wait for the submap
                continue
            if self.graph.add_loop_closure(lc):
                self.counters.inc("processed.loop_closures")
            else:
                pooled = self.graph.loop_closure(lc.source_id, lc.target_id)
                why = ("duplicate" if pooled is not None and pooled is not lc
                       else self.graph.closure_status().get((lc.source_id, lc.target_id), "invalid"))
                self.counters.bad("loop_closures", "rejected", f"closure {lc.source_id}->{lc.target_id} not in "
                                                               f"the pose graph ({why})")
            changes = self.graph.last_changes
            added += [p for p in changes.added if p not in added]
            changed |= bool(changes.added or changes.removed)
        self.pending = keep
        rolled = self.self_check.after_closures(self.graph, added)
        for pair in rolled:
            self.counters.bad("loop_closures", "map_inconsistent", f"closure {pair[0]}->{pair[1]} rolled back: the "
                                                                   f"corrected map was less consistent than DR")
        if changed or rolled:
            # PCM and the self-check may drop closures accepted earlier and let in ones held out: self.closures
            # follows the graph. TODO(outputs issue): nothing is published about a dropped closure yet.
            status = self.graph.closure_status()
            kept = {p for p, state in status.items() if state == "kept" and p[0] not in self._prior_ids}
            self.closures = [c for c in self.closures if (c.source_id, c.target_id) in kept]
            have = {(c.source_id, c.target_id) for c in self.closures}
            self.closures += [self.graph.loop_closure(*p) for p in sorted(kept - have)]
        return changed or bool(rolled)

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

    def closure_markers(self, stamp_ns: int):
        """/loop_closures/markers: every closure the graph was offered, at the current submap poses, by verdict."""
        poses = self.graph.optimized_poses() if self.order else {}
        lines = closure_lines(self.graph.closure_status(), {**self.graph.prior_poses(), **poses})
        return closure_marker_array(lines, stamp_ns, self.cfg.frames.map, self.cfg.viz)

    def map_cloud(self) -> np.ndarray:
        """/slam/map_cloud points: the submaps' reduced clouds through the current poses (bounded)."""
        poses = self.graph.optimized_poses() if self.order else {}
        pts, _ = map_mosaic({i: self.submaps[i].points for i in self.order}, poses, self.cfg.viz)
        return pts

    def latest_stamp(self) -> int:
        s = [self.dr_tail[0] if self.dr_tail is not None else self.dr_stamps[-1]] if self.dr_stamps else []
        if self.order:
            s.append(self.submaps[self.order[-1]].stamp_ns)
        return max(s) if s else 0

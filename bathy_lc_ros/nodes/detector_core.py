"""The detector node's logic without ROS: submaps in id order → loop closures."""
from __future__ import annotations

import time
from typing import Any

from ..config.pipeline import PipelineConfig
from ..types import LoopClosure, Submap
from .params import RosConfig
from .sequencing import SubmapSequencer, push_submap
from .travel import TravelResolver
from .validation import BadMessage, check_odometry, check_submap


class DetectorCore:
    """Submaps (in id order) → loop closures; the same detector and embedding as `bathy-lc process`.

    A submap stamped before the previous one (a new mission / a looped bag) starts a new detector session.
    """

    def __init__(self, cfg: PipelineConfig, ros: RosConfig, embed, counters, clock=time.monotonic):
        from ..detection.detector import REJECT_REASONS
        from ..ingest.prior_map import load_prior_maps, weights_sha256

        self.cfg, self.ros, self.embed, self.counters = cfg, ros, embed, counters
        learned = cfg.detection.matching.mode == "learned"
        self.prior_maps = load_prior_maps(cfg.prior_map.bags, cfg.topics,
                                          weights_sha256(cfg.embedding.weights) if learned else None)
        self.detector = self._make()  # embeds the prior submaps the bags did not cache features for (once)
        for reason in REJECT_REASONS:  # candidates rejected, by reason, on /diagnostics (this session)
            counters.gauge(f"rejected.{reason}", lambda r=reason: self.detector.stats.rejected.get(r, 0))
        self.sequencer = SubmapSequencer(ros.reorder_window, ros.reorder_timeout_s, clock)
        self.travel = TravelResolver(ros, clock)
        self._head: Submap | None = None
        self._head_travel: float | None = None
        self._last_stamp: int | None = None
        self._renew = False
        self.flushing = False  # shutting down: no waiting for missing ids or for DR

    def _make(self):
        from ..detection.detector import LoopClosureDetector

        det = LoopClosureDetector(self.cfg.detection, self.embed, self.cfg.drift, prior_map=self.cfg.prior_map)
        for pm in self.prior_maps:
            det.add_prior_map(pm)
        return det

    def add_submap(self, msg: Any) -> None:
        sm, travelled = check_submap(msg, self.cfg.frames.odom)
        self.sequencer = push_submap(self.sequencer, sm, travelled, self._last_stamp)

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
            item = self.sequencer.pop(force=self.flushing)
            if item is None:
                return None
            self._head, self._head_travel, restart = item
            if self._last_stamp is not None and self._head.stamp_ns <= self._last_stamp:
                self.travel.reset()  # time went back (a new mission): travelled distances start afresh
                self._renew = True
            elif restart:  # the builder restarted: same DR, new submap ids
                self._renew = True
        src = self.travel.resolve(self._head, self._head_travel, force=self.flushing)
        if src is None:
            return None
        sm, self._head = self._head, None
        self._last_stamp = sm.stamp_ns
        self.counters.set_info("travelled_source", src)
        if src == "centres":
            self.counters.flag("submaps", "travel_estimated", f"submap {sm.id}: no DR covers {sm.stamp_ns} ns after "
                              f"{self.ros.travel_wait_s} s; travelled distance estimated from submap centres")
        return sm

    def queued_ids(self) -> list[int]:
        """Ids of the submaps waiting (for the shutdown report)."""
        ids = sorted(h[0] for h in self.sequencer._heap)
        return ([self._head.id] if self._head is not None else []) + ids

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

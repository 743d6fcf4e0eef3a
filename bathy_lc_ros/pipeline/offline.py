"""Offline runner: mission bag -> submaps -> detection/registration -> iSAM2 -> output bag (+ report data).

The same core classes serve the ROS nodes; this module only glues them and writes results as they appear,
so an interrupted run still leaves a readable bag with every closure found so far.
"""
from __future__ import annotations

import logging
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..backend import PoseGraph
from ..backend.self_check import SelfCheckedGraph
from ..config.pipeline import PipelineConfig
from ..detection.detector import LoopClosureDetector
from ..io import messages as M
from ..io.bags import BagError, BagWriter
from ..io.typestore import LOOP_CLOSURE, SUBMAP, SUBMAP_FEATURES
from ..ingest.health import InputHealth
from ..ingest.mission_bag import (InputStats, first_ping_frame, iter_pings, no_submap_reason, open_mission, read_dr,
                                 read_extrinsic)
from ..ingest.odometry import OdometryBuffer
from ..ingest.prior_map import PriorMap, load_prior_maps, split_id, to_message_ids, weights_sha256
from ..ingest.submaps import SubmapBuilder
from ..types import LoopClosure, Submap, SubmapFeatures, Trajectory
from ..products.viewer import reduce_submap, write_viz
from .embed_ahead import EmbedAhead

log = logging.getLogger(__name__)


@dataclass
class PipelineResult:
    submaps: list[Submap] = field(default_factory=list)
    closures: list[LoopClosure] = field(default_factory=list)  # in the back-end's graph
    closures_rejected_by_backend: int = 0  # offered by the detector and not in the graph at the end
    closures_offered: int = 0
    written: set = field(default_factory=set)  # (source, target) pairs written to /loop_closures
    dr: Trajectory | None = None
    corrected: Trajectory | None = None
    submap_poses_map: dict[int, np.ndarray] = field(default_factory=dict)
    input_stats: InputStats = field(default_factory=InputStats)
    prior_maps: list[PriorMap] = field(default_factory=list)
    detector_stats: dict = field(default_factory=dict)
    backend_stats: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=lambda: defaultdict(float))
    interrupted: bool = False
    mission_duration_s: float = 0.0
    wall_time_s: float = 0.0


def default_embedder(cfg: PipelineConfig) -> Callable[[Submap], SubmapFeatures]:
    from ..learning.embed import SubmapEmbedder  # torch only when needed

    return SubmapEmbedder(weights_path=cfg.embedding.weights or None, device=cfg.embedding.device,
                          num_threads=cfg.embedding.num_threads)


def _embedded_by_worker(submap: Submap) -> SubmapFeatures:
    raise RuntimeError(f"submap {submap.id} reached the detector without features (they come from the worker)")


def _no_features(submap: Submap) -> None:
    return None  # detection.matching.mode none: the detector never asks for features


def decimate(traj: Trajectory, stride_s: float) -> Trajectory:
    if len(traj) == 0:
        return traj
    keep = [0]
    for i, s in enumerate(traj.stamps_ns[1:], start=1):
        if s - traj.stamps_ns[keep[-1]] >= stride_s * 1e9:
            keep.append(i)
    if keep[-1] != len(traj) - 1:
        keep.append(len(traj) - 1)
    return Trajectory(traj.stamps_ns[keep], traj.poses[keep])


class OfflinePipeline:
    """``run(input_bag, output_bag)``: the whole mission, results streamed into the output bag."""

    def __init__(self, cfg: PipelineConfig | None = None, embed: Callable[[Submap], SubmapFeatures] | None = None,
                 path_stride_s: float = 1.0):
        self.cfg = cfg or PipelineConfig()
        self.embed = embed
        self.path_stride_s = path_stride_s

    def run(self, input_bag: str | Path, output_bag: str | Path | None, *, storage: str = "mcap",
            progress: bool = True, on_closure: Callable[[LoopClosure], None] | None = None) -> PipelineResult:
        """``output_bag``: a path that does not exist yet (None: no bag). A mission that gives no submap is a
        BagError saying why (e.g. the ping and DR time spans do not overlap)."""
        cfg, res = self.cfg, PipelineResult()
        res.input_stats = InputStats(health=InputHealth(cfg.input, seed=cfg.submaps.seed))
        t_start = time.perf_counter()
        reader = open_mission(input_bag, cfg.topics)  # bad bags fail before anything starts
        learned = cfg.detection.matching.mode == "learned"
        self.weights_sha = weights_sha256(cfg.embedding.weights) if learned else ""
        try:
            res.prior_maps = load_prior_maps(cfg.prior_map.bags, cfg.topics, self.weights_sha if learned else None)
        except BaseException:
            reader.close()
            raise
        try:
            ahead, embed = self._start_embedding()
            try:
                return self._run(reader, output_bag, storage, progress, on_closure, res, t_start, embed, ahead)
            finally:
                ahead.close()
        finally:
            reader.close()

    def _start_embedding(self) -> tuple[EmbedAhead, Callable[[Submap], SubmapFeatures]]:
        ecfg = self.cfg.embedding
        if self.cfg.detection.matching.mode != "learned":  # no front-end: no network, submaps keep no features
            return EmbedAhead(_no_features, background=False), _no_features
        if self.embed is None and ecfg.worker == "process":  # the network lives in the worker process
            return EmbedAhead(None, worker_kwargs=dict(weights_path=ecfg.weights or None, device=ecfg.device,
                                                       num_threads=ecfg.num_threads),
                              num_workers=ecfg.num_workers), _embedded_by_worker
        embed = self.embed or default_embedder(self.cfg)
        return EmbedAhead(embed, background=ecfg.worker != "none"), embed

    def _run(self, reader, output_bag, storage, progress, on_closure, res, t_start, embed, ahead) -> PipelineResult:
        cfg = self.cfg
        t0 = time.perf_counter()  # DR is read while the embedding worker loads the network
        res.dr = read_dr(reader, cfg.topics, res.input_stats)
        health = res.input_stats.health
        health.warn_pending()  # the DR anomalies, complete now
        sonar_frame = first_ping_frame(reader, cfg.topics)
        georeferenced = sonar_frame == cfg.frames.odom
        T_base_sonar = read_extrinsic(reader, cfg.topics, cfg.frames, sonar_frame)
        dr_buf = OdometryBuffer.from_trajectory(res.dr.stamps_ns, res.dr.poses, max_age_ns=2**62,
                                                max_gap_ns=int(cfg.input.dr_max_gap_s * 1e9))
        res.timings_s["read_dr"] += time.perf_counter() - t0
        ahead.wait_ready()  # bad weights fail here, before the output bag exists
        _embed_prior_maps(res.prior_maps, ahead)
        writer = BagWriter(output_bag, storage).open() if output_bag else None
        try:
            builder = SubmapBuilder(cfg.submaps, T_base_sonar=T_base_sonar)
            detector = LoopClosureDetector(cfg.detection, embed, cfg.drift, prior_map=cfg.prior_map)
            graph = PoseGraph(cfg.backend, cfg.drift)
            for pm in res.prior_maps:
                detector.add_prior_map(pm)
                graph.add_prior_map(pm.submaps, cfg.prior_map, pm.dr, pm.closures)
            self.self_check = SelfCheckedGraph(cfg.backend, cfg.submaps.radius_m)
            n_pings = reader.message_count(cfg.topics.pings)
            bar = _progress(n_pings, progress)
            try:
                t_read = time.perf_counter()
                last_stamp = None
                for ping in iter_pings(reader, cfg.topics, res.input_stats):
                    bar.update(1)
                    if last_stamp is not None and ping.stamp_ns <= last_stamp:
                        res.input_stats.pings_bad += 1
                        res.input_stats.note(f"{cfg.topics.pings}: ping at {ping.stamp_ns} ns not after the "
                                             f"previous one; skipped")
                        continue
                    T_odom_base = dr_buf.pose_at(ping.stamp_ns)
                    if T_odom_base is None:
                        res.input_stats.pings_without_dr += 1
                        health.ping_without_dr(ping.stamp_ns)
                        continue
                    last_stamp = ping.stamp_ns
                    t1 = time.perf_counter()
                    res.timings_s["read_pings"] += t1 - t_read
                    sm = builder.add_ping(ping.stamp_ns, ping.points, T_odom_base, georeferenced=georeferenced)
                    res.timings_s["submaps"] += time.perf_counter() - t1
                    if sm is not None:
                        ahead.submit(sm)
                    for done in ahead.ready():
                        self._on_submap(done, detector, graph, writer, res, on_closure, bar)
                    t_read = time.perf_counter()
                st = res.input_stats
                health.warn_pending()
                if st.pings and st.pings_bad == st.pings:
                    raise BagError(f"{cfg.topics.pings}: none of the {st.pings} pings could be decoded "
                                   f"(first problem: {st.problems[0] if st.problems else 'unknown'})")
                t1 = time.perf_counter()
                rest = builder.flush()
                res.timings_s["submaps"] += time.perf_counter() - t1
                for sm in rest:
                    ahead.submit(sm)
                for done in ahead.drain():
                    self._on_submap(done, detector, graph, writer, res, on_closure, bar)
                if not res.submaps:
                    raise BagError(f"bag {reader.path}: unusable input, no submap: "
                                   + no_submap_reason(st, res.dr, cfg.topics.pings, cfg.submaps.min_points,
                                                      max((n for _, n in builder.skipped), default=None)))
            except KeyboardInterrupt:
                res.interrupted = True
                left = ahead.abandon()
                for sm in left:  # built but not matched yet: kept in the graph and the bag, no detection
                    self._record_submap(sm, graph, writer, res)
                log.warning("interrupted: writing the results found so far (%d newest submaps not matched)",
                            len(left))
            finally:
                bar.close()
                detector.stats.time_s["embed"] += ahead.time_s
                # in line: part of detection; in the background: overlaps the other stages (not in the wall sum)
                res.timings_s["detection" if cfg.embedding.worker == "none" else "embed_background"] += ahead.time_s
            self._finish(graph, detector, writer, res)
        finally:
            if writer is not None:
                writer.close()
        if len(res.dr):
            res.mission_duration_s = float(res.dr.stamps_ns[-1] - res.dr.stamps_ns[0]) / 1e9
        res.wall_time_s = time.perf_counter() - t_start
        return res

    def _record_submap(self, sm, graph, writer, res) -> None:
        t0 = time.perf_counter()
        graph.add_submap(sm.id, sm.stamp_ns, sm.T_odom_submap, travelled_m=sm.travelled_m)
        self.self_check.add_submap(sm)
        res.timings_s["backend"] += time.perf_counter() - t0
        res.submaps.append(sm)
        if writer is not None:
            writer.write(self.cfg.topics.submaps, sm.stamp_ns, M.submap_msg(sm, self.cfg.frames.odom), SUBMAP)
            if sm.features is not None:  # cached: this bag can serve as a prior map without the network
                writer.write(self.cfg.topics.submap_features, sm.stamp_ns,
                             M.submap_features_msg(sm.id, sm.stamp_ns, sm.features, self.weights_sha,
                                                   self.cfg.frames.odom), SUBMAP_FEATURES)

    def _on_submap(self, sm, detector, graph, writer, res, on_closure, bar) -> None:
        self._record_submap(sm, graph, writer, res)
        t0 = time.perf_counter()
        closures = detector.add_submap(sm)
        res.timings_s["detection"] += time.perf_counter() - t0
        if closures:
            t0 = time.perf_counter()
            added: list[tuple[int, int]] = []
            for lc in closures:
                res.closures_offered += 1
                graph.add_loop_closure(lc)
                added += [p for p in graph.last_changes.added if p not in added]
            self.self_check.after_closures(graph, added)
            res.timings_s["backend"] += time.perf_counter() - t0
            self._sync_closures(graph, writer, res, on_closure)
            write_viz(writer, self.cfg, graph, {}, sm.stamp_ns, cloud=False)  # the closures' verdicts changed
        bar.set_postfix(submaps=len(res.submaps), closures=len(res.closures))

    def _sync_closures(self, graph, writer, res, on_closure) -> None:
        """res.closures follows the closures in the graph (PCM and the self-check may drop earlier ones and let
        held-out ones in); a closure is written to the bag when it first enters the graph.
        TODO(outputs issue): a dropped closure's message stays in the bag (no retraction topic yet)."""
        kept = {p for p, state in graph.closure_status().items()
                if state == "kept" and split_id(p[0])[0] < 0}  # this mission's (not a prior map's own)
        res.closures = [c for c in res.closures if (c.source_id, c.target_id) in kept]
        have = {(c.source_id, c.target_id) for c in res.closures}
        for pair in sorted(kept - have, key=lambda p: (p[0], p[1])):
            joined = graph.loop_closure(*pair)
            res.closures.append(joined)
            if writer is not None and pair not in res.written:
                res.written.add(pair)
                writer.write(self.cfg.topics.loop_closures, joined.source_stamp_ns,
                             M.loop_closure_msg(to_message_ids(joined, res.prior_maps), self.cfg.frames.odom),
                             LOOP_CLOSURE)
            if on_closure is not None:
                on_closure(joined)
        res.closures_rejected_by_backend = res.closures_offered - len(res.closures)

    def _finish(self, graph, detector, writer, res) -> None:
        t0 = time.perf_counter()
        res.submap_poses_map = graph.optimized_poses() if res.submaps else {}
        res.corrected = graph.corrected_trajectory(res.dr) if res.submaps else res.dr
        res.timings_s["backend"] += time.perf_counter() - t0
        res.detector_stats = _as_dict(detector.stats)
        res.backend_stats = {**_as_dict(graph.stats), "self_check": dict(self.self_check.stats)}
        if writer is None or res.corrected is None or len(res.corrected) == 0:
            return
        path = decimate(res.corrected, self.path_stride_s)
        # one pose per submap centre at least: add the optimised submap poses' stamps
        stamp = int(path.stamps_ns[-1])
        writer.write(self.cfg.topics.path, stamp, M.path_msg(stamp, _merge_submap_poses(path, res),
                                                            self.cfg.frames.map), "nav_msgs/msg/Path")
        ids = sorted(res.submap_poses_map)
        writer.write(self.cfg.topics.submap_poses, stamp,
                     M.pose_array_msg(stamp, [res.submap_poses_map[i] for i in ids], self.cfg.frames.map),
                     "geometry_msgs/msg/PoseArray")
        write_viz(writer, self.cfg, graph, {sm.id: reduce_submap(sm.points, self.cfg.viz) for sm in res.submaps},
                  stamp, cloud=True)  # /loop_closures/markers + /slam/map_cloud of the final graph


def _embed_prior_maps(maps: list[PriorMap], ahead: EmbedAhead) -> None:
    """Features for the prior submaps their bag did not cache (other weights, an older bag), by the network."""
    todo = [sm for pm in maps for sm in pm.submaps if sm.features is None]
    if not todo or ahead.embed is _no_features:
        return
    log.info("embedding %d prior-map submaps without cached features", len(todo))
    for sm in todo:
        ahead.submit(sm)
    for _ in ahead.drain():
        pass


def _merge_submap_poses(path: Trajectory, res: PipelineResult) -> Trajectory:
    by_stamp = {int(s): T for s, T in zip(path.stamps_ns, path.poses)}
    for sm in res.submaps:
        if sm.id in res.submap_poses_map:
            by_stamp[int(sm.stamp_ns)] = res.submap_poses_map[sm.id]
    stamps = np.array(sorted(by_stamp), dtype=np.int64)
    return Trajectory(stamps, np.array([by_stamp[int(s)] for s in stamps]))


def _as_dict(stats) -> dict:
    if stats is None:
        return {}
    if isinstance(stats, dict):
        return dict(stats)
    if hasattr(stats, "_asdict"):
        return dict(stats._asdict())
    return dict(vars(stats))


def _progress(total: int, enabled: bool):
    from ..progress import progress_bar  # a tqdm bar on a terminal, a line every 5 % in a log

    return progress_bar(total=total, unit="ping", desc="process", enabled=enabled)

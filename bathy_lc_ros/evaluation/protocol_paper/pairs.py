"""The test set: target clouds along the revisit line, a first-pass source each (positives), and negatives."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ... import geometry as geo
from ...config.evaluation import EvaluationConfig
from ...types import Submap
from ..ground_truth import NEEDS_GT, GroundTruthError, Overlap, footprint_iou, overlap_fraction
from ..metrics import relative_pose_error, summarize
from .mission_data import MissionData
from .progress import progress_bar
from .revisit import revisit_pings

log = logging.getLogger(__name__)


@dataclass
class Cloud:
    id: int
    role: str  # 'target' (revisit line) or 'source' (first pass)
    centre: int  # ping index
    submap: Submap
    T_world: np.ndarray  # GT pose of base_link at the centre ping

    @property
    def world_points(self) -> np.ndarray:
        return geo.transform_points(self.T_world, self.submap.points.astype(float))


@dataclass
class Pair:
    index: int
    target: int  # cloud id (revisit line)
    source: int  # cloud id (first pass)
    positive: bool
    dr_distance_m: float
    gt_distance_m: float
    overlap: float  # GT overlap fraction (source points on the target)
    iou: float  # GT footprint IoU
    T_prior: np.ndarray  # DR T_target_source
    T_true: np.ndarray  # GT T_target_source


@dataclass
class TestSet:
    clouds: dict[int, Cloud]
    pairs: list[Pair]
    revisit_mask: np.ndarray
    revisit_source: str
    stats: dict

    @property
    def positives(self) -> list[Pair]:
        return [p for p in self.pairs if p.positive]

    @property
    def negatives(self) -> list[Pair]:
        return [p for p in self.pairs if not p.positive]


def build_test_set(data: MissionData, cfg: EvaluationConfig, progress: bool = False) -> TestSet:
    """Targets along the revisit line, one random nearby first-pass source each, and random negatives."""
    if not data.has_gt:
        raise GroundTruthError(f"{data.name}: " + NEEDS_GT.format(topic=cfg.pipeline.topics.gt_odom))
    pc, sc, oc = cfg.paper, cfg.pipeline.submaps, cfg.overlap
    rng = np.random.default_rng(pc.seed)
    rev, rev_src = revisit_pings(data, pc.revisit)
    stats: dict[str, Any] = {"revisit_pings": int(rev.sum()), "revisit_source": rev_src}
    if not rev.any():
        raise ValueError(f"{data.name}: no revisit pings found ({rev_src}); the paper protocol needs a revisit line")
    first_rev = int(np.argmax(rev))
    targets = np.flatnonzero(rev)[:: pc.target_every_pings]
    first_pass = ~rev[:first_rev]
    lines = [ln for ln in (data.sidecar or {}).get("lines") or [] if not ln.get("revisit")]
    if pc.sources_on_lines_only and lines:
        s = data.ping_stamps_ns[:first_rev]
        on = np.zeros(first_rev, dtype=bool)
        for ln in lines:
            on |= (s >= int(ln["first_ping_ns"])) & (s <= int(ln["last_ping_ns"]))
        first_pass &= on
        stats["source_pool_from"] = "sidecar survey lines"
    pool = np.flatnonzero(first_pass)[:: pc.source_every_pings]
    stats.update(target_centres=int(len(targets)), source_pool=int(len(pool)))
    if pc.max_positives and len(targets) > pc.max_positives:
        targets = targets[np.unique(np.linspace(0, len(targets) - 1, pc.max_positives).round().astype(int))]
    clouds: dict[int, Cloud] = {}
    by_centre: dict[tuple[str, int], int | None] = {}
    trees: dict[int, cKDTree] = {}

    def cloud(role: str, centre: int) -> Cloud | None:
        key = (role, int(centre))
        if key not in by_centre:
            sm = data.cut(centre, sc, len(clouds))
            if sm is None:
                by_centre[key] = None
            else:
                c = Cloud(sm.id, role, int(centre), sm, data.T_world_base[centre].copy())
                clouds[c.id] = c
                by_centre[key] = c.id
        cid = by_centre[key]
        return None if cid is None else clouds[cid]

    world: dict[int, np.ndarray] = {}

    def overlap(s: Cloud, t: Cloud) -> Overlap:
        for c in (s, t):
            if c.id not in world:
                world[c.id] = c.world_points
        if t.id not in trees:
            trees[t.id] = cKDTree(world[t.id])
        d = float(np.hypot(*(s.T_world[:2, 3] - t.T_world[:2, 3])))
        return Overlap(overlap_fraction(world[s.id], world[t.id], oc.distance_m, trees[t.id]),
                       footprint_iou(world[s.id], world[t.id], oc.cell_m), d)

    def pair(t: Cloud, s: Cloud, positive: bool, ov: Overlap) -> Pair:
        T_prior = geo.inv(t.submap.T_odom_submap) @ s.submap.T_odom_submap
        d_dr = float(np.hypot(*(s.submap.T_odom_submap[:2, 3] - t.submap.T_odom_submap[:2, 3])))
        return Pair(0, t.id, s.id, positive, d_dr, ov.gt_distance_m, ov.fraction,
                    ov.iou, T_prior, geo.inv(t.T_world) @ s.T_world)

    pool_dr = data.T_odom_base[pool, :2, 3]
    pool_gt = data.T_world_base[pool, :2, 3]
    pairs: list[Pair] = []
    n_sparse_t = n_nosrc = 0
    for c in progress_bar(targets, len(targets), "test set: positives", progress):
        t = cloud("target", int(c))
        if t is None:
            n_sparse_t += 1
            continue
        d = np.linalg.norm(pool_dr - data.T_odom_base[c, :2, 3], axis=1)
        sep = data.travelled_m[c] - data.travelled_m[pool]
        cand = pool[(d >= pc.min_centre_distance_m) & (d <= pc.max_centre_distance_m)
                    & (sep >= pc.min_travel_separation_m)]
        found = False
        for sc_i in rng.permutation(cand)[: pc.source_tries]:
            s = cloud("source", int(sc_i))
            if s is None:
                continue
            ov = overlap(s, t)
            if ov.fraction >= oc.positive_min_fraction:
                pairs.append(pair(t, s, True, ov))
                found = True
                break
        n_nosrc += not found
    positives = list(pairs)
    n_neg = int(round(pc.negative_ratio * len(positives)))
    used: set[tuple[int, int]] = set()
    src_ids = [p.source for p in positives]
    tgt_ids = [p.target for p in positives]
    attempts = 0
    bar = progress_bar(range(n_neg), n_neg, "test set: negatives", progress)
    for _ in bar:
        ok = False
        for _try in range(50):
            attempts += 1
            t = clouds[tgt_ids[int(rng.integers(len(tgt_ids)))]]
            # first among the existing source clouds ("among these point clouds"), then the first-pass pool
            options = [clouds[i] for i in rng.permutation(src_ids)
                       if np.hypot(*(clouds[i].T_world[:2, 3] - t.T_world[:2, 3])) >= pc.negative_min_gt_distance_m]
            s = next((o for o in options if (t.id, o.id) not in used), None)
            if s is None:
                far = pool[(np.linalg.norm(pool_gt - t.T_world[:2, 3], axis=1) >= pc.negative_min_gt_distance_m)
                           & (data.travelled_m[t.centre] - data.travelled_m[pool] >= pc.min_travel_separation_m)]
                if len(far) == 0:
                    continue
                s = cloud("source", int(rng.choice(far)))
                if s is None or (t.id, s.id) in used:
                    continue
            ov = overlap(s, t)
            used.add((t.id, s.id))
            if ov.fraction <= oc.negative_max_fraction:
                pairs.append(pair(t, s, False, ov))
                ok = True
                break
        if not ok:
            log.warning("could not find a negative pair with no overlap; %d negatives", len(pairs) - len(positives))
            break
    for i, p in enumerate(pairs):
        p.index = i
    stats.update(clouds=len(clouds), positives=len(positives), negatives=len(pairs) - len(positives),
                 targets_too_sparse=n_sparse_t, targets_without_source=n_nosrc, negative_attempts=attempts,
                 gt_distance_positive=summarize([p.gt_distance_m for p in positives]),
                 dr_distance_positive=summarize([p.dr_distance_m for p in positives]),
                 overlap_positive=summarize([p.overlap for p in positives]),
                 dr_error_positive_m=summarize([relative_pose_error(p.T_prior, p.T_true)[0] for p in positives]))
    if not positives:
        raise ValueError(f"{data.name}: no positive pairs (revisit pings: {int(rev.sum())}, targets: {len(targets)}, "
                         f"too sparse: {n_sparse_t}, no source within [{pc.min_centre_distance_m}, "
                         f"{pc.max_centre_distance_m}] m: {n_nosrc})")
    return TestSet(clouds, pairs, rev, rev_src, stats)

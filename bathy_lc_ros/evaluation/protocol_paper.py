"""The paper's test protocol (Tan et al. 2023, Sec. IV-A and IV-C) on a simulated mission with ground truth.

Test set: target clouds cropped every ``target_every_pings`` pings along the revisit line(s); for each, one
random source cloud from the first pass (centres every ``source_every_pings`` pings, before the first revisit
ping and at least ``min_travel_separation_m`` of DR travel before the target) whose DR centre lies
``[min, max]`` m away (paper: 20-70 m) → positive pairs (kept when the clouds truly overlap in GT); as many
random negative pairs with no GT overlap, drawn among these clouds first. Clouds are cut like submaps:
DR-georeferenced pings within ``submaps.window_m`` of DR travel of the centre ping, within ``submaps.radius_m``
(xy) of its DR position, downsampled to ``submaps.num_points`` with :func:`bathy_lc_ros.submaps.downsample`;
the cloud frame is the DR pose of base_link at the centre ping.

Methods: ``ours`` (embed each cloud once, match_features, accepted with >= min_matches; RANSAC + SVD coarse
(plain SVD on the best matches if RANSAC fails), then GICP), ``bow`` (Suresh et al. 2020: Harris 3D + SHOT +
BoW cosine similarity; SHOT mutual-NN matches for RANSAC + SVD, then GICP), ``fpfh`` (FPFH + open3d RANSAC,
then GICP), ``dr`` (no registration, the floor; its "GICP" column is GICP started from DR). Per method: the
confusion matrix, a PR curve over its score, over its true positives the average consistency RMS with DR
poses, after the method's coarse registration and after GICP, pose errors against GT, and runtimes per pair.
Registration runs on every positive pair (so methods can be compared over the same pairs, e.g. ours' true
positives as in the paper's Table III); a coarse result that rotates more than
``registration.max_rotation_from_prior_deg`` from DR is rejected like the detector does, and a failed
registration keeps the DR pose (status ``*_kept_dr``), GICP then starting from DR.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.spatial import cKDTree

from .. import geometry as geo
from ..config.evaluation import EvaluationConfig, RevisitConfig
from ..config.submaps import SubmapConfig
from ..detection.consistency import consistency_rms
from ..detection.matching import absolute_depths, match_features, mutual_nn
from ..detection.registration import coarse_align, gicp_align, rotation_angle_deg, svd_align
from ..submaps import downsample
from ..types import Submap, SubmapFeatures, Trajectory
from .ground_truth import GroundTruth, Overlap, overlap_fraction, footprint_iou, revisit_mask_from_gt
from .metrics import ConfusionMatrix, precision_recall_curve, relative_pose_error, summarize

log = logging.getLogger(__name__)

PAPER = {  # Tan et al. (2023), real data (Thwaites glacier, Hugin 3000 + EM 2040)
    "tp": 27, "fn": 96, "fp": 0, "tn": 123,
    "rms_dr_m": 3.6405, "rms_baseline_m": 3.2151, "rms_ours_m": 1.8861,
    "runtime_per_pair_s": 0.274, "runtime_hardware": "Nvidia GeForce RTX 2080 Ti",
    "bow_similarity_positive": 0.4712, "bow_similarity_negative": 0.4733,
    "clouds": 209, "positives": 123, "negatives": 123,
}


# ================================================================ mission data

@dataclass
class MissionData:
    """All pings of a mission, DR-georeferenced in odom, with DR (and optionally GT) poses at the ping stamps."""

    name: str
    ping_stamps_ns: np.ndarray  # (P,) int64
    T_odom_base: np.ndarray  # (P, 4, 4) DR at the pings
    travelled_m: np.ndarray  # (P,) DR travel at the pings (as the submap builder counts it)
    points_odom: np.ndarray  # (M, 3) float64, ping by ping
    offsets: np.ndarray  # (P + 1,) points of ping i: points_odom[offsets[i]:offsets[i + 1]]
    gt: GroundTruth | None = None
    T_world_base: np.ndarray | None = None  # (P, 4, 4) GT at the pings
    sidecar: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ping_stamps_ns)

    @property
    def has_gt(self) -> bool:
        return self.T_world_base is not None

    @classmethod
    def build(cls, name: str, dr: Trajectory, pings, T_base_sonar: np.ndarray, gt: Trajectory | None = None,
              sidecar: dict | None = None, odom_frame: str = "odom") -> "MissionData":
        """From a DR trajectory and pings (sonar frame, or odom frame when ``ping.frame_id == odom_frame``).

        Like the pipeline: pings not after the previous one, or outside the DR span / in a DR gap > 10 s, are
        dropped; DR is interpolated at the ping stamps (linear translation, slerp rotation).
        """
        from .ground_truth import interpolate_poses

        ds = np.asarray(dr.stamps_ns, dtype=np.int64)
        kept, last = [], None
        for p in pings:
            if last is not None and p.stamp_ns <= last:
                continue
            if not (ds[0] <= p.stamp_ns <= ds[-1]):
                continue
            k = int(np.searchsorted(ds, p.stamp_ns))
            if ds[k] != p.stamp_ns and ds[k] - ds[k - 1] > 10 * 10**9:
                continue
            last = p.stamp_ns
            kept.append(p)
        if not kept:
            raise ValueError(f"{name}: no pings with DR poses")
        stamps = np.array([p.stamp_ns for p in kept], dtype=np.int64)
        T_ob = interpolate_poses(dr, stamps, max_outside_ns=0)
        clouds = []
        for p, T in zip(kept, T_ob):
            pts = np.asarray(p.points, dtype=np.float64)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            clouds.append(geo.transform_points(T if p.frame_id == odom_frame else T @ T_base_sonar, pts))
        step = np.linalg.norm(np.diff(T_ob[:, :3, 3], axis=0), axis=1)
        counts = np.array([len(c) for c in clouds], dtype=np.int64)
        g = GroundTruth(gt) if gt is not None else None
        return cls(name, stamps, T_ob, np.concatenate([[0.0], np.cumsum(step)]),
                   np.concatenate(clouds) if counts.sum() else np.zeros((0, 3)),
                   np.concatenate([[0], np.cumsum(counts)]), g, g.at(stamps) if g is not None else None,
                   dict(sidecar or {}))

    @classmethod
    def from_bag(cls, path, pipeline_cfg, require_gt: bool = True, progress: bool = False) -> "MissionData":
        """Read a mission bag (input contract + /gt/odom). ``require_gt`` → GroundTruthError when it is missing."""
        from ..mission_input import InputStats, first_ping_frame, iter_pings, open_mission, read_extrinsic
        from .ground_truth import GroundTruthError, read_ground_truth, read_odometry

        path = Path(path)
        topics, frames = pipeline_cfg.topics, pipeline_cfg.frames
        reader = open_mission(path, topics)
        try:
            gt = None
            if require_gt or topics.gt_odom in reader.topics:
                try:
                    gt = read_ground_truth(reader, topics.gt_odom)
                except GroundTruthError:
                    if require_gt:
                        raise
            stats = InputStats()
            dr = read_odometry(reader, topics.dr_odom, hint="no usable DR odometry")  # = read_dr, vectorised
            frame = first_ping_frame(reader, topics)
            T_bs = read_extrinsic(reader, topics, frames, frame)
            pings = iter_pings(reader, topics, stats)
            if progress:
                from tqdm import tqdm
                pings = tqdm(pings, total=reader.message_count(topics.pings), desc=f"read {path.name}",
                             unit="ping", leave=False, dynamic_ncols=True)
            data = cls.build(path.name, dr, pings, T_bs, gt, load_sidecar(path), frames.odom)
        finally:
            reader.close()
        return data

    @classmethod
    def from_mission(cls, mission, name: str | None = None) -> "MissionData":
        """From an in-process :class:`bathy_lc_ros.sim.mission.Mission` (its revisit flags go in the sidecar)."""
        meta = dict(getattr(mission, "metadata", {}) or {})
        rev = np.asarray(getattr(mission, "is_revisit", np.zeros(0)), dtype=bool)
        if rev.size == len(mission.pings):
            meta["revisit_intervals_ns"] = _intervals(np.array([p.stamp_ns for p in mission.pings]), rev)
        return cls.build(name or f"{meta.get('preset', 'mission')}-seed{mission.seed}", mission.dr, mission.pings,
                         mission.T_base_sonar, mission.gt, meta)

    # ------------------------------------------------------------ clouds
    def cut(self, centre: int, cfg: SubmapConfig, cloud_id: int) -> Submap | None:
        """A cylindrical cloud centred on ping ``centre``, exactly like the submap builder; None if too sparse."""
        c = int(centre)
        tr = self.travelled_m
        lo = int(np.searchsorted(tr, tr[c] - cfg.window_m, side="left"))
        hi = int(np.searchsorted(tr, tr[c] + cfg.window_m, side="right"))
        pts = self.points_odom[self.offsets[lo]:self.offsets[hi]]
        xy = self.T_odom_base[c, :2, 3]
        pts = pts[np.sum((pts[:, :2] - xy) ** 2, axis=1) <= cfg.radius_m ** 2]
        if len(pts) < cfg.min_points or len(pts) < 16:
            return None
        stamp = int(self.ping_stamps_ns[c])
        rng = np.random.default_rng([cfg.seed, stamp % (2**63)])
        pts = downsample(pts, cfg, rng)
        T = self.T_odom_base[c].copy()
        nonempty = np.flatnonzero(np.diff(self.offsets[lo:hi + 1]) > 0) + lo
        return Submap(id=int(cloud_id), stamp_ns=stamp, T_odom_submap=T,
                      first_ping_stamp_ns=int(self.ping_stamps_ns[nonempty[0]]),
                      last_ping_stamp_ns=int(self.ping_stamps_ns[nonempty[-1]]),
                      points=geo.transform_points(geo.inv(T), pts).astype(np.float32), travelled_m=float(tr[c]))

    def across_track_reach_m(self) -> float:
        """Median over pings of the farthest return's xy distance from the vehicle (the swath half-width)."""
        P = len(self)
        if len(self.points_odom) == 0:
            return 0.0
        idx = np.repeat(np.arange(P), np.diff(self.offsets))
        d = np.linalg.norm(self.points_odom[:, :2] - self.T_odom_base[idx, :2, 3], axis=1)
        far = np.zeros(P)
        np.maximum.at(far, idx, d)
        return float(np.median(far[np.diff(self.offsets) > 0]))


def load_sidecar(bag_path) -> dict:
    """``BAG.mission.json`` next to the bag, or {} when there is none."""
    import json

    p = Path(bag_path)
    js = p.parent / f"{p.name}.mission.json"
    if not js.is_file():
        return {}
    try:
        return json.loads(js.read_text())
    except ValueError:
        log.warning("sidecar %s is not valid JSON; ignored", js)
        return {}


def _intervals(stamps: np.ndarray, mask: np.ndarray) -> list[list[int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [[int(stamps[a]), int(stamps[b - 1])] for a, b in zip(edges[::2], edges[1::2])]


# ================================================================ revisit pings

def revisit_pings(data: MissionData, cfg: RevisitConfig) -> tuple[np.ndarray, str]:
    """Mask (P,) of the pings on revisit lines and where it came from ('sidecar intervals', 'sidecar lines', 'gt')."""
    side = data.sidecar or {}
    if cfg.source in ("auto", "sidecar"):
        iv = side.get("revisit_intervals_ns") or (side.get("revisit") or {}).get("intervals_ns")
        if iv:
            s = data.ping_stamps_ns
            mask = np.zeros(len(s), dtype=bool)
            for a, b in iv:
                mask |= (s >= int(a)) & (s <= int(b))
            return mask, "sidecar revisit intervals"
        lines = (side.get("survey") or {}).get("revisit_lines")
        if lines and data.has_gt:
            return _mask_from_lines(data, lines, cfg), "sidecar revisit lines + GT"
        if cfg.source == "sidecar":
            raise ValueError(f"{data.name}: the sidecar names no revisit pings or lines (revisit.source=sidecar)")
    if not data.has_gt:
        raise ValueError(f"{data.name}: revisit pings need ground truth or a sidecar")
    half = cfg.swath_half_width_m
    if half <= 0:
        w = (side.get("survey") or {}).get("nominal_swath_width_m")
        half = float(w) / 2 if w else data.across_track_reach_m()
    mask = revisit_mask_from_gt(data.ping_stamps_ns, data.T_world_base, half, cfg.min_age_s,
                                cfg.min_heading_diff_deg, cfg.max_yaw_rate_deg_s, cfg.min_run_pings)
    return mask, f"GT (swath half-width {half:.0f} m, > {cfg.min_age_s:.0f} s earlier, > {cfg.min_heading_diff_deg:.0f} deg)"


def _mask_from_lines(data: MissionData, lines, cfg: RevisitConfig) -> np.ndarray:
    from .ground_truth import _drop_short_runs

    xy = data.T_world_base[:, :2, 3]
    yaw = np.arctan2(data.T_world_base[:, 1, 0], data.T_world_base[:, 0, 0])
    mask = np.zeros(len(xy), dtype=bool)
    for p, q in lines:
        p, q = np.asarray(p, dtype=float)[:2], np.asarray(q, dtype=float)[:2]
        u = q - p
        L = np.linalg.norm(u)
        if L <= 0:
            continue
        u /= L
        s = np.clip((xy - p) @ u, 0.0, L)
        d = np.linalg.norm(xy - (p + s[:, None] * u), axis=1)
        dh = np.abs(np.sin(yaw - math.atan2(u[1], u[0])))  # either direction along the line
        mask |= (d <= cfg.line_tolerance_m) & (dh <= math.sin(math.radians(cfg.heading_tolerance_deg)))
    return _drop_short_runs(mask, cfg.min_run_pings)


# ================================================================ test set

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


def _bar(it, total: int, desc: str, enabled: bool):
    if not enabled:
        return it
    from tqdm import tqdm
    return tqdm(it, total=total, desc=desc, dynamic_ncols=True, leave=False)


def build_test_set(data: MissionData, cfg: EvaluationConfig, progress: bool = False) -> TestSet:
    """Targets along the revisit line, one random nearby first-pass source each, and random negatives."""
    if not data.has_gt:
        from .ground_truth import NEEDS_GT, GroundTruthError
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
    for c in _bar(targets, len(targets), "test set: positives", progress):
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
    bar = _bar(range(n_neg), n_neg, "test set: negatives", progress)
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


# ================================================================ methods

@dataclass
class Detection:
    score: float
    accepted: bool
    data: Any = None


class Method:
    """One evaluated method: per-cloud features (cached), a pair score/decision, a coarse registration."""

    name = "method"
    detects = True
    score_name = "score"

    def features(self, cloud: Cloud) -> Any:
        return None

    def detect(self, s: Cloud, t: Cloud, fs, ft, pair: Pair) -> Detection:
        raise NotImplementedError

    def coarse(self, s: Cloud, t: Cloud, fs, ft, pair: Pair, det: Detection) -> tuple[np.ndarray | None, str]:
        raise NotImplementedError


class DrMethod(Method):
    name, detects, score_name = "dr", False, "-"

    def detect(self, s, t, fs, ft, pair):
        return Detection(float("nan"), False)

    def coarse(self, s, t, fs, ft, pair, det):
        return pair.T_prior, "dr"


class OursMethod(Method):
    """The learned front-end: embed each cloud once, match with the detector's settings, RANSAC + SVD."""

    name, score_name = "ours", "matches"

    def __init__(self, embed: Callable[[Submap], SubmapFeatures], cfg: EvaluationConfig):
        self.embed = embed
        self.det = cfg.pipeline.detection

    def features(self, cloud):
        f = self.embed(cloud.submap)
        return f if isinstance(f, SubmapFeatures) else SubmapFeatures(*f)

    def detect(self, s, t, fs, ft, pair):
        mc = self.det.matching
        m = match_features(fs, ft, s.submap.T_odom_submap, t.submap.T_odom_submap, mc.weight_quantile,
                           mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check)
        return Detection(float(m.num_matches), m.num_matches >= mc.min_matches, m)

    def coarse(self, s, t, fs, ft, pair, det):
        m = det.data
        if m.num_matches < 3:
            return None, "too_few_matches"
        Ps, Pt = fs.keypoints[m.source_idx].astype(float), ft.keypoints[m.target_idx].astype(float)
        rng = np.random.default_rng([self.det.seed, s.id, t.id])
        c = coarse_align(Ps, Pt, self.det.registration, rng)
        if c.T_target_source is not None:
            return c.T_target_source, "ransac_svd"
        k = min(self.det.registration.svd_max_matches, len(Ps))  # the paper's plain SVD on the best matches
        return svd_align(Ps[:k], Pt[:k]), "svd_fallback"


class BowMethod(Method):
    """Suresh et al. (2020): Harris 3D + SHOT, BoW cosine similarity; SHOT mutual-NN matches for registration."""

    name, score_name = "bow", "cosine similarity"

    def __init__(self, vocabulary, threshold: float, cfg: EvaluationConfig):
        self.voc, self.threshold, self.cfg = vocabulary, float(threshold), cfg

    def features(self, cloud):
        from .baselines.bow import cloud_features

        f = cloud_features(cloud.submap.points, self.cfg.harris, self.cfg.shot, _up(cloud.submap))
        return f, self.voc.histogram(f.descriptors)

    def detect(self, s, t, fs, ft, pair):
        from .metrics import cosine_similarity

        sim = cosine_similarity(fs[1], ft[1])
        return Detection(sim, sim >= self.threshold)

    def coarse(self, s, t, fs, ft, pair, det):
        bc, reg = self.cfg.bow, self.cfg.pipeline.detection.registration
        a, b = fs[0], ft[0]
        m = mutual_nn(a.descriptors, b.descriptors, bc.descriptor_max_distance, True)
        Ps, Pt = a.keypoints[m.source_idx].astype(float), b.keypoints[m.target_idx].astype(float)
        dz = np.abs(absolute_depths(Ps, s.submap.T_odom_submap) - absolute_depths(Pt, t.submap.T_odom_submap))
        Ps, Pt = Ps[dz <= bc.depth_gate_m], Pt[dz <= bc.depth_gate_m]
        if len(Ps) < bc.min_matches_for_registration:
            return None, "too_few_matches"
        rng = np.random.default_rng([bc.seed, s.id, t.id])
        c = coarse_align(Ps, Pt, replace(reg, ransac_iterations=bc.ransac_iterations), rng)
        return (c.T_target_source, "ransac_svd") if c.T_target_source is not None else (None, "ransac_failed")


class FpfhMethod(Method):
    name, score_name = "fpfh", "RANSAC inlier matches"

    def __init__(self, cfg: EvaluationConfig):
        self.cfg = cfg.fpfh

    def features(self, cloud):
        from .baselines.fpfh import fpfh_features

        return fpfh_features(cloud.submap.points, self.cfg, _up(cloud.submap))

    def detect(self, s, t, fs, ft, pair):
        from .baselines.fpfh import fpfh_register

        r = fpfh_register(fs, ft, self.cfg, pair.T_prior)
        return Detection(float(r.num_inliers), r.num_inliers >= self.cfg.min_inliers, r)

    def coarse(self, s, t, fs, ft, pair, det):
        T = det.data.T_target_source
        return (T, "ransac") if T is not None else (None, "ransac_failed")


def _up(sm: Submap) -> np.ndarray:
    """The odom up axis in the submap frame."""
    return np.asarray(sm.T_odom_submap)[2, :3]


# ================================================================ running

@dataclass
class PairOutcome:
    method: str
    pair: int
    positive: bool
    score: float
    detected: bool | None  # None: the method does not detect (dr)
    status: str = ""  # registration status
    rms_dr: float = float("nan")
    rms_coarse: float = float("nan")
    rms_fine: float = float("nan")
    rms_gt: float = float("nan")  # with the TRUE relative pose: the metric's floor (sampling, noise)
    err_dr: tuple[float, float] = (float("nan"), float("nan"))  # (m, deg) vs GT
    err_coarse: tuple[float, float] = (float("nan"), float("nan"))
    err_fine: tuple[float, float] = (float("nan"), float("nan"))
    gicp_converged: bool | None = None
    time_features_s: float = 0.0  # both clouds' features (each computed once; charged to every pair)
    time_detect_s: float = 0.0
    time_coarse_s: float = 0.0
    time_gicp_s: float = 0.0

    @property
    def registered(self) -> bool:
        """GICP ran and the registered clouds overlap (consistency defined)."""
        return bool(np.isfinite(self.rms_fine))


@dataclass
class PaperResult:
    test_set: TestSet
    outcomes: dict[str, list[PairOutcome]]
    feature_time_s: dict[str, dict[int, float]]
    summary: dict
    bow_info: dict = field(default_factory=dict)


def consistency_of(s: Submap, t: Submap, T_target_source: np.ndarray, cc) -> float:
    """Roman & Singh RMS of target + source placed by T_target_source, in the target's odom-aligned frame."""
    Pt = geo.transform_points(t.T_odom_submap, t.points.astype(float))
    Ps = geo.transform_points(t.T_odom_submap @ T_target_source, s.points.astype(float))
    return consistency_rms(Pt, Ps, cc.cell_m, cc.min_points_per_cell).rms


def make_methods(names, cfg: EvaluationConfig, embed=None, vocabulary=None, bow_threshold: float | None = None
                 ) -> list[Method]:
    out: list[Method] = []
    for n in names:
        if n == "dr":
            out.append(DrMethod())
        elif n == "ours":
            if embed is None:
                raise ValueError("method 'ours' needs an embed callable (network weights)")
            out.append(OursMethod(embed, cfg))
        elif n == "bow":
            if vocabulary is None:
                raise ValueError("method 'bow' needs a vocabulary trained on training missions")
            thr = bow_threshold if bow_threshold is not None else (cfg.bow.similarity_threshold or 0.5)
            out.append(BowMethod(vocabulary, thr, cfg))
        elif n == "fpfh":
            out.append(FpfhMethod(cfg))
        else:
            raise ValueError(f"unknown method {n!r}; choose from ours, bow, fpfh, dr")
    return out


def evaluate_pairs(ts: TestSet, methods: list[Method], cfg: EvaluationConfig, progress: bool = False
                   ) -> tuple[dict[str, list[PairOutcome]], dict[str, dict[int, float]]]:
    """Run every method over every pair: detection on all pairs, registration (coarse + GICP) on positives."""
    reg_cfg, cc = cfg.pipeline.detection.registration, cfg.pipeline.detection.consistency
    outcomes: dict[str, list[PairOutcome]] = {}
    ftimes: dict[str, dict[int, float]] = {}
    for meth in methods:
        feats: dict[int, Any] = {}
        ft: dict[int, float] = {}
        needed = sorted({p.source for p in ts.pairs} | {p.target for p in ts.pairs})
        if meth.detects or meth.name != "dr":
            for cid in _bar(needed, len(needed), f"{meth.name}: features", progress):
                t0 = time.perf_counter()
                feats[cid] = meth.features(ts.clouds[cid])
                ft[cid] = time.perf_counter() - t0
        res = []
        for p in _bar(ts.pairs, len(ts.pairs), f"{meth.name}: pairs", progress):
            s, t = ts.clouds[p.source], ts.clouds[p.target]
            fs, fT = feats.get(s.id), feats.get(t.id)
            t0 = time.perf_counter()
            det = meth.detect(s, t, fs, fT, p)
            o = PairOutcome(meth.name, p.index, p.positive, det.score, det.accepted if meth.detects else None,
                            time_features_s=ft.get(s.id, 0.0) + ft.get(t.id, 0.0),
                            time_detect_s=time.perf_counter() - t0)
            o.rms_dr = consistency_of(s.submap, t.submap, p.T_prior, cc)
            if p.positive:
                o.rms_gt = consistency_of(s.submap, t.submap, p.T_true, cc)
            o.err_dr = relative_pose_error(p.T_prior, p.T_true)
            if p.positive:
                t0 = time.perf_counter()
                T_c, o.status = meth.coarse(s, t, fs, fT, p, det)
                o.time_coarse_s = time.perf_counter() - t0
                if T_c is not None and rotation_angle_deg(T_c, p.T_prior) > reg_cfg.max_rotation_from_prior_deg:
                    T_c, o.status = None, "implausible_coarse"  # the detector's plausibility check, for all
                if T_c is None:  # registration failed: the DR pose is all the method leaves
                    T_c, o.status = p.T_prior, o.status + "_kept_dr"
                if T_c is not None:
                    o.rms_coarse = consistency_of(s.submap, t.submap, T_c, cc)
                    o.err_coarse = relative_pose_error(T_c, p.T_true)
                    t0 = time.perf_counter()
                    r = gicp_align(s.submap.points.astype(float), t.submap.points.astype(float), T_c, reg_cfg)
                    o.time_gicp_s = time.perf_counter() - t0
                    o.gicp_converged = bool(r.converged)
                    o.rms_fine = consistency_of(s.submap, t.submap, r.T_target_source, cc)
                    o.err_fine = relative_pose_error(r.T_target_source, p.T_true)
            res.append(o)
        outcomes[meth.name] = res
        ftimes[meth.name] = ft
    return outcomes, ftimes


def _reg_summary(os_: list[PairOutcome]) -> dict:
    return {
        "pairs": len(os_),
        "registration_failed": int(sum(o.status.endswith("_kept_dr") for o in os_)),
        "no_overlap_after": int(sum(not o.registered for o in os_ if o.status)),
        "rms_dr_m": summarize([o.rms_dr for o in os_]),
        "rms_coarse_m": summarize([o.rms_coarse for o in os_]),
        "rms_gicp_m": summarize([o.rms_fine for o in os_]),
        "rms_gt_m": summarize([o.rms_gt for o in os_]),
        "err_dr_m": summarize([o.err_dr[0] for o in os_]), "err_dr_deg": summarize([o.err_dr[1] for o in os_]),
        "err_coarse_m": summarize([o.err_coarse[0] for o in os_]),
        "err_coarse_deg": summarize([o.err_coarse[1] for o in os_]),
        "err_gicp_m": summarize([o.err_fine[0] for o in os_]),
        "err_gicp_deg": summarize([o.err_fine[1] for o in os_]),
    }


def summarize_outcomes(ts: TestSet, outcomes: dict[str, list[PairOutcome]], methods: list[Method],
                       ftimes: dict[str, dict[int, float]]) -> dict:
    by = {m.name: m for m in methods}
    out: dict[str, Any] = {"test_set": ts.stats, "methods": {}}
    ours_tp = {o.pair for o in outcomes.get("ours", []) if o.positive and o.detected}
    for name, os_ in outcomes.items():
        m = by[name]
        pos = [o for o in os_ if o.positive]
        d: dict[str, Any] = {"score": m.score_name, "detects": m.detects}
        if m.detects:
            cm = ConfusionMatrix.from_labels([o.positive for o in os_], [bool(o.detected) for o in os_])
            d["confusion"] = cm.as_dict()
            d["pr_curve"] = precision_recall_curve([o.score for o in os_], [o.positive for o in os_]).as_dict()
            tps = [o for o in pos if o.detected]
            d["true_positives"] = _reg_summary(tps)
            d["scores_positive"] = summarize([o.score for o in pos])
            d["scores_negative"] = summarize([o.score for o in os_ if not o.positive])
        else:
            tps = pos
        d["all_positives"] = _reg_summary(pos)
        d["ours_true_positives"] = _reg_summary([o for o in pos if o.pair in ours_tp]) if ours_tp else None
        statuses: dict[str, int] = {}
        for o in pos:
            statuses[o.status] = statuses.get(o.status, 0) + 1
        d["registration_status"] = statuses
        ft = list(ftimes.get(name, {}).values())
        d["time"] = {
            "features_per_cloud_s": summarize(ft),
            "detect_per_pair_s": summarize([o.time_features_s + o.time_detect_s for o in os_]),
            "match_only_per_pair_s": summarize([o.time_detect_s for o in os_]),
            "coarse_per_pair_s": summarize([o.time_coarse_s for o in pos if o.status]),
            "gicp_per_pair_s": summarize([o.time_gicp_s for o in pos if o.registered]),
        }
        out["methods"][name] = d
    return out


def run_paper_protocol(data: MissionData, cfg: EvaluationConfig, methods=("ours", "bow", "fpfh", "dr"),
                       embed=None, vocabulary=None, bow_threshold: float | None = None, progress: bool = False,
                       test_set: TestSet | None = None, bow_info: dict | None = None) -> PaperResult:
    """Build the test set (unless given) and evaluate the methods on it."""
    ts = test_set or build_test_set(data, cfg, progress)
    ms = make_methods(methods, cfg, embed, vocabulary, bow_threshold)
    outcomes, ftimes = evaluate_pairs(ts, ms, cfg, progress)
    summary = summarize_outcomes(ts, outcomes, ms, ftimes)
    summary["mission"] = data.name
    info = dict(bow_info or {})
    if any(m.name == "bow" for m in ms):
        info["threshold"] = next(m.threshold for m in ms if m.name == "bow")
        summary["bow"] = info
    return PaperResult(ts, outcomes, ftimes, summary, info)


# ================================================================ BoW training (training missions only)

def training_clouds(data: MissionData, cfg: EvaluationConfig, rng: np.random.Generator, first_id: int = 0
                    ) -> list[Submap]:
    """Clouds cut from a training mission in pairs: a random centre and a partner 20-70 m away (DR)."""
    pc, sc = cfg.paper, cfg.pipeline.submaps
    n = cfg.bow.training_clouds_per_mission
    xy = data.T_odom_base[:, :2, 3]
    out: list[Submap] = []
    tries = 0
    while len(out) < n and tries < 20 * n:
        tries += 1
        c = int(rng.integers(len(data)))
        a = data.cut(c, sc, first_id + len(out))
        if a is None:
            continue
        d = np.linalg.norm(xy - xy[c], axis=1)
        cand = np.flatnonzero((d >= pc.min_centre_distance_m) & (d <= pc.max_centre_distance_m))
        if len(cand) == 0:
            continue
        b = data.cut(int(rng.choice(cand)), sc, first_id + len(out) + 1)
        if b is None:
            continue
        out += [a, b]
    return out[:n + (n % 2)]


def train_bow(missions: list[MissionData], cfg: EvaluationConfig, progress: bool = False):
    """Vocabulary (+ similarity threshold calibrated on DR-labelled training pairs when configured 0).

    → (Vocabulary, threshold, info). Pairs are labelled from DR like the paper's training data: positive when the
    centres lie [min, max] m apart, negative beyond twice the submap radius.
    """
    from .baselines.bow import calibrate_threshold, cloud_features, train_vocabulary
    from .metrics import cosine_similarity

    rng = np.random.default_rng(cfg.bow.seed)
    clouds: list[Submap] = []
    for data in missions:
        clouds += training_clouds(data, cfg, rng, len(clouds))
    if len(clouds) < 2:
        raise ValueError("BoW training: too few clouds could be cut from the training missions")
    feats = [cloud_features(c.points, cfg.harris, cfg.shot, _up(c))
             for c in _bar(clouds, len(clouds), "bow: training features", progress)]
    voc = train_vocabulary([f.descriptors for f in feats], cfg.bow.vocabulary_size, cfg.bow.kmeans_iterations,
                           cfg.bow.seed, cfg.bow.tfidf, info={"missions": [m.name for m in missions]})
    hists = [voc.histogram(f.descriptors) for f in feats]
    sims, labels = [], []
    xy = np.array([c.T_odom_submap[:2, 3] for c in clouds])
    for i in range(len(clouds)):
        for j in range(i + 1, len(clouds)):
            d = float(np.linalg.norm(xy[i] - xy[j]))
            if cfg.paper.min_centre_distance_m <= d <= cfg.paper.max_centre_distance_m:
                labels.append(True)
            elif d > 2 * cfg.pipeline.submaps.radius_m:
                labels.append(False)
            else:
                continue
            sims.append(cosine_similarity(hists[i], hists[j]))
    thr = cfg.bow.similarity_threshold or calibrate_threshold(sims, labels)
    y = np.asarray(labels, dtype=bool)
    s = np.asarray(sims)
    info = {"training_missions": [m.name for m in missions], "training_clouds": len(clouds),
            "training_descriptors": int(voc.info.get("num_descriptors", 0)), "vocabulary_size": voc.size,
            "threshold": float(thr), "threshold_calibrated": cfg.bow.similarity_threshold == 0,
            "training_pairs_positive": int(y.sum()), "training_pairs_negative": int((~y).sum()),
            "training_similarity_positive": summarize(s[y]) if y.any() else None,
            "training_similarity_negative": summarize(s[~y]) if (~y).any() else None}
    return voc, float(thr), info


def simulated_training_missions(sidecar: dict, cfg: EvaluationConfig, progress: bool = False
                                ) -> list[MissionData]:
    """Simulate ``bow.num_training_missions`` missions of the evaluation mission's design with other seeds."""
    from ..config.base import from_dict
    from ..config.sim import SimConfig
    from ..sim.mission import simulate_mission

    if "config" not in sidecar:
        raise ValueError("no sidecar config to simulate BoW training missions from; pass --bow-training BAG")
    sim_cfg = from_dict(SimConfig, sidecar["config"])
    seed = int(sidecar.get("seed", 0))
    out = []
    for i in range(cfg.bow.num_training_missions):
        s = seed + cfg.bow.training_seed_offset + i
        if s == seed:
            raise ValueError("a BoW training seed equals the evaluation seed")
        log.info("simulating BoW training mission %s seed %d", sim_cfg.name, s)
        out.append(MissionData.from_mission(simulate_mission(sim_cfg, s, progress=progress),
                                            name=f"{sim_cfg.name}-seed{s} (simulated for BoW training)"))
    return out


def check_training_missions(eval_data: MissionData, eval_path, training_paths) -> None:
    """Refuse a BoW training bag that is the evaluation mission (same path, or same preset + seed + config)."""
    ev = Path(eval_path).resolve() if eval_path else None
    ekey = _mission_key(eval_data.sidecar)
    for p in training_paths:
        if ev is not None and Path(p).resolve() == ev:
            raise ValueError(f"--bow-training {p} is the evaluation mission; train on other missions (other seeds)")
        if ekey is not None and _mission_key(load_sidecar(p)) == ekey:
            raise ValueError(f"--bow-training {p} is the same simulated mission as the evaluation bag "
                             f"(preset/seed/config); train on other seeds")


def _mission_key(side: dict):
    if not side or "seed" not in side:
        return None
    import json
    return (side.get("preset"), int(side["seed"]), json.dumps(side.get("config"), sort_keys=True))

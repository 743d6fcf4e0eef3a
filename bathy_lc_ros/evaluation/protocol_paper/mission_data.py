"""A mission's pings and poses in memory (from a bag or a simulation), and clouds cut from them like submaps."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import geometry as geo
from ...config.submaps import SubmapConfig
from ...ingest.submaps import downsample
from ...types import Submap, Trajectory
from ..ground_truth import GroundTruth, GroundTruthError, interpolate_poses, read_ground_truth, read_odometry

log = logging.getLogger(__name__)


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
    def from_bag(cls, path, pipeline_cfg, require_gt: bool = True, progress: bool = False,
                 gt: Trajectory | None = None) -> "MissionData":
        """Read a mission bag (input contract + /gt/odom). ``require_gt`` → GroundTruthError when it is missing.
        ``gt``: ground truth from elsewhere (a trajectory file); /gt/odom is then not read."""
        from ...ingest.mission_bag import InputStats, first_ping_frame, iter_pings, open_mission, read_extrinsic

        path = Path(path)
        topics, frames = pipeline_cfg.topics, pipeline_cfg.frames
        reader = open_mission(path, topics)
        try:
            if gt is None and (require_gt or topics.gt_odom in reader.topics):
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
                from .progress import progress_bar
                pings = progress_bar(pings, reader.message_count(topics.pings), f"read {path.name}", True)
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

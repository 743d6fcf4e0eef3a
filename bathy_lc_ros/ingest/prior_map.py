"""Prior maps: the submaps of earlier missions' output bags, at their corrected poses, with their cached features.

A prior submap gets the internal id ``PRIOR_ID_BASE * (map index + 1) + its id``, disjoint from this mission's
(uint32) ids, so the detector and the pose graph hold both under one id space; messages carry the prior's own
id and the map's name (``LoopClosure.target_map``).
"""
from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config.prior_map import PriorMapConfig
from ..config.topics import TopicsConfig
from ..io import messages as M
from ..io.bags import BagError, BagReader
from ..io.pointcloud2 import PointCloud2Error
from ..types import LoopClosure, Submap

log = logging.getLogger(__name__)

PRIOR_ID_BASE = 1 << 32
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "default_weights.safetensors"


class PriorMapError(BagError):
    """A prior map is missing, unreadable, or not an output bag with submaps and corrected poses."""


def prior_id(map_index: int, submap_id: int) -> int:
    return PRIOR_ID_BASE * (int(map_index) + 1) + int(submap_id)


def split_id(internal_id: int) -> tuple[int, int]:
    """→ (map index, or -1 for this mission; the submap's own id)."""
    return int(internal_id) // PRIOR_ID_BASE - 1, int(internal_id) % PRIOR_ID_BASE


def weights_sha256(path: str | Path | None) -> str:
    """Identity of the network weights (empty path: the shipped ones) that features were computed with."""
    p = Path(path) if path else DEFAULT_WEIGHTS
    return hashlib.sha256(p.read_bytes()).hexdigest()


@dataclass
class PriorMap:
    name: str  # what closures onto it carry in target_map
    path: Path
    index: int
    submaps: list[Submap]  # internal ids; T_odom_submap = the corrected T_map_submap of the prior mission
    features_cached: int = 0  # submaps whose features came from the bag (the same weights)
    own_ids: dict[int, int] = field(default_factory=dict)  # internal id -> the prior's own id
    dr: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # internal id -> (DR pose, travelled_m)
    closures: list[LoopClosure] = field(default_factory=list)  # its own closures (internal ids), in bag order


def load_prior_maps(paths, topics: TopicsConfig | None = None, weights_sha: str | None = None) -> list[PriorMap]:
    """Read every prior map before anything runs; PriorMapError naming the bag and the problem. Features are
    attached where the bag cached them with weights ``weights_sha`` (None: features not wanted)."""
    topics = topics or TopicsConfig()
    out: list[PriorMap] = []
    names: set[str] = set()
    for i, p in enumerate(paths):
        p = Path(p)
        name = p.name or str(p)
        k = 2
        while name in names:  # two maps called `processed`: processed, processed-2
            name, k = f"{p.name}-{k}", k + 1
        names.add(name)
        out.append(_load(p, i, name, topics, weights_sha))
    return out


def _load(path: Path, index: int, name: str, topics: TopicsConfig, weights_sha: str | None) -> PriorMap:
    if not path.exists():
        raise PriorMapError(f"prior map not found: {path}")
    try:
        reader = BagReader(path)
    except BagError as exc:
        raise PriorMapError(f"prior map {path}: {exc}") from None
    with reader:
        have = reader.topics
        for topic in (topics.submaps, topics.submap_poses):
            if topic not in have:
                raise PriorMapError(f"prior map {path}: no {topic} topic; a prior map is an output bag of "
                                    f"`bathy-lc process` (has: {', '.join(sorted(have)) or 'nothing'})")
        try:
            submaps = [M.submap_from_msg(m.msg, f"prior map {path} {topics.submaps} #{m.index}")
                       for m in reader.messages([topics.submaps])]
            poses = [m.msg for m in reader.messages([topics.submap_poses])]
            own_closures = ([M.loop_closure_from_msg(m.msg) for m in reader.messages([topics.loop_closures])]
                            if topics.loop_closures in have else [])
            feats = {}
            if weights_sha is not None and topics.submap_features in have:
                for m in reader.messages([topics.submap_features]):
                    sid, sha, f = M.submap_features_from_msg(m.msg, f"prior map {path} {topics.submap_features}")
                    if sha == weights_sha:
                        feats[sid] = f
        except (BagError, PointCloud2Error) as exc:
            raise PriorMapError(f"prior map {path}: {exc}") from None
    if not submaps:
        raise PriorMapError(f"prior map {path} has no submaps on {topics.submaps}")
    ids = sorted(sm.id for sm in submaps)
    if len(set(ids)) != len(ids):
        raise PriorMapError(f"prior map {path}: duplicate submap ids on {topics.submaps}")
    if not poses or len(poses[-1].poses) != len(ids):
        raise PriorMapError(f"prior map {path}: {topics.submap_poses} must hold one corrected pose per submap "
                            f"({len(ids)}), has {len(poses[-1].poses) if poses else 'no message'}")
    T_map = {sid: M.T_from_pose_msg(p) for sid, p in zip(ids, poses[-1].poses)}  # written in id order
    pm = PriorMap(name, path, index, [])
    for sm in sorted(submaps, key=lambda s: s.id):
        iid = prior_id(index, sm.id)
        pm.dr[iid] = (sm.T_odom_submap, float(sm.travelled_m))
        sm.T_odom_submap = T_map[sm.id]
        pm.own_ids[iid] = sm.id
        sm.id = iid
        sm.features = feats.get(pm.own_ids[iid])
        pm.features_cached += sm.features is not None
        pm.submaps.append(sm)
    seen = set()
    for lc in own_closures:  # within that mission (not onto its own prior maps), first of a pair
        key = frozenset((lc.source_id, lc.target_id))
        if lc.target_map or key in seen or lc.source_id not in T_map or lc.target_id not in T_map:
            continue
        seen.add(key)
        pm.closures.append(replace(lc, source_id=prior_id(index, lc.source_id), target_id=prior_id(index, lc.target_id)))
    log.info("prior map %s (%s): %d submaps, %d with cached features, %d closures", name, path, len(pm.submaps),
             pm.features_cached, len(pm.closures))
    return pm


def offset_covariance(cfg: PriorMapConfig) -> np.ndarray:
    """(6, 6) covariance (x y z rx ry rz, world frame, left perturbation) of the unknown offset between this
    mission's odom frame and the prior maps' frame."""
    s = max(cfg.offset_m / 2.0, 0.05)
    return np.diag([s * s, s * s, cfg.depth_sigma_m ** 2 + 1e-4, 1e-6, 1e-6, np.radians(cfg.yaw_sigma_deg) ** 2 + 1e-8])


def to_message_ids(lc: LoopClosure, maps: list[PriorMap]) -> LoopClosure:
    """A closure with internal ids → what a message carries (the prior's own id and the map name)."""
    k, own = split_id(lc.target_id)
    if k < 0:
        return lc
    return replace(lc, target_id=own, target_map=maps[k].name)


def from_message_ids(lc: LoopClosure, maps: list[PriorMap]) -> LoopClosure:
    """Inverse of :func:`to_message_ids`; ValueError for a map this process does not hold."""
    if not lc.target_map:
        return lc
    for pm in maps:
        if pm.name == lc.target_map:
            return replace(lc, target_id=prior_id(pm.index, lc.target_id))
    raise ValueError(f"closure {lc.source_id} -> {lc.target_id} is onto prior map {lc.target_map!r}, which this "
                     f"node does not hold (prior_map.bags: {[pm.name for pm in maps] or 'none'})")

"""Training pairs from a georeferenced survey cloud (paper Sec. IV-B) + a torch Dataset with augmentation.

Clouds: cylinders of radius R around random track positions (+ jitter), random presample then FPS to N,
demeaned; the absolute centroid and cylinder centre are kept as labels. Positive pairs: IoU of the clouds'
xy discs-with-data (occupied grid cells) in [iou_min, iou_max]; negatives: no shared cell.
Train/validation split by area: the track's extent along ``split_axis`` is cut at 1 − val_fraction; training
centres lie ≥ R below the cut and validation centres ≥ R above it, so no validation cloud overlaps a
training cloud. ``save_pairs``/``load_pairs`` cache everything in one npz (generate once, train many epochs).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..config.base import to_dict
from ..config.learning import DatasetConfig, ModelConfig, TrainConfig
from . import ops
from .triplets import sample_triplets


class Cloud(NamedTuple):
    id: int
    points: np.ndarray  # (N, 3) float32, demeaned (world axes)
    centroid: np.ndarray  # (3,) float64 absolute
    centre_xy: np.ndarray  # (2,) float64 absolute cylinder centre


class CloudPair(NamedTuple):
    source: Cloud
    target: Cloud
    iou: float
    positive: bool


class SplitPairs(NamedTuple):
    train: list[CloudPair]
    val: list[CloudPair]


def _check_inputs(points_world: np.ndarray, ping_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(points_world, dtype=np.float64)
    T = np.asarray(ping_xy, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ValueError(f"points_world must be (M, 3), got {P.shape}")
    if T.ndim != 2 or T.shape[1] != 2 or len(T) == 0:
        raise ValueError(f"ping_xy must be (P, 2), got {T.shape}")
    if not (np.isfinite(P).all() and np.isfinite(T).all()):
        raise ValueError("points_world / ping_xy contain NaN/inf")
    return P, T


def split_bounds(ping_xy: np.ndarray, cfg: DatasetConfig) -> dict[str, tuple[float, float]]:
    """Allowed centre coordinate ranges along split_axis for 'train' and 'val'."""
    a = np.asarray(ping_xy)[:, 0 if cfg.split_axis == "x" else 1]
    cut = a.min() + (1.0 - cfg.val_fraction) * (a.max() - a.min())
    R = cfg.cloud_radius_m
    return {"train": (-np.inf, cut - R), "val": (cut + R, np.inf), "all": (-np.inf, np.inf)}


def _downsample(raw: list[np.ndarray], cfg: DatasetConfig, rng: np.random.Generator) -> list[np.ndarray]:
    n, pre = cfg.points_per_cloud, cfg.presample_points
    if cfg.downsample == "random":
        return [r[rng.choice(len(r), n, replace=False)] for r in raw]
    pre = max(pre, n)
    batch = []
    for r in raw:  # presample to exactly `pre` (pad with duplicates: FPS takes them last)
        idx = rng.choice(len(r), min(pre, len(r)), replace=False)
        if len(idx) < pre:
            idx = np.concatenate([idx, rng.choice(len(r), pre - len(idx))])
        batch.append(r[idx])
    out = []
    for b0 in range(0, len(batch), 16):  # batched FPS amortises the per-iteration overhead
        x = torch.from_numpy(np.stack(batch[b0:b0 + 16]))
        mean = x.mean(1, keepdim=True)
        sel = ops.farthest_point_sample((x - mean).float(), n, start_idx=0)
        out += [batch[b0 + i][sel[i].numpy()] for i in range(len(sel))]
    return out


def crop_clouds(points_world: np.ndarray, ping_xy: np.ndarray, n_clouds: int, cfg: DatasetConfig,
                rng: np.random.Generator, split: str = "all", first_id: int = 0) -> tuple[list[Cloud], list[np.ndarray]]:
    """Random cylinder clouds with centres in ``split``'s area → (clouds, occupied-cell keys per cloud)."""
    P, T = _check_inputs(points_world, ping_xy)
    ax = 0 if cfg.split_axis == "x" else 1
    lo, hi = split_bounds(T, cfg)[split]
    tracks = T[(T[:, ax] > lo - cfg.centre_jitter_m) & (T[:, ax] < hi + cfg.centre_jitter_m)]
    if len(tracks) == 0:
        raise ValueError(f"no track positions in the {split!r} area (survey too short along {cfg.split_axis} for "
                         f"val_fraction={cfg.val_fraction}, R={cfg.cloud_radius_m})")
    tree = cKDTree(P[:, :2])
    R, raws, centres = cfg.cloud_radius_m, [], []
    for _ in range(50 * n_clouds):
        if len(raws) == n_clouds:
            break
        r, a = cfg.centre_jitter_m * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        c = tracks[rng.integers(len(tracks))] + r * np.array([np.cos(a), np.sin(a)])
        if not lo < c[ax] < hi:
            continue
        idx = tree.query_ball_point(c, R)
        if len(idx) < max(cfg.min_raw_points, cfg.points_per_cloud):
            continue
        raws.append(P[idx])
        centres.append(c)
    if len(raws) < n_clouds:
        raise ValueError(f"only {len(raws)}/{n_clouds} {split} clouds with >= {cfg.min_raw_points} points found")
    cells = [np.unique(_cell_keys(r[:, :2], cfg.iou_cell_m)) for r in raws]
    clouds = []
    for i, (pts, c) in enumerate(zip(_downsample(raws, cfg, rng), centres)):
        m = pts.mean(0)
        clouds.append(Cloud(first_id + i, (pts - m).astype(np.float32), m, np.asarray(c, dtype=np.float64)))
    return clouds, cells


def _cell_keys(xy: np.ndarray, cell: float) -> np.ndarray:
    ij = np.floor(xy / cell).astype(np.int64) + (1 << 30)
    return ij[:, 0] << 32 | ij[:, 1]


def iou_cells(a: np.ndarray, b: np.ndarray) -> float:
    inter = len(np.intersect1d(a, b, assume_unique=True))
    return inter / float(len(a) + len(b) - inter)


def pair_clouds(clouds: list[Cloud], cells: list[np.ndarray], cfg: DatasetConfig, max_pairs: int,
                rng: np.random.Generator) -> list[CloudPair]:
    """Positive pairs (IoU in range, at most max_pairs, random source/target order) + negative pairs."""
    if len(clouds) < 2:
        return []
    C = np.stack([c.centre_xy for c in clouds])
    close = np.array(sorted(cKDTree(C).query_pairs(2 * cfg.cloud_radius_m)), dtype=np.int64).reshape(-1, 2)
    close = close[rng.permutation(len(close))]
    pos = []
    for i, j in close:
        if len(pos) >= max_pairs:
            break
        iou = iou_cells(cells[i], cells[j])
        if cfg.iou_min <= iou <= cfg.iou_max:
            s, t = (i, j) if rng.uniform() < 0.5 else (j, i)
            pos.append(CloudPair(clouds[s], clouds[t], iou, True))
    neg, want = [], int(round(cfg.negative_pairs_per_positive * len(pos)))
    for _ in range(50 * want):
        if len(neg) >= want:
            break
        i, j = rng.choice(len(clouds), 2, replace=False)
        if np.linalg.norm(C[i] - C[j]) > 2 * cfg.cloud_radius_m or iou_cells(cells[i], cells[j]) == 0.0:
            neg.append(CloudPair(clouds[i], clouds[j], 0.0, False))
    return pos + neg


def make_pairs(points_world: np.ndarray, ping_xy: np.ndarray, cfg: DatasetConfig, rng: np.random.Generator,
               split: str = "train") -> list[CloudPair]:
    """Clouds + pairs of one area ('train', 'val' or 'all'). points_world (M, 3), ping_xy (P, 2)."""
    if split not in ("train", "val", "all"):
        raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
    n = cfg.num_clouds_val if split == "val" else cfg.num_clouds_train
    first = 1_000_000 if split == "val" else 0
    clouds, cells = crop_clouds(points_world, ping_xy, n, cfg, rng, split, first)
    return pair_clouds(clouds, cells, cfg, cfg.max_pairs_val if split == "val" else cfg.max_pairs_train, rng)


def make_split(points_world: np.ndarray, ping_xy: np.ndarray, cfg: DatasetConfig) -> SplitPairs:
    """Train and validation pairs from disjoint areas, seeded by cfg.seed."""
    rng = np.random.default_rng(cfg.seed)
    return SplitPairs(make_pairs(points_world, ping_xy, cfg, rng, "train"),
                      make_pairs(points_world, ping_xy, cfg, rng, "val"))


# ---------------------------------------------------------------------------------------------- cache (npz)

def save_pairs(path: str | Path, pairs: list[CloudPair], cfg: DatasetConfig | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clouds = {}
    for p in pairs:
        clouds.setdefault(p.source.id, p.source)
        clouds.setdefault(p.target.id, p.target)
    ids = sorted(clouds)
    pos = {cid: k for k, cid in enumerate(ids)}
    N = clouds[ids[0]].points.shape[0] if ids else 0
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp,
             ids=np.array(ids, np.int64),
             points=np.stack([clouds[i].points for i in ids]) if ids else np.zeros((0, N, 3), np.float32),
             centroid=np.array([clouds[i].centroid for i in ids], np.float64).reshape(-1, 3),
             centre_xy=np.array([clouds[i].centre_xy for i in ids], np.float64).reshape(-1, 2),
             pairs=np.array([[pos[p.source.id], pos[p.target.id]] for p in pairs], np.int64).reshape(-1, 2),
             iou=np.array([p.iou for p in pairs], np.float64),
             positive=np.array([p.positive for p in pairs], bool),
             config=np.array(json.dumps(to_dict(cfg) if cfg else {}, sort_keys=True)))
    tmp.replace(path)
    return path


def load_pairs(path: str | Path, cfg: DatasetConfig | None = None) -> list[CloudPair]:
    """Load a cache; with ``cfg``, raise ValueError if it was generated with another config."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pair cache not found: {path}")
    with np.load(path, allow_pickle=False) as z:
        if cfg is not None and str(z["config"]) != json.dumps(to_dict(cfg), sort_keys=True):
            raise ValueError(f"{path} was generated with another DatasetConfig; delete it or change the path")
        clouds = [Cloud(int(i), p, c, e) for i, p, c, e in zip(z["ids"], z["points"], z["centroid"], z["centre_xy"])]
        return [CloudPair(clouds[s], clouds[t], float(u), bool(v))
                for (s, t), u, v in zip(z["pairs"], z["iou"], z["positive"])]


def load_or_make_split(cache_dir: str | Path, points_world: np.ndarray, ping_xy: np.ndarray,
                       cfg: DatasetConfig) -> SplitPairs:
    d = Path(cache_dir)
    tr, va = d / "pairs_train.npz", d / "pairs_val.npz"
    if tr.is_file() and va.is_file():
        return SplitPairs(load_pairs(tr, cfg), load_pairs(va, cfg))
    split = make_split(points_world, ping_xy, cfg)
    save_pairs(tr, split.train, cfg)
    save_pairs(va, split.val, cfg)
    return split


# ---------------------------------------------------------------------------------------------- torch Dataset

class PairDataset(torch.utils.data.Dataset):
    """Positive pairs → network inputs + sampled triplets. Seeded per (seed, epoch, index): call set_epoch.

    Item (dict of tensors): src_in, tgt_in (N, 4) inputs (augmented if ``augment``); src_xyz, tgt_xyz (N, 3)
    clean demeaned points in each cloud's own frame; offset (3,) = tgt centroid − src centroid; src_centre,
    tgt_centre (2,) cylinder centres in their own frames; anchor, positive (M,), negative (M, G), valid (M,).
    Augmentation (per cloud): yaw ~ U(±a) about the centroid, N(0, σ²) per point, depth offset Δz ~ U(±b)
    applied to the absolute depth only (relative xyz stay demeaned, as at inference).
    """

    def __init__(self, pairs: list[CloudPair], model_cfg: ModelConfig, train_cfg: TrainConfig,
                 cloud_radius_m: float = 100.0, augment: bool = True, seed: int | None = None):
        self.pairs = [p for p in pairs if p.positive]
        self.mcfg, self.tcfg, self.R = model_cfg, train_cfg, cloud_radius_m
        self.augment = augment and train_cfg.augment
        self.seed = train_cfg.seed if seed is None else seed
        self.epoch = 0
        for p in self.pairs[:1]:
            if p.source.points.shape[0] != model_cfg.num_points:
                raise ValueError(f"clouds have {p.source.points.shape[0]} points, model expects "
                                 f"{model_cfg.num_points}")

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.pairs)

    def _input(self, c: Cloud, rng: np.random.Generator) -> np.ndarray:
        xyz = c.points.astype(np.float64)
        dz = 0.0
        if self.augment:
            t = np.radians(rng.uniform(-self.tcfg.aug_yaw_deg, self.tcfg.aug_yaw_deg))
            cs, sn = np.cos(t), np.sin(t)
            xyz = xyz @ np.array([[cs, -sn, 0], [sn, cs, 0], [0, 0, 1.0]]).T
            if self.tcfg.aug_sigma_m > 0:
                xyz = xyz + rng.normal(0.0, self.tcfg.aug_sigma_m, xyz.shape)
            dz = rng.uniform(-self.tcfg.aug_dz_m, self.tcfg.aug_dz_m)
        depth = -(xyz[:, 2] + c.centroid[2] + dz)
        enc = np.sin(np.pi / self.mcfg.depth_period_m * depth)
        return np.concatenate([xyz, enc[:, None]], axis=1).astype(np.float32)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        p = self.pairs[i]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        s, t = p.source, p.target
        off = (t.centroid - s.centroid).astype(np.float32)
        sc = (s.centre_xy - s.centroid[:2]).astype(np.float32)
        tc = (t.centre_xy - t.centroid[:2]).astype(np.float32)
        tr = sample_triplets(s.points, t.points + off, sc, tc + off[:2], self.R, self.mcfg, self.tcfg, rng)
        item = dict(src_in=self._input(s, rng), tgt_in=self._input(t, rng), src_xyz=s.points, tgt_xyz=t.points,
                    offset=off, src_centre=sc, tgt_centre=tc, anchor=tr.anchor, positive=tr.positive,
                    negative=tr.negative, valid=tr.valid)
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in item.items()}


# ---------------------------------------------------------------------------------------------- synthetic survey

def synthetic_survey(rng: np.random.Generator, size_m: tuple[float, float] = (1200.0, 600.0),
                     line_spacing_m: float = 60.0, swath_m: float = 120.0, along_step_m: float = 2.0,
                     across_step_m: float = 2.0, depth_m: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random seabed surveyed by a lawn-mower along x → (points_world (M, 3), ping_xy (P, 2)).

    For tests and smoke runs until bathy_lc_ros.sim provides missions. z = −depth + relief (sum of Gaussian
    bumps and ridges, a few metres), per-point noise 0.05 m.
    """
    W, H = size_m
    n_b = int(W * H / 4000)
    bx, by = rng.uniform(0, W, n_b), rng.uniform(0, H, n_b)
    bs, ba = rng.uniform(5, 30, n_b), rng.normal(0, 2.0, n_b)
    k = rng.normal(0, 1 / 80, (6, 2))
    ph = rng.uniform(0, 2 * np.pi, 6)

    def height(x, y):
        z = np.full_like(x, -depth_m)
        for j in range(6):
            z += 1.5 * np.sin(k[j, 0] * x + k[j, 1] * y + ph[j])
        for cx, cy, s, a in zip(bx, by, bs, ba):
            m = (np.abs(x - cx) < 3 * s) & (np.abs(y - cy) < 3 * s)
            z[m] += a * np.exp(-((x[m] - cx) ** 2 + (y[m] - cy) ** 2) / (2 * s * s))
        return z

    pings, pts = [], []
    for li, y0 in enumerate(np.arange(swath_m / 2, H - swath_m / 4, line_spacing_m)):
        xs = np.arange(0, W, along_step_m)
        xs = xs if li % 2 == 0 else xs[::-1]
        pings.append(np.stack([xs, np.full_like(xs, y0)], 1))
        across = np.arange(-swath_m / 2, swath_m / 2 + 1e-9, across_step_m)
        X, A = np.meshgrid(xs, across, indexing="ij")
        x = X.ravel() + rng.normal(0, 0.3, X.size)
        y = y0 + A.ravel() + rng.normal(0, 0.3, X.size)
        pts.append(np.stack([x, y, height(x, y) + rng.normal(0, 0.05, x.size)], 1))
    return np.concatenate(pts), np.concatenate(pings)

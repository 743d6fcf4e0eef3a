"""PNG figures of a `process` run: mission map with tracks and closures; per-closure registration and matches."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import geometry as geo  # noqa: E402
from ..detection.consistency import consistency_rms  # noqa: E402
from ..detection.matching import match_features  # noqa: E402


def _depth_grid(clouds: list[np.ndarray], cell: float = 4.0):
    P = np.concatenate(clouds)
    ij = np.floor(P[:, :2] / cell).astype(np.int64)
    lo = ij.min(0)
    ij -= lo
    shape = ij.max(0) + 1
    s = np.zeros(shape[::-1])
    c = np.zeros(shape[::-1])
    np.add.at(s, (ij[:, 1], ij[:, 0]), -P[:, 2])
    np.add.at(c, (ij[:, 1], ij[:, 0]), 1)
    with np.errstate(invalid="ignore"):
        grid = s / c
    extent = [lo[0] * cell, (lo[0] + shape[0]) * cell, lo[1] * cell, (lo[1] + shape[1]) * cell]
    return grid, extent


def trajectory_figure(res, path: Path, gt=None) -> Path:
    """Depth map (submaps placed with corrected poses), DR and corrected tracks, and the closures."""
    fig, ax = plt.subplots(figsize=(9, 8))
    poses = res.submap_poses_map
    if res.submaps:
        clouds = [geo.transform_points(poses.get(s.id, s.T_odom_submap), s.points[::4].astype(float))
                  for s in res.submaps]
        grid, extent = _depth_grid(clouds)
        im = ax.imshow(grid, origin="lower", extent=extent, cmap="viridis_r")
        fig.colorbar(im, ax=ax, label="depth [m] (corrected poses)", shrink=0.8)
    if res.dr is not None:
        ax.plot(res.dr.poses[:, 0, 3], res.dr.poses[:, 1, 3], "-", color="tab:blue", lw=1, label="DR")
    if res.corrected is not None:
        ax.plot(res.corrected.poses[:, 0, 3], res.corrected.poses[:, 1, 3], "-", color="tab:orange", lw=1,
                label="corrected (iSAM2)")
    if gt is not None:
        ax.plot(gt.poses[:, 0, 3], gt.poses[:, 1, 3], "--", color="k", lw=0.8, label="ground truth")
    for k, lc in enumerate(res.closures):
        a, b = poses.get(lc.source_id), poses.get(lc.target_id)
        if a is not None and b is not None:
            ax.plot([a[0, 3], b[0, 3]], [a[1, 3], b[1, 3]], "-", color="red", lw=1.5,
                    label="loop closure" if k == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{len(res.submaps)} submaps, {len(res.closures)} loop closures")
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path, dpi=110)


def closure_figures(res, cfg, out_dir: Path, max_closures: int = 3) -> list[Path]:
    """For the first closures: depth + consistency error before/after registration, and the matches."""
    by_id = {s.id: s for s in res.submaps}
    paths = []
    for lc in res.closures[:max_closures]:
        src, tgt = by_id.get(lc.source_id), by_id.get(lc.target_id)
        if src is None or tgt is None:
            continue
        paths.append(_registration_figure(lc, src, tgt, cfg, out_dir / f"closure_{lc.source_id}_{lc.target_id}.png"))
        if src.features is not None and tgt.features is not None:
            paths.append(_matches_figure(lc, src, tgt, cfg, out_dir / f"matches_{lc.source_id}_{lc.target_id}.png"))
    return paths


def _registration_figure(lc, src, tgt, cfg, path: Path) -> Path:
    T_dr = geo.inv(tgt.T_odom_submap) @ src.T_odom_submap
    cases = [("DR", T_dr), ("coarse (SVD)", lc.T_target_source_coarse), ("GICP", lc.T_target_source)]
    cases = [c for c in cases if c[1] is not None]
    fig, axes = plt.subplots(2, len(cases), figsize=(4.2 * len(cases), 8), squeeze=False)
    Pt = tgt.points.astype(float)
    for k, (name, T) in enumerate(cases):
        Ps = geo.transform_points(T, src.points.astype(float))
        # heights in a gravity-aligned frame: rotate into odom orientation around the target centre
        R = tgt.T_odom_submap[:3, :3]
        c = consistency_rms(Pt @ R.T, Ps @ R.T, cfg.detection.consistency.cell_m, return_grid=True)
        grid, extent = _depth_grid([Pt @ R.T, Ps @ R.T], cell=2.0)
        axes[0, k].imshow(grid, origin="lower", extent=extent, cmap="viridis_r")
        axes[0, k].set_title(f"{name}: depth (rel.)")
        if c.error_grid is not None:
            ny, nx = c.error_grid.shape
            cell = cfg.detection.consistency.cell_m
            ext = [c.grid_origin[0], c.grid_origin[0] + nx * cell, c.grid_origin[1], c.grid_origin[1] + ny * cell]
            im = axes[1, k].imshow(np.abs(c.error_grid), origin="lower", extent=ext, cmap="magma", vmin=0, vmax=3)
            fig.colorbar(im, ax=axes[1, k], shrink=0.7, label="|dz| [m]")
        axes[1, k].set_title(f"consistency RMS {c.rms:.2f} m")
        for a in axes[:, k]:
            a.set_aspect("equal")
    fig.suptitle(f"closure source {lc.source_id} → target {lc.target_id} ({lc.num_matches} matches)")
    return _save(fig, path, dpi=100)


def _save(fig, path: Path, dpi: int = 100) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _matches_figure(lc, src, tgt, cfg, path: Path) -> Path:
    mcfg = cfg.detection.matching
    m = match_features(src.features, tgt.features, src.T_odom_submap, tgt.T_odom_submap, mcfg.weight_quantile,
                       mcfg.descriptor_threshold, mcfg.depth_gate_m, mcfg.cross_check)
    fig, ax = plt.subplots(figsize=(12, 6))
    shift = np.array([250.0, 0.0])
    for P, T, off, cmap in ((tgt.points, tgt.T_odom_submap, np.zeros(2), "viridis_r"),
                            (src.points, src.T_odom_submap, shift, "viridis_r")):
        depth = -geo.transform_points(T, P.astype(float))[:, 2]
        sc = ax.scatter(P[:, 0] + off[0], P[:, 1] + off[1], c=depth, s=1, cmap=cmap)
    fig.colorbar(sc, ax=ax, label="depth [m]")
    kt, ks = tgt.features.keypoints, src.features.keypoints
    for i, j in zip(m.source_idx, m.target_idx):
        ax.plot([kt[j, 0], ks[i, 0] + shift[0]], [kt[j, 1], ks[i, 1] + shift[1]], "r-", lw=0.8)
    ax.set_aspect("equal")
    ax.set_title(f"matches: target {tgt.id} (left) ↔ source {src.id} (right), {m.num_matches} matches")
    return _save(fig, path, dpi=100)

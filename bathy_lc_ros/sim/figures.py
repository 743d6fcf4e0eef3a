"""Mission overview figure: seabed depth with the GT and DR tracks, revisit lines highlighted."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_mission(mission, path: str | Path, max_pixels: int = 900) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    terr = mission.terrain
    h = terr.heights
    step = max(1, int(np.ceil(max(h.shape) / max_pixels)))
    xmin, xmax, ymin, ymax = terr.extent
    fig, ax = plt.subplots(figsize=(8.5, 7.5), dpi=110)
    im = ax.imshow(-h[::step, ::step], origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis_r")
    # Hillshade for relief.
    hs = h[::step, ::step].astype(float)
    gy, gx = np.gradient(hs, terr.resolution * step)
    shade = np.clip(0.5 + 0.5 * (-(gx - gy) / np.sqrt(1 + gx ** 2 + gy ** 2)) * 3, 0, 1)
    ax.imshow(shade, origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="gray", alpha=0.35)
    fig.colorbar(im, ax=ax, label="depth [m]", shrink=0.8)
    gt = mission.gt.poses[:, :2, 3]
    dr = mission.dr.poses[:, :2, 3]
    ax.plot(gt[:, 0], gt[:, 1], "-", color="white", lw=1.0, label="ground truth")
    ax.plot(dr[:, 0], dr[:, 1], "--", color="tab:red", lw=1.0, label="dead reckoning")
    if mission.gt_ping_poses is not None and np.any(mission.is_revisit):
        rp = mission.gt_ping_poses[mission.is_revisit, :2, 3]
        ax.plot(rp[:, 0], rp[:, 1], ".", color="tab:orange", ms=2, label="revisit line(s) (GT)")
        from .mission import interpolate_poses
        st = mission.ping_stamps_ns[mission.is_revisit]
        rd = interpolate_poses(mission.dr, st)[:, :2, 3]
        ax.plot(rd[:, 0], rd[:, 1], "--", color="orange", lw=1.0, label="revisit line(s) (DR)")
    ax.plot(gt[0, 0], gt[0, 1], "o", color="white", mec="k", label="start")
    md = mission.metadata
    d = md.get("dr_drift", {})
    rv = md.get("revisit", {})
    ax.set_title(f"{md.get('preset', '?')} seed {md.get('seed', '?')}: "
                 f"{md.get('survey', {}).get('duration_s', 0) / 3600:.2f} h, "
                 f"{d.get('distance_m', 0) / 1000:.1f} km, DR final err {d.get('final_position_error_m', 0):.1f} m, "
                 f"revisit DR offset ~{rv.get('dr_offset_median_m', float('nan')):.1f} m", fontsize=9)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path

"""PNG figures of an evaluation: confusion matrices, PR curves, error histograms, BoW similarity histogram,
the paper protocol's test set, and trajectories (DR / corrected / GT) with their ATE over time."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .protocol_paper.summary import PAPER  # noqa: E402

COLORS = {"ours": "tab:red", "bow": "tab:green", "fpfh": "tab:purple", "dr": "tab:blue", "dr_gicp": "tab:cyan",
          "pss": "tab:brown"}
LABELS = {"ours": "ours (learned)", "bow": "Harris3D+SHOT+BoW (Suresh 2020)", "fpfh": "FPFH+RANSAC", "dr": "DR only",
          "dr_gicp": "DR + GICP + verification", "pss": "structural similarity (Jung 2025)"}


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _matrix(ax, cm: dict, title: str) -> None:
    M = np.array([[cm["tp"], cm["fn"]], [cm["fp"], cm["tn"]]], dtype=float)
    ax.imshow(M, cmap="Blues", vmin=0, vmax=max(M.max(), 1))
    for i in range(2):
        for j in range(2):
            ax.text(j, i, f"{int(M[i, j])}", ha="center", va="center",
                    color="white" if M[i, j] > 0.6 * max(M.max(), 1) else "black", fontsize=13)
    ax.set_xticks([0, 1], ["pred. positive", "pred. negative"])
    ax.set_yticks([0, 1], ["real positive", "real negative"])
    ax.set_title(title, fontsize=9)


def confusion_figure(paper_summary: dict, path: Path, data: str = "simulation") -> Path:
    ms = [(n, d) for n, d in paper_summary["methods"].items() if d.get("confusion")]
    fig, axes = plt.subplots(1, len(ms) + 1, figsize=(3.6 * (len(ms) + 1), 3.6), squeeze=False)
    _matrix(axes[0, 0], PAPER, "paper, ours (REAL data, Thwaites)")
    for ax, (n, d) in zip(axes[0, 1:], ms):
        c = d["confusion"]
        _matrix(ax, c, f"{LABELS.get(n, n)}\n({data}) P={_f(c['precision'])} R={_f(c['recall'])}")
    return _save(fig, path)


def _f(x, nd=2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def pr_figure(curves: dict[str, dict], path: Path, title: str, marks: dict[str, float] | None = None) -> Path:
    """curves: name -> PRCurve.as_dict(); marks: name -> threshold to mark (the configured operating point)."""
    fig, ax = plt.subplots(figsize=(6, 5))
    for n, c in curves.items():
        p = np.array([np.nan if v is None else v for v in c["precision"]], dtype=float)
        r = np.array([np.nan if v is None else v for v in c["recall"]], dtype=float)
        ap = c.get("average_precision")
        ax.plot(r, p, "-o", ms=3, color=COLORS.get(n), label=f"{LABELS.get(n, n)} (AP {_f(ap)})")
        if marks and n in marks and len(c["thresholds"]):
            k = int(np.argmin(np.abs(np.asarray(c["thresholds"], dtype=float) - marks[n])))
            ax.plot(r[k], p[k], "*", ms=14, color=COLORS.get(n), mec="k")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, path)


def error_histograms(outcomes: dict, path: Path) -> Path:
    """Positives: consistency RMS (DR / coarse / GICP) and translation / rotation errors vs GT per method."""
    names = [n for n in outcomes if n != "dr"] + (["dr"] if "dr" in outcomes else [])
    fig, axes = plt.subplots(3, max(len(names), 1), figsize=(3.8 * max(len(names), 1), 9), squeeze=False)
    for k, n in enumerate(names):
        pos = [o for o in outcomes[n] if o.positive]
        for row, (what, unit, get) in enumerate((
                ("consistency RMS", "m", lambda o, w: {"dr": o.rms_dr, "coarse": o.rms_coarse, "gicp": o.rms_fine}[w]),
                ("translation error vs GT", "m", lambda o, w: {"dr": o.err_dr, "coarse": o.err_coarse,
                                                               "gicp": o.err_fine}[w][0]),
                ("rotation error vs GT", "deg", lambda o, w: {"dr": o.err_dr, "coarse": o.err_coarse,
                                                              "gicp": o.err_fine}[w][1]))):
            ax = axes[row, k]
            vals = {w: np.array([get(o, w) for o in pos], dtype=float) for w in ("dr", "coarse", "gicp")}
            allv = np.concatenate([v[np.isfinite(v)] for v in vals.values()] + [np.zeros(1)])
            hi = np.percentile(allv, 98) if allv.size > 1 else 1.0
            bins = np.linspace(0, max(hi, 1e-3), 25)
            for w, col in (("dr", "tab:blue"), ("coarse", "tab:orange"), ("gicp", "tab:red")):
                v = np.clip(vals[w][np.isfinite(vals[w])], 0, bins[-1])
                if v.size:
                    ax.hist(v, bins=bins, histtype="step", lw=1.5, color=col,
                            label=f"{w if n != 'dr' or w != 'coarse' else 'dr (no reg.)'}: mean {v.mean():.2f}")
            ax.set_xlabel(f"{what} [{unit}]")
            ax.legend(fontsize=7)
            if row == 0:
                ax.set_title(f"{LABELS.get(n, n)}: all positives", fontsize=9)
    return _save(fig, path)


def bow_similarity_figure(pos, neg, path: Path, threshold: float | None = None) -> Path:
    """The paper's Fig. 5: BoW cosine similarity of positive vs negative pairs."""
    pos, neg = np.asarray(pos, dtype=float), np.asarray(neg, dtype=float)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    allv = np.concatenate([pos, neg, [0.0, 1.0]])
    bins = np.linspace(allv.min(), allv.max(), 30)
    ax.hist(pos, bins=bins, alpha=0.6, color="tab:green", label=f"positive pairs (mean {np.mean(pos):.4f})" if pos.size else "positive")
    ax.hist(neg, bins=bins, alpha=0.6, color="tab:gray", label=f"negative pairs (mean {np.mean(neg):.4f})" if neg.size else "negative")
    if threshold is not None:
        ax.axvline(threshold, color="k", ls="--", lw=1, label=f"threshold {threshold:.3f} (training missions)")
    ax.set_xlabel("cosine similarity of BoW histograms")
    ax.set_ylabel("pairs")
    ax.set_title(f"Harris 3D + SHOT + BoW (simulation). Paper (real data): positives "
                 f"{PAPER['bow_similarity_positive']} vs negatives {PAPER['bow_similarity_negative']}", fontsize=8)
    ax.legend(fontsize=8)
    return _save(fig, path)


def test_set_figure(data, ts, path: Path) -> Path:
    """DR track, revisit pings, and the positive / negative pairs' DR centres."""
    fig, ax = plt.subplots(figsize=(8, 7))
    xy = data.T_odom_base[:, :2, 3]
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=0.8, label="DR track")
    r = ts.revisit_mask
    ax.plot(xy[r, 0], xy[r, 1], ".", color="tab:orange", ms=2, label=f"revisit pings ({ts.revisit_source})")
    for k, p in enumerate(ts.pairs):
        a, b = ts.clouds[p.target].submap.T_odom_submap[:2, 3], ts.clouds[p.source].submap.T_odom_submap[:2, 3]
        ax.plot([a[0], b[0]], [a[1], b[1]], "-" if p.positive else ":", lw=0.8,
                color="tab:red" if p.positive else "tab:gray")
    ax.plot([], [], "-", color="tab:red", label=f"positive pairs ({len(ts.positives)})")
    ax.plot([], [], ":", color="tab:gray", label=f"negative pairs ({len(ts.negatives)})")
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m] (odom)")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"paper protocol test set: {len(ts.clouds)} clouds")
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def trajectory_figures(online: dict, out_dir: Path) -> list[Path]:
    """Per method the map (DR / corrected / GT + closures, via the pipeline's figure: trajectories_<method>.png),
    and the position error over time of DR and every method's corrected trajectory (position_error.png)."""
    from ..products.figures import trajectory_figure
    from .metrics import ate

    out_dir = Path(out_dir)
    paths = [trajectory_figure(o.pipeline, out_dir / f"trajectories_{n}.png", gt=o.gt.traj) for n, o in online.items()]
    fig, ax = plt.subplots(figsize=(9, 4))
    first = next(iter(online.values()))

    def curve(traj, gt):
        st = np.asarray(traj.stamps_ns, dtype=np.int64)
        k = (st >= gt.traj.stamps_ns[0] - 10**9) & (st <= gt.traj.stamps_ns[-1] + 10**9)
        return st[k], ate(np.asarray(traj.poses)[k], gt.at(st[k]))

    t0 = first.pipeline.dr.stamps_ns[0] if first.pipeline.dr is not None and len(first.pipeline.dr) else 0
    items = [("DR", first.pipeline.dr, first.gt, "tab:blue")]
    items += [(f"{n} corrected", o.pipeline.corrected, o.gt, COLORS.get(n, "tab:orange")) for n, o in online.items()]
    for name, traj, gt, col in items:
        if traj is None or not len(traj):
            continue
        st, a = curve(traj, gt)
        if len(st):
            ax.plot((st - t0) * 1e-9 / 60, a.errors_m, color=col, lw=1, label=f"{name}: ATE {a.rms_m:.2f} m")
    ax.set_xlabel("mission time [min]")
    ax.set_ylabel("position error vs GT [m]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out_dir / "position_error.png"))
    return paths


def online_error_figure(online, path: Path, tolerance_m: float, tolerance_deg: float) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, k, unit, tol in ((axes[0], 0, "m", tolerance_m), (axes[1], 1, "deg", tolerance_deg)):
        for w, col in (("err_dr", "tab:blue"), ("err_coarse", "tab:orange"), ("err_fine", "tab:red")):
            v = np.array([getattr(e, w)[k] for e in online.closures], dtype=float)
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=20, histtype="step", lw=1.5, color=col,
                        label=f"{ {'err_dr': 'DR', 'err_coarse': 'coarse (SVD)', 'err_fine': 'GICP'}[w]}: "
                              f"median {np.median(v):.2f}")
        ax.axvline(tol, color="k", ls="--", lw=1, label=f"tolerance {tol}")
        ax.set_xlabel(f"closure error vs GT [{unit}]")
        ax.legend(fontsize=8)
    fig.suptitle(f"online protocol, {getattr(online, 'method', 'ours')}: {len(online.closures)} closures", fontsize=10)
    return _save(fig, path)

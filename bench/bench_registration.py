"""Benchmark: SVD-only (RANSAC + SVD on keypoint matches) vs small_gicp vs open3d GICP on synthetic seabed pairs.

Each pair: two 8192-point, 100 m radius submaps of a random rough height field, centres 20-70 m apart (the
paper's test protocol), random relative yaw; 40 simulated keypoint matches (0.5 m jitter, 25 % wrong) give the
coarse alignment that both GICP backends start from. Writes bench/results/registration.md.

    source scripts/env.sh && python bench/bench_registration.py [--pairs 20]
"""
from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "test")]

from test_detection_registration import disc_points, seabed  # noqa: E402  (the tests' synthetic seabed)

from bathy_lc_ros.config.base import to_dict  # noqa: E402
from bathy_lc_ros.config.detection import RegistrationConfig  # noqa: E402
from bathy_lc_ros.detection.registration import coarse_align, gicp_align  # noqa: E402
from bathy_lc_ros.geometry import inv, make_T, pose_error, rpy_to_R, transform_points  # noqa: E402

OK_T, OK_R = 0.3, 0.3  # success: within 0.3 m and 0.3 deg of the truth


def make_pair(seed: int):
    rng = np.random.default_rng(seed)
    f = seabed(seed)
    d, a = rng.uniform(20, 70), rng.uniform(0, 2 * np.pi)
    cs = np.array([d * np.cos(a), d * np.sin(a)])
    T_w_t = make_T(rpy_to_R(*rng.normal(0, 0.01, 2), rng.uniform(-np.pi, np.pi)), [0, 0, -20.0])
    T_w_s = make_T(rpy_to_R(*rng.normal(0, 0.01, 2), rng.uniform(-np.pi, np.pi)), [cs[0], cs[1], -20.0])
    Wt, Ws = disc_points(f, (0, 0), rng), disc_points(f, cs, rng)
    Pt, Ps = transform_points(inv(T_w_t), Wt), transform_points(inv(T_w_s), Ws)
    # simulated keypoint matches inside the overlap of the central 73 m discs
    n, n_bad = 40, 10
    xy = cs / 2 + rng.uniform(-40, 40, (4 * n, 2))
    xy = xy[(np.hypot(*xy.T) < 73) & (np.hypot(*(xy - cs).T) < 73)][:n]
    kw = np.c_[xy, f(xy[:, 0], xy[:, 1])]
    jit = lambda p: p + np.c_[rng.normal(0, 0.5, (len(p), 2)), rng.normal(0, 0.1, len(p))]
    Ks, Kt = transform_points(inv(T_w_s), jit(kw)), transform_points(inv(T_w_t), jit(kw))
    bad = rng.choice(len(Kt), n_bad, replace=False)
    Kt[bad] = Kt[rng.permutation(bad)] + rng.normal(0, 20, (n_bad, 3)) * [1, 1, 0.1]
    return Ps, Pt, Ks, Kt, inv(T_w_t) @ T_w_s


def run(pairs: int, out: Path) -> str:
    cfg = RegistrationConfig()
    rows = {"SVD only (RANSAC + SVD, best 20)": [], "small_gicp GICP": [], "open3d GICP": []}
    warm = make_pair(999)
    for be in ("small_gicp", "open3d"):  # imports and first-call costs outside the timings
        gicp_align(warm[0], warm[1], warm[4], dataclasses.replace(cfg, backend=be))
    for seed in range(pairs):
        Ps, Pt, Ks, Kt, T_true = make_pair(seed)
        t0 = time.perf_counter()
        c = coarse_align(Ks, Kt, cfg, np.random.default_rng(seed))
        dt = time.perf_counter() - t0
        rows["SVD only (RANSAC + SVD, best 20)"].append((dt, *pose_error(c.T_target_source, T_true), True))
        for be, name in (("small_gicp", "small_gicp GICP"), ("open3d", "open3d GICP")):
            t0 = time.perf_counter()
            r = gicp_align(Ps, Pt, c.T_target_source, dataclasses.replace(cfg, backend=be))
            rows[name].append((time.perf_counter() - t0, *pose_error(r.T_target_source, T_true), r.converged))
    lines = [
        "# Registration benchmark", "",
        f"`python bench/bench_registration.py --pairs {pairs}` — {pairs} synthetic seabed pairs (8192 points, "
        "100 m radius, centres 20-70 m apart, random yaw); GICP starts from the SVD-only result. Times include "
        "GICP preprocessing (voxel downsampling, covariances, KD-trees) and the small_gicp Hessian evaluation; "
        "small_gicp runs single-threaded, open3d with its default OpenMP threads. "
        f"Success: < {OK_T} m and < {OK_R} deg. Machine: {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}.", "",
        "| method | time median (ms) | time max (ms) | trans. err median / max (m) | rot. err median / max (deg) "
        "| success | converged |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        a = np.array([x[:3] for x in r])
        conv = sum(x[3] for x in r)
        ok = int(np.sum((a[:, 1] < OK_T) & (a[:, 2] < OK_R)))
        lines.append(f"| {name} | {1e3 * np.median(a[:, 0]):.1f} | {1e3 * a[:, 0].max():.1f} | "
                     f"{np.median(a[:, 1]):.3f} / {a[:, 1].max():.3f} | {np.median(a[:, 2]):.3f} / "
                     f"{a[:, 2].max():.3f} | {ok}/{len(r)} | {conv}/{len(r)} |")
    lines += ["", "Config (`RegistrationConfig`, backend overridden per row):", "", "```yaml",
              yaml.safe_dump(to_dict(cfg), sort_keys=False).rstrip(), "```", ""]
    text = "\n".join(lines)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "registration.md")
    args = ap.parse_args()
    print(run(args.pairs, args.out))


if __name__ == "__main__":
    main()

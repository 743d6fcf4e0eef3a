"""Cost per new submap as the mission grows to 10 000 submaps (candidate query + matching), and memory per submap.

    source scripts/env.sh && python bench/bench_scaling.py [--max-submaps 10000]

Synthetic, so only the detector's bookkeeping is measured: a lawn-mower of DR submap centres (lines of 2 km
along x, 120 m apart as in `tiny`, a submap every 50 m of travel, 200 m of turn between lines) fed to the real
``LoopClosureDetector`` with a fake cheap embed: copies of precomputed random keypoints and weights (512) and
per-submap random 32-d unit descriptors. Random descriptors never reach ``min_matches``, so nothing goes on to
RANSAC/GICP: per added submap the time is the candidate query (CentreIndex + travel/radius filters) plus
``match_features`` against each candidate, read from the detector's per-call stage times. Each submap carries its
own 8192 x 3 float32 points (as a real one does), so the resident-memory growth per submap is the real
footprint of the detector's history. Submaps between the measured marks are stored with the detector's own
bookkeeping but not matched (``fill``), which keeps the run to minutes. Writes bench/results/scaling.md and out/bench/scaling.json.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import fmt_s, header_md, machine_info, md_table, save_json, write_md  # noqa: E402

from bathy_lc_ros import geometry as geo  # noqa: E402
from bathy_lc_ros.config.detection import DetectionConfig  # noqa: E402
from bathy_lc_ros.detection.candidates import CentreIndex, brute_force_query  # noqa: E402
from bathy_lc_ros.detection.detector import LoopClosureDetector  # noqa: E402
from bathy_lc_ros.types import Submap, SubmapFeatures  # noqa: E402

LINE_M, SPACING_M, STEP_M, TURN_M = 2000.0, 120.0, 50.0, 200.0  # tiny-like: 30 % swath overlap


def rss_kb() -> int:
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith("VmRSS:"):
            return int(ln.split()[1])
    return 0


def lawnmower(n: int):
    """(x, y, yaw, travelled) of n submap centres."""
    per_line = int(LINE_M // STEP_M)
    out, travelled = [], 0.0
    for k in range(n):
        line, i = divmod(k, per_line)
        east = line % 2 == 0
        x = i * STEP_M if east else LINE_M - i * STEP_M
        out.append((x, line * SPACING_M, 0.0 if east else np.pi, travelled))
        travelled += STEP_M if i < per_line - 1 else TURN_M
    return out


def feature_pool(rng, n=64, k=512, w=32):
    pool = []
    for _ in range(n):
        r = 70 * np.sqrt(rng.random(k))
        a = rng.uniform(0, 2 * np.pi, k)
        kp = np.column_stack([r * np.cos(a), r * np.sin(a), rng.normal(-50, 3, k)]).astype(np.float32)
        d = rng.normal(size=(k, w)).astype(np.float32)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pool.append(SubmapFeatures(kp, rng.random(k).astype(np.float32), d))
    return pool


def fill(det: LoopClosureDetector, sm: Submap) -> None:
    """What ``add_submap`` stores for a submap (features, index, recency), minus its candidate tests.

    Mirrors detector.py's bookkeeping (private attributes): keeps the 10 000-submap run to minutes; the marks
    themselves go through the real ``add_submap``."""
    det._features(sm)
    det._submaps[sm.id] = sm
    det._index.add(sm.id, sm.T_odom_submap[:2, 3])
    det._recent.append(sm.id)
    det._min_travelled = min(det._min_travelled, sm.travelled_m)


def measure(a) -> dict:
    rng = np.random.default_rng(0)
    kp_w = feature_pool(rng, n=16)  # keypoints + weights; descriptors drawn per submap (distinct, never matching)

    def embed(s):
        base = kp_w[s.id % len(kp_w)]
        d = np.random.default_rng(s.id).standard_normal((len(base.keypoints), 32), dtype=np.float32)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return SubmapFeatures(base.keypoints.copy(), base.weights.copy(), d)
    pool = kp_w
    cfg = DetectionConfig()
    det = LoopClosureDetector(cfg, embed)
    centres = lawnmower(a.max_submaps)
    marks = [m for m in (100, 1000, 10_000) if m <= a.max_submaps]
    per = {"candidates": [], "matching": [], "total": [], "n_cand": [], "rss_kb": []}
    points_bytes = 8192 * 3 * 4
    gc.collect()
    rss0 = rss_kb()
    t0 = time.perf_counter()
    timed = set()
    for m in marks:
        timed.update(range(max(m - a.window, 0), min(m + a.window, a.max_submaps)))
    for k, (x, y, yaw, trav) in enumerate(centres):
        T = geo.make_T(geo.rot_z(yaw), [x, y, -50.0])
        pts = rng.normal(0, 40, size=(8192, 3)).astype(np.float32)
        sm = Submap(k, 10**9 * (k + 1), T, 10**9 * k, 10**9 * (k + 2), pts, travelled_m=trav)
        if k in timed:
            det.add_submap(sm)
            st = det.stats.last_time_s
            per["candidates"].append(st["candidates"])
            per["matching"].append(st["matching"])
            per["total"].append(st["total"])
            per["n_cand"].append(len(det.last_outcomes))
        else:
            fill(det, sm)  # history between the marks: the same bookkeeping, without matching
            for key in ("candidates", "matching", "total", "n_cand"):
                per[key].append(np.nan)
        if (k + 1) % 100 == 0:
            per["rss_kb"].append((k + 1, rss_kb()))
    t_all = time.perf_counter() - t0
    assert det.stats.closures == 0 and det.stats.candidates_accepted == 0
    assert len(det) == a.max_submaps

    windows = {}
    for m in marks:
        lo, hi = max(m - a.window, 0), min(m + a.window, a.max_submaps)
        q = np.array(per["candidates"][lo:hi]) + np.array(per["matching"][lo:hi])
        nc = np.array(per["n_cand"][lo:hi])
        windows[str(m)] = {"range": [lo, hi], "per_submap_s": float(np.median(q)),
                           "query_s": float(np.median(per["candidates"][lo:hi])),
                           "matching_s": float(np.median(per["matching"][lo:hi])),
                           "candidates": float(np.mean(nc)),
                           "per_candidate_s": float(np.sum(per["matching"][lo:hi]) / max(nc.sum(), 1)),
                           "timed_submaps": int(hi - lo),
                           "detector_total_s": float(np.median(per["total"][lo:hi]))}
    vals = [w["per_submap_s"] for w in windows.values()]
    flat = max(vals) / min(vals)
    pc = [w["per_candidate_s"] + w["query_s"] / max(w["candidates"], 1) for w in windows.values()]
    flat_pc = max(pc) / min(pc)
    # memory: RSS growth between the 1st and the last hundred, per submap
    (k0, r0), (k1, r1) = per["rss_kb"][0], per["rss_kb"][-1]
    mem_per_submap_kb = (r1 - r0) / max(k1 - k0, 1)
    feat_bytes = sum(x.nbytes for x in pool[0])
    # the index alone vs a brute-force scan, at the final size
    idx = CentreIndex(cfg.candidates.grid_cell_m)
    xy = np.array([[c[0], c[1]] for c in centres])
    for i, p in enumerate(xy):
        idx.add(i, p)
    qs = xy[rng.integers(0, len(xy), 200)]
    t = time.perf_counter()
    for q in qs:
        idx.query(q, 300.0)
    t_index = (time.perf_counter() - t) / len(qs)
    t = time.perf_counter()
    for q in qs[:20]:
        brute_force_query(np.arange(len(xy)), xy, q, 300.0)
    t_brute = (time.perf_counter() - t) / 20
    out = {"windows": windows, "flatness": flat, "flatness_per_candidate": flat_pc, "memory_per_submap_kb": mem_per_submap_kb,
           "points_kb": points_bytes / 1024, "features_kb": feat_bytes / 1024, "rss_start_mb": rss0 / 1024,
           "rss_end_mb": r1 / 1024, "submaps": a.max_submaps, "wall_s": t_all,
           "index_query_s": t_index, "brute_force_query_s": t_brute, "k1": k1,
           "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    return out
def table(out: dict) -> str:
    return md_table(["submaps in the mission", "candidate query + matching per added submap", "query",
                     "matching", "candidates per submap (mean)", "matching per candidate", "detector total"],
                    [[m, fmt_s(w["per_submap_s"]), fmt_s(w["query_s"]), fmt_s(w["matching_s"]),
                      f"{w['candidates']:.1f}", fmt_s(w["per_candidate_s"]), fmt_s(w["detector_total_s"])]
                     for m, w in out["windows"].items()])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-submaps", type=int, default=10_000)
    ap.add_argument("--window", type=int, default=50, help="submaps averaged around each mark")
    ap.add_argument("--child-json", help=argparse.SUPPRESS)
    ap.add_argument("--no-blas-compare", action="store_true")
    a = ap.parse_args()
    if a.child_json:
        Path(a.child_json).write_text(json.dumps(measure(a), default=float))
        return 0
    info = machine_info()
    load0 = info["loadavg"]
    out = measure(a)
    one = None
    if not a.no_blas_compare:  # the same run in a fresh process with numpy's BLAS single-threaded
        from run_all import JSON_DIR
        js = JSON_DIR / "scaling_openblas1.json"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        subprocess.run([sys.executable, __file__, "--max-submaps", str(a.max_submaps), "--window", str(a.window),
                        "--child-json", str(js)], env=env, check=True)
        one = json.loads(js.read_text())
        out["openblas1"] = one
    save_json("scaling", out)
    windows, flat, flat_pc, t_all = out["windows"], out["flatness"], out["flatness_per_candidate"], out["wall_s"]
    mem_per_submap_kb, rss0, r1, k1 = out["memory_per_submap_kb"], out["rss_start_mb"] * 1024, out["rss_end_mb"] * 1024, out["k1"]
    t_index, t_brute, points_bytes, feat_bytes = (out["index_query_s"], out["brute_force_query_s"],
                                                  out["points_kb"] * 1024, out["features_kb"] * 1024)

    text = header_md("Scaling to 10 000 submaps", "python bench/bench_scaling.py " + " ".join(sys.argv[1:]), info,
                     load0, [f"synthetic lawn-mower: {LINE_M:.0f} m lines, {SPACING_M:.0f} m apart, a submap every "
                             f"{STEP_M:.0f} m; DetectionConfig defaults (search radius 100 m + 2 % of travel, "
                             "max 300 m; grid cell 100 m); fake embed = random features (no network)",
                             f"medians over submaps [mark - {a.window}, mark + {a.window}); whole run "
                             f"{a.max_submaps} submaps in {t_all:.0f} s"])
    text += "### Default environment (numpy's OpenBLAS with one thread per CPU)\n\n" + table(out)
    if one:
        text += ("\n### Same run, `OPENBLAS_NUM_THREADS=1` (fresh process)\n\n" + table(one)
                 + f"\nmax/min per added submap {one['flatness']:.2f}x, per candidate "
                   f"{one['flatness_per_candidate']:.2f}x.\n")
    text += (f"\nFlat (default environment): the slowest mark costs {flat:.2f}x the fastest per added submap, {flat_pc:.2f}x per candidate "
             "(the candidate count is set by the local track density and the DR-drift-grown search radius, not by "
             "the mission size).\n\n"
             f"Index alone at {a.max_submaps} submaps, radius 300 m: CentreIndex.query {fmt_s(t_index)} vs a "
             f"brute-force scan of all centres {fmt_s(t_brute)}.\n\n"
             f"Memory: resident set grows {mem_per_submap_kb:.0f} KiB per submap (RSS {rss0 / 1024:.0f} MB at "
             f"start, {r1 / 1024:.0f} MB after {k1} submaps). A submap's payload is {points_bytes / 1024:.0f} KiB of "
             f"points (8192 x 3 float32) + {feat_bytes / 1024:.0f} KiB of features (512 keypoints, weights, "
             "32-d descriptors); the detector keeps every submap (points for GICP, features for matching), so a "
             f"10 000-submap mission holds ~{mem_per_submap_kb * 1e4 / 2**20:.1f} GiB.\n")
    write_md("scaling", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Per-submap embedding cost (φ, ψ, χ) and per-candidate-pair cost: cached descriptors vs re-running the network.

    source scripts/env.sh && python bench/bench_pairs.py [--repeats 5] [--match-repeats 200]

Submaps are real: the first submaps of the `tiny` mission (seed 0), built by SubmapBuilder with the default
SubmapConfig (8192 points each). Per pair, "cached" is what the detector does (``match_features`` on the two
submaps' cached SubmapFeatures); "re-run" is what the original code does per candidate pair: the network on
both clouds (``SubmapEmbedder``: φ + ψ once, χ at the 512 keypoint candidates — the cheapest re-run; a
full-cloud χ as in ``BathyNet.forward`` is timed once as well) and then the same matching. Registration of the
accepted pairs costs the same either way and is not included (see registration.md). All stages are timed side by
side in one process; medians of the repetitions. Writes bench/results/pairs.md and out/bench/pairs.json.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import (ROOT, choose_weights, fmt_s, header_md, machine_info, md_table, median_time,  # noqa: E402
                     save_json, write_md)

from bathy_lc_ros.config.detection import MatchingConfig  # noqa: E402
from bathy_lc_ros.config.submaps import SubmapConfig  # noqa: E402
from bathy_lc_ros.detection.matching import match_features  # noqa: E402
from bathy_lc_ros.learning import ops  # noqa: E402
from bathy_lc_ros.learning.embed import SubmapEmbedder  # noqa: E402
from bathy_lc_ros.learning.model import make_input, select_candidates  # noqa: E402
from bathy_lc_ros.ingest.odometry import OdometryBuffer  # noqa: E402
from bathy_lc_ros.ingest.submaps import SubmapBuilder  # noqa: E402


def mission_submaps(n: int, seed: int = 0):
    from bathy_lc_ros.sim.mission import simulate_mission
    from bathy_lc_ros.sim.presets import get_preset

    m = simulate_mission(get_preset("tiny"), seed)
    buf = OdometryBuffer(max_age_ns=2**62, max_gap_ns=10**10)
    for s, T in zip(m.dr.stamps_ns, m.dr.poses):
        buf.add(int(s), T)
    b, out = SubmapBuilder(SubmapConfig(), T_base_sonar=m.T_base_sonar), []
    for p in m.pings:
        T = buf.pose_at(p.stamp_ns)
        if T is None:
            continue
        sm = b.add_ping(p.stamp_ns, p.points, T)
        if sm is not None:
            out.append(sm)
            if len(out) == n:
                break
    return out


def once(fn, sync=lambda: None) -> float:
    t = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - t


def stage_times(emb: SubmapEmbedder, sm, repeats: int, sync) -> dict:
    """The SubmapEmbedder steps, timed one by one (same code as SubmapEmbedder.__call__)."""
    dev, cfg, net = emb.device, emb.cfg, emb.model
    pts = np.asarray(sm.points, dtype=np.float64)
    T = np.asarray(sm.T_odom_submap)
    res = {}
    with torch.no_grad():
        res["prepare"] = median_time(lambda: emb._prepare(pts), repeats)
        p = pts[emb._prepare(pts)]
        rot = (p - p.mean(0)) @ T[:3, :3].T
        depth = -(p @ T[2, :3] + T[2, 3])
        centre = (-p.mean(0)) @ T[:3, :3].T
        xyz = torch.from_numpy(rot.astype(np.float32))[None].to(dev)
        inp = make_input(xyz, torch.from_numpy(depth.astype(np.float32))[None].to(dev), cfg.depth_period_m)
        c2 = torch.from_numpy(centre[:2].astype(np.float32))[None].to(dev)
        res["phi"] = median_time(lambda: net.features(inp), repeats, sync)
        zeta = net.features(inp)
        res["keypoint_candidates"] = median_time(lambda: select_candidates(xyz, c2, cfg), repeats, sync)
        cand = select_candidates(xyz, c2, cfg)
        zq = ops.gather_points(zeta, cand)
        res["psi"] = median_time(lambda: net.psi(zq), repeats, sync)
        res["chi"] = median_time(lambda: net.descriptors_at(inp, zeta, cand), repeats, sync)
        res["total"] = median_time(lambda: emb(sm), repeats, sync)
        res["chi_all_points_once"] = once(
            lambda: net.descriptors_at(inp, zeta, torch.arange(inp.shape[1], device=dev)[None]), sync)
    return res


def match_child(npz: str, repeats: int) -> int:
    """Child process: cached matching timings over the saved features (the parent sets OPENBLAS_NUM_THREADS)."""
    import json

    from bathy_lc_ros.types import SubmapFeatures
    z = np.load(npz)
    n = int(z["n"])
    feats = [SubmapFeatures(z[f"kp{i}"], z[f"w{i}"], z[f"d{i}"]) for i in range(n)]
    Ts = [z[f"T{i}"] for i in range(n)]
    mc = MatchingConfig()
    ts = [median_time(lambda: match_features(feats[i], feats[j], Ts[i], Ts[j], mc.weight_quantile,
                                             mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check), repeats)
          for i in range(n) for j in range(i + 1, n)]
    print(json.dumps({"median_s": float(np.median(ts))}))
    return 0


def cached_in_child(feats, subs, repeats: int, blas_threads: str | None) -> float:
    import json
    import os
    import subprocess

    from run_all import JSON_DIR
    JSON_DIR.mkdir(parents=True, exist_ok=True)
    npz = JSON_DIR / "pairs_features.npz"
    arrays = {"n": np.array(len(feats))}
    for i, (f, s) in enumerate(zip(feats, subs)):
        arrays.update({f"kp{i}": f.keypoints, f"w{i}": f.weights, f"d{i}": f.descriptors, f"T{i}": s.T_odom_submap})
    np.savez(npz, **arrays)
    env = dict(os.environ)
    env.pop("OPENBLAS_NUM_THREADS", None)
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = blas_threads
    out = subprocess.run([sys.executable, __file__, "--match-child", str(npz), "--match-repeats", str(repeats)],
                         env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["median_s"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--match-child", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=5, help="repetitions of each network timing (median)")
    ap.add_argument("--match-repeats", type=int, default=200, help="repetitions of each cached matching (median)")
    ap.add_argument("--submaps", type=int, default=6)
    ap.add_argument("--threads", default="1,2", help="torch CPU thread counts to time")
    a = ap.parse_args()
    if a.match_child:
        return match_child(a.match_child, a.match_repeats)
    info = machine_info()
    load0 = info["loadavg"]
    weights, wdesc = choose_weights()
    t0 = time.perf_counter()
    subs = mission_submaps(a.submaps)
    t_build = (time.perf_counter() - t0)
    assert all(len(s.points) == 8192 for s in subs), [len(s.points) for s in subs]
    mc = MatchingConfig()
    out = {"weights": wdesc, "embedding": {"threads": {}}, "gpu": None}
    rows = []
    threads = [int(t) for t in a.threads.split(",") if t]
    for n in threads:
        torch.set_num_threads(n)
        emb = SubmapEmbedder(weights_path=weights, num_threads=n)
        st = stage_times(emb, subs[0], a.repeats, lambda: None)
        out["embedding"]["threads"][str(n)] = st
        rows.append([f"CPU, {n} thread(s)", *(fmt_s(st[k]) for k in ("prepare", "phi", "keypoint_candidates", "psi",
                                                                    "chi", "total", "chi_all_points_once"))])
    if torch.cuda.is_available():
        embg = SubmapEmbedder(weights_path=weights, device="cuda")
        st = stage_times(embg, subs[0], a.repeats, torch.cuda.synchronize)
        out["gpu"] = st
        rows.append([f"GPU {torch.cuda.get_device_name(0)}", *(fmt_s(st[k]) for k in (
            "prepare", "phi", "keypoint_candidates", "psi", "chi", "total", "chi_all_points_once"))])

    # ---- per pair, side by side (1 thread: the pipeline's default embedding.num_threads)
    torch.set_num_threads(1)
    emb = SubmapEmbedder(weights_path=weights, num_threads=1)
    feats = [emb(s) for s in subs]
    pairs = [(i, j) for i in range(len(subs)) for j in range(i + 1, len(subs))]

    def cached(i, j):
        return match_features(feats[i], feats[j], subs[i].T_odom_submap, subs[j].T_odom_submap,
                              mc.weight_quantile, mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check)

    def rerun(i, j):
        fi, fj = emb(subs[i]), emb(subs[j])
        return match_features(fi, fj, subs[i].T_odom_submap, subs[j].T_odom_submap, mc.weight_quantile,
                              mc.descriptor_threshold, mc.depth_gate_m, mc.cross_check)

    t_cached = [median_time(lambda: cached(i, j), a.match_repeats) for i, j in pairs]
    n_rerun = min(len(pairs), max(a.repeats, 3))
    t_rerun = [median_time(lambda: rerun(i, j), 1) for i, j in pairs[:n_rerun]]
    n_matches = [cached(i, j).num_matches for i, j in pairs]
    cached_s, rerun_s = float(np.median(t_cached)), float(np.median(t_rerun))
    blas_default = cached_in_child(feats, subs, a.match_repeats, None)
    blas_one = cached_in_child(feats, subs, a.match_repeats, "1")
    out["pair"] = {"cached_s": cached_s, "rerun_s": rerun_s, "ratio": rerun_s / cached_s, "pairs": len(pairs),
                   "rerun_pairs_timed": n_rerun, "cached_max_s": float(np.max(t_cached)),
                   "matches_median": float(np.median(n_matches)),
                   "rerun_full_chi_s": 2 * out["embedding"]["threads"]["1"]["chi_all_points_once"] + rerun_s,
                   "cached_child_default_blas_s": blas_default, "cached_child_openblas_1_s": blas_one}
    save_json("pairs", out)

    p = out["pair"]
    text = header_md("Embedding and per-pair cost", "python bench/bench_pairs.py " + " ".join(sys.argv[1:]), info,
                     load0, [f"network: {wdesc}",
                             f"submaps: the first {len(subs)} of `tiny` seed 0 (8192 points, SubmapConfig defaults; "
                             f"simulate + build {t_build:.0f} s)",
                             f"medians of {a.repeats} repetitions (network), {a.match_repeats} (cached matching)"])
    text += "## Per-submap embedding (8192 points)\n\n"
    text += md_table(["device", "prepare (shuffle)", "φ features", "keypoint candidates (central + FPS 512)",
                      "ψ weights", "χ descriptors at 512", "SubmapEmbedder total", "χ at all 8192 points (once)"],
                     rows)
    if out["gpu"] is None:
        text += "\nGPU: none on this machine (`torch.cuda.is_available()` is False); no GPU row.\n"
    text += ("\n## Per candidate pair (1 torch thread, the pipeline default)\n\n"
             + md_table(["approach", "time per pair (median)", "ratio"], [
                 ["cached: `match_features` on the two cached SubmapFeatures (what the detector does)",
                  fmt_s(cached_s), "1x"],
                 ["re-run: SubmapEmbedder on both clouds + the same matching (original code, cheapest form)",
                  fmt_s(rerun_s), f"**{p['ratio']:.0f}x**"],
                 ["re-run with χ over all points of both clouds (`BathyNet.forward`-style) + matching",
                  fmt_s(p["rerun_full_chi_s"]), f"{p['rerun_full_chi_s'] / cached_s:.0f}x"],
                 ["cached, fresh process, default numpy BLAS threads", fmt_s(blas_default),
                  f"{rerun_s / blas_default:.0f}x"],
                 ["cached, fresh process, `OPENBLAS_NUM_THREADS=1`", fmt_s(blas_one), f"{rerun_s / blas_one:.0f}x"]])
             + f"\nGoal: cached ≥ 20x cheaper per pair — {'met' if p['ratio'] >= 20 else 'NOT met'} "
               f"({p['ratio']:.0f}x). {p['pairs']} pairs timed cached (max {fmt_s(p['cached_max_s'])}), "
               f"{n_rerun} re-run; median {p['matches_median']:.0f} matches per pair (weights: see above). The embedding "
               "is paid once per submap either way; with caching a new submap with C candidates costs "
               "1 embedding + C matchings instead of 2C embeddings + C matchings. numpy's OpenBLAS starts one thread per "
               "CPU; on a busy 2-core machine its small matrix products (the 154 x 154 descriptor distances) are "
               "far slower multi-threaded than with `OPENBLAS_NUM_THREADS=1` (last two rows).\n")
    write_md("pairs", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

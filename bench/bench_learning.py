"""Timings of the learned front-end → bench/results/learning.md.

  python bench/bench_learning.py [--threads 1] [--device cpu|cuda|auto] [--repeats 3]

Embedding: SubmapEmbedder on an 8192-point submap (random weights: timing does not depend on them).
Training: forward + backward + Adam step per positive pair (batch of B pairs, 2B clouds through φ).
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import median_time  # noqa: E402

from bathy_lc_ros.config.learning import DatasetConfig, ModelConfig, TrainConfig  # noqa: E402
from bathy_lc_ros.learning import ops  # noqa: E402
from bathy_lc_ros.learning.dataset import PairDataset, crop_clouds, pair_clouds, synthetic_survey  # noqa: E402
from bathy_lc_ros.learning.embed import SubmapEmbedder  # noqa: E402
from bathy_lc_ros.learning.model import BathyNet, count_parameters  # noqa: E402
from bathy_lc_ros.learning.train import SiameseTriplet, _step_args, resolve_device  # noqa: E402
from bathy_lc_ros.types import Submap  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="auto", choices=("cpu", "cuda", "auto"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "learning.md"))
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(0)
    mcfg, tcfg = ModelConfig(), TrainConfig()
    dcfg = DatasetConfig(num_clouds_train=12, max_pairs_train=50)
    pts, track = synthetic_survey(rng, size_m=(700.0, 400.0))
    t = time.perf_counter()
    clouds, cells = crop_clouds(pts, track, dcfg.num_clouds_train, dcfg, rng, "all")
    t_crop = (time.perf_counter() - t) / len(clouds)
    pairs = pair_clouds(clouds, cells, dcfg, 50, rng)
    rows = [("parameters", f"{count_parameters(BathyNet(mcfg)):,}"),
            ("dataset: crop + presample 16384 + FPS 8192, per cloud (CPU)", f"{t_crop:.2f} s")]

    x = torch.from_numpy(clouds[0].points)[None]
    rows.append(("FPS 8192 → 1639 (CPU)", f"{median_time(lambda: ops.farthest_point_sample(x, 1639), a.repeats):.3f} s"))
    c = ops.gather_points(x, ops.farthest_point_sample(x, 1639))
    rows.append(("ball query 1639 × 8192, r 10 m, K 64 (CPU)",
                 f"{median_time(lambda: ops.ball_query(x, c, 10.0, 64), a.repeats):.3f} s"))

    torch.manual_seed(0)
    net = BathyNet(mcfg)
    emb = SubmapEmbedder(model=net)
    sub = Submap(0, 0, np.eye(4), 0, 0, (clouds[0].points + clouds[0].centroid - [*clouds[0].centre_xy, 0])
                 .astype(np.float32))
    rows.append(("embedding per 8192-point submap (CPU, φ+ψ once, χ at 512)", f"{median_time(lambda: emb(sub), a.repeats):.3f} s"))

    devs = [torch.device("cpu")]
    dev = resolve_device(a.device)
    if dev.type == "cuda":
        devs.append(dev)
    ds = PairDataset(pairs, mcfg, tcfg, dcfg.cloud_radius_m)
    t = time.perf_counter()
    items = [ds[i % len(ds)] for i in range(a.batch)]
    rows.append(("triplet sampling + augmentation per pair (CPU, DataLoader side)",
                 f"{(time.perf_counter() - t) / a.batch:.3f} s"))
    batch = torch.utils.data.default_collate(items)
    n_trip = int(batch["valid"].sum()) * tcfg.negatives_per_anchor
    for d in devs:
        torch.manual_seed(0)
        model = SiameseTriplet(BathyNet(mcfg).to(d)).train()
        opt = torch.optim.Adam(model.parameters(), 1e-3)
        args = _step_args(batch, d)
        sync = torch.cuda.synchronize if d.type == "cuda" else (lambda: None)

        def step():
            out = model(*args)
            opt.zero_grad()
            out.loss.backward()
            opt.step()

        dt = median_time(step, a.repeats, sync)
        rows.append((f"train step per pair ({d.type}, batch {a.batch} pairs, {n_trip} triplets)",
                     f"{dt / a.batch:.3f} s"))
        if d.type == "cuda":
            model.eval()
            inp = torch.from_numpy(ds[0]["src_in"])[None].to(d) if not torch.is_tensor(ds[0]["src_in"]) \
                else ds[0]["src_in"][None].to(d)
            from bathy_lc_ros.learning.model import select_candidates
            cand = select_candidates(inp[..., :3], torch.zeros(1, 2, device=d), mcfg)
            with torch.no_grad():
                rows.append(("embedding per submap (cuda, φ+ψ, χ at 512)",
                             f"{median_time(lambda: model.net.embed_at(inp, cand), a.repeats, sync):.3f} s"))

    cpu = platform.processor() or platform.machine()
    hdr = (f"# Learned front-end timings\n\ntorch {torch.__version__}, {a.threads} CPU thread(s), {cpu}, "
           f"{torch.get_num_threads()} torch threads; devices: {', '.join(str(d) for d in devs)}; "
           f"median of {a.repeats}.\n\n| what | time |\n|---|---|\n")
    text = hdr + "".join(f"| {k} | {v} |\n" for k, v in rows)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

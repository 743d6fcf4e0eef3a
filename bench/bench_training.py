"""Training step time (CPU; GPU where available) with the training code itself (SiameseTriplet, PairDataset).

    source scripts/env.sh && python bench/bench_training.py [--repeats 3] [--batches 1,2,4] [--threads 1,2]

One step = DataLoader side (PairDataset items: triplet sampling + augmentation, collate) + forward (φ over the
2B clouds, ψ, χ at the anchors / positives / negatives, weighted triplet loss) + backward + Adam step, as in
``learning.train``. Pairs: the cached pairs of the project's training run (``runs/train_default/data``) when
present, else pairs cut from ``dataset.synthetic_survey``. Medians of the repetitions after one warm-up step.
Writes bench/results/training.md and out/bench/training.json.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import ROOT, fmt_s, header_md, machine_info, md_table, save_json, write_md  # noqa: E402

from bathy_lc_ros.config.learning import DatasetConfig, ModelConfig, TrainConfig  # noqa: E402
from bathy_lc_ros.learning.dataset import PairDataset, crop_clouds, load_pairs, pair_clouds, synthetic_survey  # noqa: E402
from bathy_lc_ros.learning.model import BathyNet, count_parameters  # noqa: E402
from bathy_lc_ros.learning.train import SiameseTriplet, _step_args  # noqa: E402


def get_pairs(n: int):
    cache = sorted((ROOT / "runs" / "train_default" / "data").glob("m*_train.npz"))
    for p in cache:
        try:
            pairs = [q for q in load_pairs(p) if q.positive]
        except Exception:  # noqa: BLE001 - a cache being written by the training run
            continue
        if len(pairs) >= n:
            return pairs[:n], f"cached training pairs `{p.relative_to(ROOT)}` (simulated `demo` missions)"
    rng = np.random.default_rng(0)
    dcfg = DatasetConfig(num_clouds_train=12, max_pairs_train=max(n, 8))
    pts, track = synthetic_survey(rng, size_m=(700.0, 400.0))
    clouds, cells = crop_clouds(pts, track, dcfg.num_clouds_train, dcfg, rng, "all")
    pairs = [q for q in pair_clouds(clouds, cells, dcfg, max(n, 8), rng) if q.positive]
    return (pairs * n)[:n], "pairs cut from `learning.dataset.synthetic_survey` (no training cache present)"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batches", default="1,2,4")
    ap.add_argument("--threads", default="1,2")
    a = ap.parse_args()
    info = machine_info()
    load0 = info["loadavg"]
    mcfg, tcfg = ModelConfig(), TrainConfig()
    batches = [int(b) for b in a.batches.split(",") if b]
    threads = [int(t) for t in a.threads.split(",") if t]
    pairs, pdesc = get_pairs(max(batches) * (a.repeats + 1))
    ds = PairDataset(pairs, mcfg, tcfg, 100.0)
    devices = [("cpu", t) for t in threads]
    if torch.cuda.is_available():
        devices.append(("cuda", None))
    rows, out = [], {"pairs": pdesc, "default_batch": 4, "rows": [], "parameters": count_parameters(BathyNet(mcfg))}
    for dev_name, nthr in devices:
        if nthr:
            torch.set_num_threads(nthr)
        dev = torch.device(dev_name)
        sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
        for B in batches:
            torch.manual_seed(0)
            model = SiameseTriplet(BathyNet(mcfg).to(dev), tcfg.margin, tcfg.weight_uniform_mix).train()
            opt = torch.optim.Adam(model.parameters(), tcfg.lr)
            parts = {"data": [], "forward": [], "backward": [], "optimizer": [], "step": []}
            n_trip = 0
            for r in range(a.repeats + 1):
                t0 = time.perf_counter()
                batch = torch.utils.data.default_collate([ds[(r * B + i) % len(ds)] for i in range(B)])
                args = _step_args(batch, dev)
                sync()
                t1 = time.perf_counter()
                res = model(*args)
                sync()
                t2 = time.perf_counter()
                opt.zero_grad()
                res.loss.backward()
                sync()
                t3 = time.perf_counter()
                opt.step()
                sync()
                t4 = time.perf_counter()
                if r == 0:
                    continue  # warm-up
                n_trip = int(res.num_triplets)
                for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                    parts[k].append(v)
            med = {k: float(np.median(v)) for k, v in parts.items()}
            label = f"{dev_name}" + (f", {nthr} thread(s)" if nthr else f" ({torch.cuda.get_device_name(0)})")
            out["rows"].append({"device": dev_name, "threads": nthr, "batch": B, "triplets": n_trip,
                                "step_s": med["step"], **{f"{k}_s": v for k, v in med.items()}})
            rows.append([label, B, n_trip, fmt_s(med["data"]), fmt_s(med["forward"]), fmt_s(med["backward"]),
                         fmt_s(med["optimizer"]), f"**{fmt_s(med['step'])}**", fmt_s(med["step"] / B)])
            print(rows[-1], flush=True)
    save_json("training", out)
    text = header_md("Training step time", "python bench/bench_training.py " + " ".join(sys.argv[1:]), info, load0,
                     [f"BathyNet {out['parameters']:,} parameters, ModelConfig / TrainConfig defaults "
                      f"({tcfg.triplets_per_pair} anchors x {tcfg.negatives_per_anchor} negatives per pair, "
                      f"8192 points per cloud)", f"data: {pdesc}", f"medians of {a.repeats} steps after 1 warm-up"])
    text += md_table(["device", "batch (pairs)", "triplets", "data (items + collate)", "forward", "backward",
                      "Adam step", "whole step", "per pair"], rows)
    if not torch.cuda.is_available():
        text += "\nGPU: none on this machine (`torch.cuda.is_available()` is False); no GPU rows.\n"
    write_md("training", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

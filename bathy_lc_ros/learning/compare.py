"""Weights against a training run's validation and held-out pairs: the "ship only if better" check.

    python -m bathy_lc_ros.learning.compare RUN_DIR [WEIGHTS ...] [--output FILE.json]

WEIGHTS: safetensors files or ``default`` (the shipped ones; the default when none is given). Each is evaluated
exactly as ``train`` evaluates an epoch (same pairs, same seeds, same precision measure) on the run's in-distribution
validation pairs and on each held-out family, so its numbers sit beside the run's epochs in its report.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def _val_pairs(run: Path, tag: str, i: int) -> list:
    from .dataset import load_pairs
    return load_pairs(run / "data" / f"{tag}{i}_val.npz")


def compare(run: Path, weights: list[str]) -> dict:
    from ..config.base import load_yaml
    from ..config.training_run import TrainingRunConfig
    from .dataset import PairDataset
    from .report import heldout_by_family
    from .train import evaluate
    from .weights import DEFAULT_WEIGHTS, load_model

    cfg = load_yaml(TrainingRunConfig, run / "run_config.yaml")
    tc, mc, R = cfg.learning.train, cfg.learning.model, cfg.learning.data.cloud_radius_m
    sets = {"validation": ([p for i in range(len(cfg.missions)) for p in _val_pairs(run, "m", i)], tc.seed + 1)}
    for i, spec in enumerate(cfg.heldout_missions):  # the run's per-mission sets, as train() evaluates them
        sets[spec] = (_val_pairs(run, "h", i), tc.seed + 2)
    torch.set_num_threads(tc.num_threads)
    out = {}
    for w in weights:
        path = DEFAULT_WEIGHTS if w == "default" else Path(w)
        net, meta = load_model(path)
        res = {}
        for name, (pairs, seed) in sets.items():
            dl = torch.utils.data.DataLoader(PairDataset(pairs, mc, tc, R, augment=False, seed=seed),
                                             tc.batch_size, shuffle=False)
            ev = evaluate(net, dl, tc, torch.device("cpu"), tc.max_val_pairs)
            res[name] = {"precision": ev["precision"], "val_pairs": ev["val_pairs"]}
        held = {spec: res[spec] for spec in cfg.heldout_missions}
        out[str(w)] = {"sets": res, "heldout_by_family": heldout_by_family({"heldout": held}), "metadata": meta}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("weights", nargs="*", default=["default"])
    p.add_argument("--output", type=Path)
    a = p.parse_args(argv)
    if not (a.run / "run_config.yaml").is_file():
        raise SystemExit(f"error: {a.run}: no run_config.yaml (not a `bathy-lc train` run folder)")
    res = compare(a.run, a.weights)
    text = json.dumps(res, indent=2)
    if a.output:
        a.output.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Install a training run's best weights as the shipped defaults and write the training report.

usage: python scripts/install_weights.py RUN_DIR   (RUN_DIR from `bathy-lc train --output RUN_DIR`)
Writes bathy_lc_ros/data/default_weights.{safetensors,json}, data/loss_curves.png and data/TRAINING.md.
"""
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "bathy_lc_ros" / "data"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(run: Path) -> None:
    hist = json.loads((run / "history.json").read_text())
    best = json.loads((run / "best.json").read_text())
    DATA.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "best.safetensors", DATA / "default_weights.safetensors")
    shutil.copyfile(run / "best.json", DATA / "default_weights.json")
    shutil.copyfile(run / "loss_curves.png", DATA / "loss_curves.png")
    summary = json.loads((run / "run_summary.json").read_text()) if (run / "run_summary.json").is_file() else {}
    cfg = (run / "run_config.yaml").read_text()
    epochs = hist["epochs"]
    from bathy_lc_ros.learning.dataset import load_pairs
    per = {f.stem: len(load_pairs(f)) for f in sorted((run / "data").glob("m*_*.npz"))}
    n_train = sum(1 for f in (run / "data").glob("m*_train.npz"))
    rows = "\n".join(
        f"| {e['epoch']} | {e['train_loss'] if e['train_loss'] is None else round(e['train_loss'], 4)} | "
        f"{e['val_loss']:.4f} | {e['precision']:.3f} | {e['precision_all']:.3f} | {e['chance']:.4f} | "
        f"{e['time_s'] / 60:.1f} |" for e in epochs)
    text = f"""# Training report of the shipped default weights

Simulated data only (the paper's Antarctic survey is not reachable from here).

- command: `bathy-lc train --config configs/train_default.yaml --output {run.relative_to(ROOT) if run.is_relative_to(ROOT) else run}`
  then `python scripts/install_weights.py {run.name if run.parent.name == 'runs' else run}`
- weights: best epoch by validation matching precision = epoch {best['metadata'].get('epoch')}
  (precision {best['metadata'].get('precision', float('nan')):.3f}, validation loss {best['metadata'].get('val_loss', float('nan')):.4f})
- data: {n_train} simulated training missions (`demo` preset, seeds 1001-1005, terrain mixes below), training and
  validation clouds cut from disjoint strips of each survey; pairs per mission and split: {json.dumps(per)}
  ({sum(v for k, v in per.items() if k.endswith('train'))} training / {sum(v for k, v in per.items() if k.endswith('val'))} validation pairs)
- hardware: {cpu_name()}, {os.cpu_count()} logical CPUs, CPU training (no GPU lent), 1 torch thread,
  machine shared with other jobs (epoch times below are wall-clock under that load)
- date: {time.strftime('%Y-%m-%d')}

| epoch | train loss | val loss | val precision (keypoints with a true counterpart) | val precision (all keypoints) | chance | epoch time [min] |
|---|---|---|---|---|---|---|
{rows}

"Precision" is the fraction of mutual-nearest-neighbour descriptor matches whose true positions lie within 2 m
(validation pairs, IoU 0.4-0.8). Epoch 0 is the untrained network.

![loss curves](loss_curves.png)

## Config
```yaml
{cfg}```
"""
    (DATA / "TRAINING.md").write_text(text)
    print(f"installed {DATA / 'default_weights.safetensors'} (epoch {best['metadata'].get('epoch')})")


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve())

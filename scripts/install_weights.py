#!/usr/bin/env python3
"""Install a training run's best weights as the shipped defaults and write the training report.

usage: python scripts/install_weights.py RUN_DIR [CONFIG]   (RUN_DIR from `bathy-lc train --config CONFIG
--output RUN_DIR`; CONFIG default configs/train_default.yaml, only named in the report)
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


def main(run: Path, config: str = "configs/train_default.yaml") -> None:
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
    from bathy_lc_ros.learning.report import epoch_table, heldout_by_family
    rows = epoch_table(hist)
    held = heldout_by_family(epochs[int(best["metadata"].get("epoch", 0))]) if epochs else {}
    held0 = heldout_by_family(epochs[0]) if epochs else {}
    held_line = ("- held-out families (never trained on), matching precision epoch 0 → shipped epoch: "
                 + ", ".join(f"{f} {held0.get(f, float('nan')):.3f} → {v:.3f}" for f, v in sorted(held.items()))
                 + "\n") if held else ""
    text = f"""# Training report of the shipped default weights

Simulated data only (the paper's Antarctic survey is not reachable from here).

- command: `bathy-lc train --config {config} --output {run.relative_to(ROOT) if run.is_relative_to(ROOT) else run}`
  then `python scripts/install_weights.py {run.relative_to(ROOT) if run.is_relative_to(ROOT) else run} {config}`
- weights: best epoch by validation matching precision = epoch {best['metadata'].get('epoch')}
  (precision {best['metadata'].get('precision', float('nan')):.3f}, validation loss {best['metadata'].get('val_loss', float('nan')):.4f})
{held_line}- data: {n_train} simulated training missions (config below), training and
  validation clouds cut from disjoint strips of each survey; pairs per mission and split: {json.dumps(per)}
  ({sum(v for k, v in per.items() if k.endswith('train'))} training / {sum(v for k, v in per.items() if k.endswith('val'))} validation pairs)
- hardware: {cpu_name()}, {os.cpu_count()} logical CPUs, CPU training (no GPU lent), 1 torch thread,
  machine shared with other jobs (epoch times below are wall-clock under that load)
- date: {time.strftime('%Y-%m-%d')}

{rows}

"Precision" is the fraction of mutual-nearest-neighbour descriptor matches whose true positions lie within 2 m
(validation pairs, IoU 0.4-0.8; keypoints with a true counterpart). Epoch 0 is the starting network (untrained, or
the weights a fine-tuning run started from).

![loss curves](loss_curves.png)

## Config
```yaml
{cfg}```
"""
    (DATA / "TRAINING.md").write_text(text)
    print(f"installed {DATA / 'default_weights.safetensors'} (epoch {best['metadata'].get('epoch')})")


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve(), *sys.argv[2:3])

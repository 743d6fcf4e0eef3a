"""Markdown report of a training run: per-epoch losses and matching precision, in distribution and per held-out set.

    python -m bathy_lc_ros.learning.report RUN_DIR [--output FILE.md]

Reads ``RUN_DIR/history.json`` (and ``run_config.yaml`` when present). Held-out sets (``heldout_missions`` of the
run) get one precision column each and a per-family mean; the best epoch is the one chosen on the training
missions' own validation strips (as ``best.safetensors``), never on the held-out sets.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def family(spec: str) -> str:
    """``'sandwaves:1201:sandwaves,fractal:0.1'`` → ``'sandwaves'`` (the preset names the family)."""
    return spec.split(":", 1)[0]


def heldout_by_family(epoch: dict) -> dict[str, float]:
    """Mean held-out precision per family of one epoch record (pairs-weighted)."""
    acc: dict[str, list[float]] = {}
    for spec, ev in (epoch.get("heldout") or {}).items():
        a = acc.setdefault(family(spec), [0.0, 0.0])
        a[0] += ev["precision"] * ev["val_pairs"]
        a[1] += ev["val_pairs"]
    return {f: s / n for f, (s, n) in acc.items() if n}


def epoch_table(history: dict) -> str:
    epochs = history["epochs"]
    fams = sorted({f for e in epochs for f in heldout_by_family(e)})
    head = ["epoch", "train loss", "val loss", "val precision", "val precision (all keypoints)", "chance",
            *[f"held out: {f}" for f in fams], "epoch time [min]"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in epochs:
        h = heldout_by_family(e)
        tl = "–" if e["train_loss"] is None else f"{e['train_loss']:.4f}"
        cells = [str(e["epoch"]), tl, f"{e['val_loss']:.4f}", f"{e['precision']:.3f}", f"{e['precision_all']:.3f}",
                 f"{e['chance']:.4f}", *[f"{h[f]:.3f}" if f in h else "–" for f in fams], f"{e['time_s'] / 60:.1f}"]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def best_epoch(history: dict) -> dict:
    """The epoch ``train`` saved as best.safetensors: highest in-distribution validation precision (first wins)."""
    trained = [e for e in history["epochs"] if e["epoch"] > 0] or history["epochs"]
    return max(trained, key=lambda e: (e["precision"], -e["epoch"]))


def run_report(run: Path) -> str:
    hist = json.loads((run / "history.json").read_text())
    best, base = best_epoch(hist), hist["epochs"][0]
    hb, h0 = heldout_by_family(best), heldout_by_family(base)
    lines = [f"# Training run `{run.name}` (SIMULATED missions)", "",
             f"Best epoch (in-distribution validation precision): {best['epoch']}, precision {best['precision']:.3f} "
             f"(epoch 0: {base['precision']:.3f}).", ""]
    if hb:
        lines += ["Held-out families at the best epoch vs epoch 0 (the starting weights): "
                  + ", ".join(f"{f} {h0.get(f, float('nan')):.3f} → {hb[f]:.3f}" for f in sorted(hb)) + ".", ""]
    lines += [epoch_table(hist), "",
              "Precision: fraction of mutual-nearest-neighbour descriptor matches (keypoints with a true counterpart)"
              " whose true positions lie within the match radius; held-out columns: pairs-weighted mean over the "
              "family's held-out missions (their validation strips; never trained on).", ""]
    cfg = run / "run_config.yaml"
    if cfg.is_file():
        lines += ["## Config", "```yaml", cfg.read_text().rstrip(), "```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--output", type=Path, help="write here (default: print)")
    a = p.parse_args(argv)
    if not (a.run / "history.json").is_file():
        raise SystemExit(f"error: {a.run}: no history.json (not a `bathy-lc train` run folder)")
    text = run_report(a.run)
    if a.output:
        a.output.parent.mkdir(parents=True, exist_ok=True)
        a.output.write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

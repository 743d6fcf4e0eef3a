"""Training loop: Siamese φ on source+target, ψ weights at anchors, χ at anchors/positives/negatives, weighted
triplet loss; Adam + ExponentialLR; validation loss and descriptor matching precision each epoch; resumable
checkpoints (safetensors only, no pickle); DistributedDataParallel under torchrun (gloo on CPU, nccl on CUDA).

Outputs in ``output_dir``: config.yaml, history.json, loss_curves.png, best.safetensors (+ .json, best
validation precision), final.safetensors, checkpoint/ (model, optimizer, state.json).

CLI: ``python -m bathy_lc_ros.learning.train --pairs DIR --output DIR [--config YAML] [--device cuda]``
(DIR holds pairs_train.npz / pairs_val.npz from ``dataset.save_pairs``; ``--synthetic`` makes a toy survey).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from ..config.base import dump_yaml, load_yaml
from ..config.learning import LearningConfig, TrainConfig
from . import ops
from .dataset import CloudPair, PairDataset
from .losses import weighted_triplet_loss
from .model import BathyNet, select_candidates
from .weights import load_weights_file, save_weights


class StepOut(NamedTuple):
    loss: Tensor  # () weighted triplet loss (0-valued but connected to every parameter if no triplet)
    num_triplets: Tensor  # () int
    frac_active: Tensor  # () fraction of triplets with a positive hinge
    d_pos: Tensor  # () mean ‖ξa − ξp‖
    d_neg: Tensor  # () mean ‖ξa − ξn‖
    weight_cv: Tensor  # () std/mean of the anchors' raw weights (≈0: ψ collapsed to uniform)


class SiameseTriplet(nn.Module):
    """The training forward (the module DDP wraps): batch dict from PairDataset → StepOut."""

    def __init__(self, net: BathyNet, margin: float = 1.0, uniform_mix: float = 0.1):
        super().__init__()
        self.net, self.margin, self.uniform_mix = net, margin, uniform_mix

    def forward(self, src_in: Tensor, tgt_in: Tensor, anchor: Tensor, positive: Tensor, negative: Tensor,
                valid: Tensor) -> StepOut:
        pts = torch.cat([src_in, tgt_in])  # shared φ: one pass over 2B clouds
        return self.loss_from_features(pts, self.net.features(pts), anchor, positive, negative, valid)

    def loss_from_features(self, pts: Tensor, zeta: Tensor, anchor: Tensor, positive: Tensor, negative: Tensor,
                           valid: Tensor) -> StepOut:
        """pts (2B, N, 4) = [sources; targets], zeta = φ(pts)."""
        B, M, G = negative.shape
        w_all = self.net.psi(zeta[:B])  # (B, N): ψ over whole source clouds (batch-norm stats as at inference)
        b, m = valid.nonzero(as_tuple=True)
        empty = b.numel() == 0
        if empty:  # keep the graph connected to all parameters (DDP), contribute nothing
            b = m = torch.zeros(1, dtype=torch.long, device=pts.device)
        a, p, n = anchor[b, m], positive[b, m], negative[b, m]  # (T0,), (T0,), (T0, G)
        T0 = a.numel()
        cloud = torch.cat([b, b + B, (b + B).repeat_interleave(G)])
        point = torch.cat([a, p, n.reshape(-1)])
        xi = self.net.chi(pts[..., :3], zeta, cloud, point)
        xi_a, xi_p, xi_n = xi[:T0], xi[T0:2 * T0], xi[2 * T0:]
        w = w_all[b, a]
        tl = weighted_triplet_loss(xi_a.repeat_interleave(G, 0), xi_p.repeat_interleave(G, 0), xi_n,
                                   w.repeat_interleave(G), self.margin, self.uniform_mix)
        scale = 0.0 if empty else 1.0
        cv = w.std() / w.mean().clamp(min=1e-12) if w.numel() > 1 else w.new_zeros(())
        return StepOut(tl.loss * scale, torch.tensor(0 if empty else T0 * G), (tl.hinge > 0).float().mean(),
                       tl.d_pos.mean(), tl.d_neg.mean(), cv.detach())


def _step_args(batch: dict[str, Tensor], device: torch.device) -> tuple[Tensor, ...]:
    keys = ("src_in", "tgt_in", "anchor", "positive", "negative", "valid")
    return tuple(batch[k].to(device, non_blocking=True) for k in keys)


# ---------------------------------------------------------------------------------------------- validation

def mutual_nn_precision(desc_s: Tensor, desc_t: Tensor, pos_s: Tensor, pos_t: Tensor, radius: float) -> tuple[int, int]:
    """Mutual-nearest-neighbour descriptor matches → (correct, total); correct if true distance < radius."""
    if len(desc_s) == 0 or len(desc_t) == 0:
        return 0, 0
    d = torch.cdist(desc_s, desc_t)
    j = d.argmin(1)
    i = d.argmin(0)
    mutual = i[j] == torch.arange(len(desc_s), device=d.device)
    s_idx = mutual.nonzero().squeeze(1)
    true_d = (pos_s[s_idx] - pos_t[j[s_idx]]).norm(dim=-1)
    return int((true_d < radius).sum()), int(len(s_idx))


@torch.no_grad()
def evaluate(net: BathyNet, loader, tcfg: TrainConfig, device: torch.device, max_pairs: int = 0) -> dict:
    """Validation loss + matching precision over candidate keypoints (central 73 % + FPS 512, both clouds).

    precision: MNN matches among keypoints that have a true counterpart within match_radius_m in the other
    cloud, fraction correct (chance ≈ ``chance``); precision_all: MNN over all candidates.
    """
    net.eval()
    model = SiameseTriplet(net, tcfg.margin, tcfg.weight_uniform_mix)
    losses, cnt = [], np.zeros(4, dtype=np.int64)  # correct, total (restricted), correct_all, total_all
    chance, seen = [], 0
    for batch in loader:
        src_in, tgt_in, anchor, positive, negative, valid = _step_args(batch, device)
        B = src_in.shape[0]
        pts = torch.cat([src_in, tgt_in])
        zeta = net.features(pts)
        out = model.loss_from_features(pts, zeta, anchor, positive, negative, valid)
        if int(out.num_triplets) > 0:
            losses.append(float(out.loss.detach()))
        cs = select_candidates(batch["src_xyz"].to(device), batch["src_centre"].to(device), net.cfg)
        ct = select_candidates(batch["tgt_xyz"].to(device), batch["tgt_centre"].to(device), net.cfg)
        es = net.descriptors_at(src_in, zeta[:B], cs)
        et = net.descriptors_at(tgt_in, zeta[B:], ct)
        ps = ops.gather_points(batch["src_xyz"].to(device), cs)
        pt = ops.gather_points(batch["tgt_xyz"].to(device), ct) + batch["offset"].to(device)[:, None]
        r = tcfg.match_radius_m
        for k in range(B):
            dd = torch.cdist(ps[k], pt[k])
            ms, mt = dd.min(1).values < r, dd.min(0).values < r
            c1, t1 = mutual_nn_precision(es[k][ms], et[k][mt], ps[k][ms], pt[k][mt], r)
            c2, t2 = mutual_nn_precision(es[k], et[k], ps[k], pt[k], r)
            cnt += [c1, t1, c2, t2]
            if int(mt.sum()) > 0:
                chance.append(1.0 / int(mt.sum()))
        seen += B
        if max_pairs and seen >= max_pairs:
            break
    return {"val_loss": float(np.mean(losses)) if losses else float("nan"),
            "precision": float(cnt[0] / cnt[1]) if cnt[1] else 0.0, "matches": int(cnt[1]),
            "precision_all": float(cnt[2] / cnt[3]) if cnt[3] else 0.0, "matches_all": int(cnt[3]),
            "chance": float(np.mean(chance)) if chance else 0.0, "val_pairs": seen}


# ---------------------------------------------------------------------------------------------- checkpoints

def _save_checkpoint(ckpt: Path, net: BathyNet, opt: torch.optim.Optimizer, sched, state: dict) -> None:
    ckpt.mkdir(parents=True, exist_ok=True)
    save_weights(net, ckpt / "model.safetensors", {"epoch": state["epoch"]})
    sd = opt.state_dict()
    tensors = {f"state.{i}.{k}": v.detach().cpu().contiguous() for i, st in sd["state"].items()
               for k, v in st.items() if isinstance(v, Tensor)}
    save_file(tensors or {"empty": torch.zeros(0)}, str(ckpt / "optimizer.safetensors"))
    state = dict(state, param_groups=sd["param_groups"], scheduler=sched.state_dict(),
                 torch_rng=torch.get_rng_state().tolist())
    tmp = ckpt / "state.json.tmp"
    tmp.write_text(json.dumps(state))
    tmp.replace(ckpt / "state.json")  # written last: a checkpoint is complete iff state.json exists


def _load_checkpoint(ckpt: Path, net: BathyNet, opt: torch.optim.Optimizer, sched) -> dict:
    lw = load_weights_file(ckpt / "model.safetensors")
    net.load_state_dict(lw.state_dict)
    state = json.loads((ckpt / "state.json").read_text())
    tens = load_file(str(ckpt / "optimizer.safetensors"))
    st: dict[int, dict] = {}
    for k, v in tens.items():
        if k.startswith("state."):
            _, i, name = k.split(".", 2)
            st.setdefault(int(i), {})[name] = v
    opt.load_state_dict({"state": st, "param_groups": state["param_groups"]})
    sched.load_state_dict(state["scheduler"])
    torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
    return state


def _plot(history: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = history["epochs"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if history["steps"]:
        s = np.array(history["steps"])
        ax[0].plot(s[:, 0], s[:, 1], alpha=0.3, label="train (step)")
    if ep:
        x = [e["global_step"] for e in ep]
        nan = float("nan")
        ax[0].plot(x, [nan if e["train_loss"] is None else e["train_loss"] for e in ep], "o-", label="train (epoch)")
        ax[0].plot(x, [e["val_loss"] for e in ep], "s-", label="validation")
        ax[1].plot([e["epoch"] for e in ep], [e["precision"] for e in ep], "o-", label="MNN precision (matchable)")
        ax[1].plot([e["epoch"] for e in ep], [e["precision_all"] for e in ep], "s-", label="MNN precision (all)")
        ax[1].plot([e["epoch"] for e in ep], [e["chance"] for e in ep], "k--", label="chance")
    ax[0].set(xlabel="step", ylabel="weighted triplet loss")
    ax[1].set(xlabel="epoch", ylabel="precision", ylim=(0, 1))
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- train

class TrainResult(NamedTuple):
    history: dict
    best_path: Path | None
    final_path: Path


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


def _dist_info() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def train(cfg: LearningConfig, pairs_train: list[CloudPair], pairs_val: list[CloudPair], output_dir: str | Path,
          device: str | None = None, resume: bool = True,
          heldout: dict[str, list[CloudPair]] | None = None) -> TrainResult:
    """Train BathyNet; returns the history and the paths of the best/final weights (rank 0 writes files).

    ``heldout``: named pair sets (e.g. terrain families never trained on) evaluated every epoch and recorded
    under ``heldout`` in each epoch's record; the best epoch is still chosen on ``pairs_val`` alone."""
    tc, mc = cfg.train, cfg.model
    rank, world, local = _dist_info()
    dev = resolve_device(device or tc.device)
    if world > 1 and not dist.is_initialized():
        if dev.type == "cuda":
            dev = torch.device("cuda", local)
            torch.cuda.set_device(dev)
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    torch.set_num_threads(tc.num_threads)
    torch.manual_seed(tc.seed)
    out = Path(output_dir)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        dump_yaml(cfg, out / "config.yaml")
    R = cfg.data.cloud_radius_m
    ds_tr = PairDataset(pairs_train, mc, tc, R, augment=True)
    ds_va = PairDataset(pairs_val, mc, tc, R, augment=False, seed=tc.seed + 1)
    if len(ds_tr) == 0:
        raise ValueError("no positive training pairs")
    sampler = torch.utils.data.DistributedSampler(ds_tr, world, rank, shuffle=True, seed=tc.seed) \
        if world > 1 else None
    g = torch.Generator().manual_seed(tc.seed)
    dl_kw = dict(num_workers=tc.num_workers, pin_memory=dev.type == "cuda", persistent_workers=tc.num_workers > 0)
    dl_tr = torch.utils.data.DataLoader(ds_tr, tc.batch_size, shuffle=sampler is None, sampler=sampler,
                                        generator=g, **dl_kw)
    dl_va = torch.utils.data.DataLoader(ds_va, tc.batch_size, shuffle=False, **dl_kw)
    dl_held = {name: torch.utils.data.DataLoader(PairDataset(p, mc, tc, R, augment=False, seed=tc.seed + 2),
                                                 tc.batch_size, shuffle=False)
               for name, p in (heldout or {}).items() if p}

    def held_eval() -> dict:
        return {name: {k: v for k, v in evaluate(net, dl, tc, dev, tc.max_val_pairs).items()
                       if k in ("precision", "precision_all", "val_loss", "val_pairs")}
                for name, dl in dl_held.items()}

    net = BathyNet(mc).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=tc.lr_decay)
    history = {"epochs": [], "steps": []}
    start_epoch, gstep, best = 0, 0, -1.0
    ckpt = out / "checkpoint"
    if resume and (ckpt / "state.json").is_file():
        st = _load_checkpoint(ckpt, net, opt, sched)
        start_epoch, gstep, best, history = st["epoch"] + 1, st["global_step"], st["best"], st["history"]
    elif tc.init_weights:  # fine-tuning
        from .weights import DEFAULT_WEIGHTS, check_state_dict
        src = DEFAULT_WEIGHTS if tc.init_weights == "default" else tc.init_weights
        state = load_weights_file(src).state_dict
        check_state_dict(net, state, str(src))
        net.load_state_dict(state)
    model = SiameseTriplet(net, tc.margin, tc.weight_uniform_mix)
    ddp = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None) \
        if world > 1 else model

    if rank == 0 and start_epoch == 0 and not history["epochs"]:  # baseline: the untrained network
        ev = evaluate(net, dl_va, tc, dev, tc.max_val_pairs)
        history["epochs"].append(dict(epoch=0, global_step=0, train_loss=None, weight_cv=None,
                                      lr=opt.param_groups[0]["lr"], time_s=0.0, steps=0, **ev,
                                      heldout=held_eval()))
        print(json.dumps(history["epochs"][-1]), flush=True)

    from ..progress import progress_bar  # a tqdm bar on a terminal, a line every 5 % in a log
    for epoch in range(start_epoch, tc.epochs):
        torch.manual_seed(tc.seed + 1000 * epoch)  # dropout masks reproducible after resume
        ds_tr.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        g.manual_seed(tc.seed + epoch)
        net.train()
        t0, losses, cvs = time.perf_counter(), [], []
        n_steps = len(dl_tr) if not tc.max_steps_per_epoch else min(len(dl_tr), tc.max_steps_per_epoch)
        bar = progress_bar(total=n_steps, desc=f"epoch {epoch + 1}/{tc.epochs}", unit="step", enabled=rank == 0,
                           mininterval=2.0)
        for i, batch in enumerate(dl_tr):
            if i >= n_steps:
                break
            so = ddp(*_step_args(batch, dev))
            opt.zero_grad(set_to_none=True)
            so.loss.backward()
            if tc.grad_clip_norm > 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), tc.grad_clip_norm)
            opt.step()
            gstep += 1
            if int(so.num_triplets) > 0:
                lv = float(so.loss.detach())
                losses.append(lv)
                cvs.append(float(so.weight_cv))
                history["steps"].append([gstep, lv])
            bar.set_postfix(loss=f"{np.mean(losses[-20:]) if losses else float('nan'):.3f}",
                            act=f"{float(so.frac_active):.2f}", wcv=f"{float(so.weight_cv):.2f}")
            bar.update(1)
        bar.close()
        sched.step()
        if world > 1:
            dist.barrier()
        if rank == 0:
            ev = evaluate(net, dl_va, tc, dev, tc.max_val_pairs)
            rec = dict(epoch=epoch + 1, global_step=gstep, train_loss=float(np.mean(losses)) if losses else None,
                       weight_cv=float(np.mean(cvs)) if cvs else 0.0, lr=opt.param_groups[0]["lr"],
                       time_s=time.perf_counter() - t0, steps=n_steps, **ev, heldout=held_eval())
            history["epochs"].append(rec)
            print(json.dumps(rec), flush=True)
            meta = {"epoch": epoch + 1, "precision": ev["precision"], "val_loss": ev["val_loss"]}
            if ev["precision"] > best:
                best = ev["precision"]
                save_weights(net, out / "best.safetensors", meta)
            save_weights(net, out / "final.safetensors", meta)
            (out / "history.json").write_text(json.dumps(history, indent=1))
            _plot(history, out / "loss_curves.png")
            _save_checkpoint(ckpt, net, opt, sched, dict(epoch=epoch, global_step=gstep, best=best, history=history))
        if world > 1:
            dist.barrier()
    if rank == 0 and not (out / "final.safetensors").is_file():
        save_weights(net, out / "final.safetensors", {"epoch": start_epoch})
    best_p = out / "best.safetensors"
    return TrainResult(history, best_p if best_p.is_file() else None, out / "final.safetensors")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", help="LearningConfig YAML (defaults otherwise)")
    ap.add_argument("--pairs", help="directory with pairs_train.npz / pairs_val.npz")
    ap.add_argument("--synthetic", action="store_true", help="generate pairs from a synthetic survey into --pairs")
    ap.add_argument("--output", required=True)
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"))
    ap.add_argument("--no-resume", action="store_true")
    a = ap.parse_args(argv)
    from .dataset import load_or_make_split, load_pairs, synthetic_survey

    cfg = load_yaml(LearningConfig, a.config)
    if a.synthetic:
        pts, track = synthetic_survey(np.random.default_rng(cfg.data.seed))
        split = load_or_make_split(a.pairs or Path(a.output) / "pairs", pts, track, cfg.data)
        tr, va = split.train, split.val
    elif a.pairs:
        tr = load_pairs(Path(a.pairs) / "pairs_train.npz")
        va = load_pairs(Path(a.pairs) / "pairs_val.npz")
    else:
        ap.error("give --pairs DIR or --synthetic")
    res = train(cfg, tr, va, a.output, a.device, resume=not a.no_resume)
    if dist.is_initialized():
        dist.destroy_process_group()
    print(f"best: {res.best_path}  final: {res.final_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

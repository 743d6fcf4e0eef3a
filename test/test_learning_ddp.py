"""DDP on 2 CPU ranks (gloo, 127.0.0.1) gives the same gradients as one process on the same data.

DDP averages the ranks' gradients; each rank normalises its triplet weights over its own minibatch and has
its own batch-norm statistics, so the single-process reference runs each rank's minibatch separately and
averages the gradients. Dropout is off to make the two runs comparable.
"""
import socket

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from safetensors.torch import load_file, save_file

from bathy_lc_ros.config.learning import ModelConfig, TrainConfig
from bathy_lc_ros.learning.model import BathyNet
from bathy_lc_ros.learning.train import SiameseTriplet

N, M, G = 128, 6, 2
CFG = ModelConfig(num_points=N, num_keypoints=16, nsample=16, chi_nsample=16, head_dropout=0.0)


def _batch(rank: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(100 + rank)
    xyz = torch.rand(4, N, 3, generator=g) * 100 - 50
    pts = torch.cat([xyz, torch.sin(xyz[..., 2:3])], -1)
    anchor = torch.randint(0, N, (2, M), generator=g)
    positive = torch.randint(0, N, (2, M), generator=g)
    negative = torch.randint(0, N, (2, M, G), generator=g)
    valid = torch.ones(2, M, dtype=torch.bool)
    valid[1, 4:] = False
    return pts[:2], pts[2:], anchor, positive, negative, valid


def _model() -> SiameseTriplet:
    torch.manual_seed(7)
    return SiameseTriplet(BathyNet(CFG), margin=TrainConfig().margin)


def _worker(rank: int, world: int, port: int, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        ddp = torch.nn.parallel.DistributedDataParallel(_model())
        ddp(*_batch(rank)).loss.backward()
        if rank == 0:
            save_file({k: p.grad.contiguous() for k, p in ddp.module.named_parameters()}, f"{out_dir}/grads.safetensors")
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_matches_single_process(tmp_path):
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    ddp_grads = load_file(str(tmp_path / "grads.safetensors"))
    torch.set_num_threads(1)
    ref = _model()
    for rank in range(2):
        (ref(*_batch(rank)).loss / 2).backward()
    assert set(ddp_grads) == {k for k, _ in ref.named_parameters()}
    for k, p in ref.named_parameters():
        assert torch.allclose(ddp_grads[k], p.grad, rtol=1e-4, atol=1e-6), k
    assert any(float(g.abs().max()) > 0 for g in ddp_grads.values())
    assert np.isfinite([float(g.abs().sum()) for g in ddp_grads.values()]).all()

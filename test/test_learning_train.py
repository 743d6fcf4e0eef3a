"""Training on a tiny synthetic dataset: pairs, triplets, loss finite and falling, outputs, resume."""
import json

import numpy as np
import pytest
import torch

from bathy_lc_ros.config.base import from_dict
from bathy_lc_ros.config.learning import DatasetConfig, LearningConfig, ModelConfig, TrainConfig
from bathy_lc_ros.learning.dataset import (PairDataset, iou_cells, load_pairs, make_split, save_pairs,
                                           synthetic_survey)
from bathy_lc_ros.learning.losses import weighted_triplet_loss
from bathy_lc_ros.learning.model import BathyNet
from bathy_lc_ros.learning.train import SiameseTriplet, _step_args, train
from bathy_lc_ros.learning.weights import load_model

torch.set_num_threads(1)
N = 256
DATA = DatasetConfig(points_per_cloud=N, presample_points=512, min_raw_points=N, num_clouds_train=10,
                     num_clouds_val=4, max_pairs_train=12, max_pairs_val=3, iou_cell_m=4.0)
MODEL = ModelConfig(num_points=N, num_keypoints=48, chi_nsample=32, nsample=16)
TRAIN = TrainConfig(batch_size=2, epochs=2, triplets_per_pair=16, lr=3e-3, max_val_pairs=3, seed=0)
CFG = LearningConfig(model=MODEL, train=TRAIN, data=DATA)


@pytest.fixture(scope="module")
def split():
    pts, track = synthetic_survey(np.random.default_rng(0), size_m=(900.0, 300.0), along_step_m=4.0,
                                  across_step_m=4.0)
    return make_split(pts, track, DATA)


def test_pairs_split_by_area(split, tmp_path):
    assert len(split.train) > 0 and len(split.val) > 0
    for p in split.train + split.val:
        assert p.positive and DATA.iou_min <= p.iou <= DATA.iou_max
        assert p.source.points.shape == (N, 3) and p.source.points.dtype == np.float32
        np.testing.assert_allclose(p.source.points.mean(0), 0, atol=1e-3)  # demeaned, centroid kept
    xs_tr = [c.centre_xy[0] for p in split.train for c in (p.source, p.target)]
    xs_va = [c.centre_xy[0] for p in split.val for c in (p.source, p.target)]
    assert max(xs_tr) + 2 * DATA.cloud_radius_m <= min(xs_va) + 1e-6  # no val cloud overlaps a train cloud
    path = save_pairs(tmp_path / "p.npz", split.train, DATA)
    back = load_pairs(path, DATA)
    assert len(back) == len(split.train)
    np.testing.assert_array_equal(back[0].target.points, split.train[0].target.points)
    with pytest.raises(ValueError, match="another DatasetConfig"):
        load_pairs(path, from_dict(DatasetConfig, {"seed": 5}))


def test_iou_cells():
    a, b = np.arange(10), np.arange(5, 20)
    assert iou_cells(a, b) == pytest.approx(5 / 20)


def test_triplets_are_true_correspondences(split):
    ds = PairDataset(split.train, MODEL, TRAIN, DATA.cloud_radius_m, augment=True)
    it = ds[0]
    v = it["valid"]
    assert v.any()
    a, p, n = it["anchor"][v], it["positive"][v], it["negative"][v]
    tgt = it["tgt_xyz"] + it["offset"]
    src = it["src_xyz"]
    assert ((src[a] - tgt[p]).norm(dim=-1) < TRAIN.positive_radius_m).all()
    assert ((src[a][:, None] - tgt[n]).norm(dim=-1) >= 2 * MODEL.chi_radius_m).all()
    assert torch.equal(ds[0]["src_in"], it["src_in"])  # seeded per (seed, epoch, index)
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["src_in"], it["src_in"])


def test_loss_weights_normalised():
    xi = torch.nn.functional.normalize(torch.randn(6, 8), dim=-1)
    w = torch.rand(6)
    r = weighted_triplet_loss(xi, xi, -xi, w, margin=1.0, uniform_mix=0.0)
    assert float(r.loss) == 0.0 and float(r.weights.sum()) == pytest.approx(1.0)
    r2 = weighted_triplet_loss(xi, -xi, xi, 10 * w, 1.0, 0.0)
    assert float(r2.loss) == pytest.approx(3.0)  # scale-invariant in w
    with pytest.raises(ValueError):
        weighted_triplet_loss(xi, xi, xi, w[:3])


def test_loss_falls_on_fixed_batch(split):
    torch.manual_seed(0)
    net = BathyNet(from_dict(ModelConfig, {"num_points": N, "num_keypoints": 48, "chi_nsample": 32, "nsample": 16,
                                            "head_dropout": 0.0}))
    ds = PairDataset(split.train, net.cfg, TRAIN, DATA.cloud_radius_m, augment=False)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    model = SiameseTriplet(net, 1.0)
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    losses = []
    for _ in range(8):
        out = model(*_step_args(batch, torch.device("cpu")))
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    assert all(np.isfinite(losses)) and losses[-1] < 0.8 * losses[0], losses


def test_train_writes_outputs_and_resumes(split, tmp_path):
    res = train(CFG, split.train, split.val, tmp_path, device="cpu")
    for f in ("config.yaml", "history.json", "loss_curves.png", "final.safetensors", "final.json",
              "checkpoint/state.json", "checkpoint/optimizer.safetensors"):
        assert (tmp_path / f).is_file(), f
    h = json.loads((tmp_path / "history.json").read_text())
    assert [e["epoch"] for e in h["epochs"]] == [0, 1, 2]  # epoch 0 = untrained baseline
    assert all(np.isfinite(e["train_loss"]) for e in h["epochs"][1:])
    assert 0.0 <= h["epochs"][-1]["precision"] <= 1.0
    load_model(res.final_path)
    cfg3 = from_dict(LearningConfig, {"model": {"num_points": N, "num_keypoints": 48, "chi_nsample": 32,
                                                "nsample": 16},
                                      "train": {"batch_size": 2, "epochs": 3, "triplets_per_pair": 16,
                                                "lr": 3e-3, "max_val_pairs": 3, "max_steps_per_epoch": 1},
                                      "data": {"points_per_cloud": N}})
    res3 = train(cfg3, split.train, split.val, tmp_path, device="cpu")  # resumes at epoch 3
    assert [e["epoch"] for e in res3.history["epochs"]] == [0, 1, 2, 3]


def test_fine_tune_starts_from_the_given_weights_and_reports_heldout_sets(split, tmp_path):
    first = train(CFG, split.train, split.val, tmp_path / "a", device="cpu")
    last = first.history["epochs"][-1]
    cfg = from_dict(LearningConfig, {**_cfg_dict(), "train": {**_cfg_dict()["train"], "epochs": 1,
                                                                "init_weights": str(first.final_path)}})
    res = train(cfg, split.train, split.val, tmp_path / "b", device="cpu", heldout={"held": split.val[:2]})
    e0, e1 = res.history["epochs"]
    # epoch 0 evaluates the loaded weights: the first run's last validation, exactly
    assert e0["precision"] == pytest.approx(last["precision"]) and e0["val_loss"] == pytest.approx(last["val_loss"])
    assert set(e0["heldout"]) == set(e1["heldout"]) == {"held"}
    assert e1["heldout"]["held"]["val_pairs"] == 2 and 0.0 <= e1["heldout"]["held"]["precision"] <= 1.0
    from bathy_lc_ros.learning.report import run_report
    text = run_report(tmp_path / "b")
    assert "held out: held" in text
    row1 = next(line for line in text.splitlines() if line.startswith("| 1 |"))
    assert f"| {e1['heldout']['held']['precision']:.3f} |" in row1
    bad = from_dict(LearningConfig, {**_cfg_dict(), "train": {**_cfg_dict()["train"],
                                                              "init_weights": str(tmp_path / "missing.safetensors")}})
    with pytest.raises(FileNotFoundError):
        train(bad, split.train, split.val, tmp_path / "c", device="cpu")


def _cfg_dict():
    from bathy_lc_ros.config.base import to_dict
    return to_dict(CFG)

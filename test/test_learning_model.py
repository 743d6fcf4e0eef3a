"""BathyNet shapes/determinism, safetensors weights (round trip + error cases), SubmapEmbedder."""
import pickle

import numpy as np
import pytest
import torch

from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.learning import LearningConfig, ModelConfig
from bathy_lc_ros.geometry import make_T, rot_z
from bathy_lc_ros.learning.embed import SubmapEmbedder
from bathy_lc_ros.learning.model import BathyNet, count_parameters, fuse_batchnorm, make_input, select_candidates
from bathy_lc_ros.learning.weights import WeightsError, WeightsNotFoundError, load_model, save_weights
from bathy_lc_ros.types import Submap

torch.set_num_threads(1)
N = 256
CFG = ModelConfig(num_points=N, num_keypoints=32)


def _disc(rng, n=N, radius=100.0):
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0, 2 * np.pi, size=n)
    x, y = r * np.cos(a), r * np.sin(a)
    return np.stack([x, y, -40 + 3 * np.sin(x / 15) + 2 * np.cos(y / 20)], axis=1)


def _input(rng, B=2):
    p = np.stack([_disc(rng) for _ in range(B)])
    xyz = torch.from_numpy(p - p.mean(1, keepdims=True)).float()
    return make_input(xyz, torch.from_numpy(-p[..., 2]).float(), 50.0)


def test_default_config_and_parameter_count():
    m = BathyNet(ModelConfig())
    assert 30_000 < count_parameters(m) < 60_000  # 39 489 with batch norm
    assert m.cfg.feature_dim == 32 and m.cfg.descriptor_dim == 32
    with pytest.raises(ConfigError, match="num_keypoints"):
        from_dict(ModelConfig, {"num_points": 100, "num_keypoints": 512})
    with pytest.raises(ConfigError, match="points_per_cloud"):
        from_dict(LearningConfig, {"data": {"points_per_cloud": 100}})


def test_forward_shapes_and_eval_determinism(rng):
    torch.manual_seed(0)
    m = BathyNet(CFG).eval()
    x = _input(rng)
    with torch.no_grad():
        a, b = m(x), m(x)
    assert a.features.shape == (2, N, 32) and a.weights.shape == (2, N) and a.descriptors.shape == (2, N, 32)
    for u, v in zip(a, b):
        assert torch.equal(u, v)
    assert (a.weights >= 0).all()
    torch.testing.assert_close(a.descriptors.norm(dim=-1), torch.ones(2, N))
    q = torch.tensor([[0, 5, 9], [1, 2, 3]])
    with torch.no_grad():
        e = m.embed_at(x, q)
    torch.testing.assert_close(e.descriptors, a.descriptors.gather(1, q[..., None].expand(-1, -1, 32)))
    torch.testing.assert_close(e.weights, a.weights.gather(1, q))


def test_bad_input_raises():
    m = BathyNet(CFG)
    with pytest.raises(ValueError, match=r"\(B, N, 4\)"):
        m(torch.zeros(2, N, 3))
    x = torch.zeros(1, N, 4)
    x[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        m(x)


def test_train_mode_backward(rng):
    m = BathyNet(CFG).train()
    out = m.embed_at(_input(rng), torch.randint(0, N, (2, 8)))
    (out.descriptors.sum() + out.weights.sum()).backward()
    assert all(p.grad is not None for p in m.parameters())


def test_candidates_are_central(rng):
    xyz = torch.from_numpy(_disc(rng)).float()[None]
    idx = select_candidates(xyz, torch.zeros(1, 2), CFG)
    assert idx.shape == (1, 32) and len(set(idx[0].tolist())) == 32
    r = xyz[0, :, :2].norm(dim=-1)
    assert r[idx[0]].max() <= r.sort().values[int(N * 0.73) - 1] + 1e-6


def test_weights_round_trip_and_errors(tmp_path, rng):
    m = BathyNet(CFG).eval()
    p = save_weights(m, tmp_path / "w.safetensors", {"epoch": 3})
    assert p.with_suffix(".json").is_file()
    m2, meta = load_model(p)
    assert meta == {"epoch": 3} and m2.cfg == CFG
    x = _input(rng, 1)
    with torch.no_grad():
        assert torch.equal(m(x).descriptors, m2.eval()(x).descriptors)
    p.with_suffix(".json").unlink()  # embedded copy of the sidecar still works
    assert load_model(p)[0].cfg == CFG

    with pytest.raises(WeightsNotFoundError, match="not found"):
        load_model(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(p.read_bytes()[:200])
    with pytest.raises(WeightsError, match="corrupted"):
        load_model(bad)
    for name, payload in [("pkl", pickle.dumps({"a": 1})), ("pt", None)]:
        f = tmp_path / f"{name}.safetensors"
        if payload is None:
            torch.save(m.state_dict(), f)
        else:
            f.write_bytes(payload)
        with pytest.raises(WeightsError, match="pickle"):
            load_model(f)
    other = BathyNet(ModelConfig(num_points=N, num_keypoints=32, chi_mlp=(32, 16)))
    with pytest.raises(WeightsError, match="chi.mlp.net.3.weight"):
        load_model(save_weights(other, tmp_path / "o.safetensors"), model_cfg=CFG)


def test_embedder(tmp_path, rng):
    torch.manual_seed(1)
    m = BathyNet(CFG)
    path = save_weights(m, tmp_path / "w.safetensors")
    pts = _disc(rng, 300)  # != N: resampled by FPS
    T = make_T(rot_z(0.7), [500.0, -200.0, -5.0])
    sub = Submap(id=1, stamp_ns=0, T_odom_submap=T, first_ping_stamp_ns=0, last_ping_stamp_ns=0,
                 points=(pts - [0, 0, -35]).astype(np.float32))
    emb = SubmapEmbedder(path, num_threads=1)
    f1, f2 = emb(sub), emb(sub)
    assert f1.keypoints.shape == (32, 3) and f1.weights.shape == (32,) and f1.descriptors.shape == (32, 32)
    assert f1.keypoints.dtype == np.float32 and f1.descriptors.dtype == np.float32
    np.testing.assert_array_equal(f1.descriptors, f2.descriptors)
    # keypoints are submap-frame points of the input
    d = np.linalg.norm(sub.points[None] - f1.keypoints[:, None], axis=-1).min(1)
    assert d.max() < 1e-5
    with pytest.raises(WeightsNotFoundError):
        SubmapEmbedder(tmp_path / "missing.safetensors")
    with pytest.raises(ValueError, match="points"):
        emb(Submap(2, 0, T, 0, 0, np.zeros((10, 3), np.float32)))


def test_fuse_batchnorm_keeps_outputs(rng):
    torch.manual_seed(3)
    m = BathyNet(CFG)
    with torch.no_grad():  # non-trivial running statistics and affine parameters
        for bn in (x for x in m.modules() if isinstance(x, torch.nn.BatchNorm1d)):
            bn.running_mean.uniform_(-1, 1)
            bn.running_var.uniform_(0.5, 2)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.5, 0.5)
    m.eval()
    f = fuse_batchnorm(m)
    assert not any(isinstance(x, torch.nn.BatchNorm1d) for x in f.modules())
    assert any(isinstance(x, torch.nn.BatchNorm1d) for x in m.modules())  # the original is untouched
    pts = torch.from_numpy(_disc(rng, N).astype(np.float32))[None]
    inp = torch.cat([pts, torch.zeros(1, N, 1)], dim=-1)
    with torch.no_grad():
        a, b = m(inp), f(inp)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-4)

"""Fast point-cloud ops (bathy_lc_ros.learning.ops) == their loop twins (ops_naive) on seeded inputs."""
import numpy as np
import pytest
import torch

from bathy_lc_ros.learning import ops, ops_naive

torch.set_num_threads(1)


def _cloud(rng, B, N, scale=10.0, dup=0):
    x = rng.uniform(-scale, scale, size=(B, N, 3))
    if dup:  # copy the first `dup` points onto later slots (duplicates)
        x[:, -dup:] = x[:, :dup]
    return x


@pytest.mark.parametrize("dup", [0, 10])
def test_fps_matches_naive(rng, dup):
    x = _cloud(rng, 2, 60, dup=dup)
    for start in (0, 7):
        ref = ops_naive.farthest_point_sample(x, 25, start)
        for backend in ("numpy", "torch"):
            fast = ops.farthest_point_sample(torch.from_numpy(x), 25, start_idx=start, backend=backend).numpy()
            np.testing.assert_array_equal(fast, ref)
        assert len(set(fast[0])) == 25


def test_fps_all_points_and_duplicates_last(rng):
    x = _cloud(rng, 1, 30, dup=5).astype(np.float32)
    for backend in ("numpy", "torch"):
        idx = ops.farthest_point_sample(torch.from_numpy(x), 30, backend=backend)[0].numpy()
        assert sorted(idx[:25].tolist()) == list(range(25))  # distinct points come before any duplicate


def test_fps_random_start_seeded(rng):
    x = torch.from_numpy(_cloud(rng, 3, 50))
    a = ops.farthest_point_sample(x, 10, None, torch.Generator().manual_seed(3))
    b = ops.farthest_point_sample(x, 10, None, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_fps_bad_input():
    with pytest.raises(ValueError):
        ops.farthest_point_sample(torch.zeros(1, 5, 3), 6)
    with pytest.raises(ValueError):
        ops.farthest_point_sample(torch.zeros(5, 3), 2)


@pytest.mark.parametrize("k", [4, 16, 200])  # 200 > N: every ball has fewer than k points
def test_ball_query_matches_naive(rng, k):
    x = _cloud(rng, 2, 120, dup=8)
    c = np.concatenate([x[:, :20], rng.uniform(-30, 30, size=(2, 5, 3))], axis=1)  # some empty balls
    fast = ops.ball_query(torch.from_numpy(x), torch.from_numpy(c), 4.0, k, chunk=7)
    idx, cnt = ops_naive.ball_query(x, c, 4.0, k)
    np.testing.assert_array_equal(fast.idx.numpy(), idx)
    np.testing.assert_array_equal(fast.count.numpy(), cnt)


def test_ball_query_boundary_is_strict():
    x = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]], dtype=torch.float64)
    bq = ops.ball_query(x, x[:, :1], 1.0, 3)
    assert bq.idx.tolist() == [[[0, 0, 0]]] and bq.count.tolist() == [[1]]


def test_gather_and_group(rng):
    x = rng.normal(size=(2, 10, 3))
    f = rng.normal(size=(2, 10, 5))
    idx = rng.integers(0, 10, size=(2, 4, 3))
    np.testing.assert_array_equal(ops.gather_points(torch.from_numpy(f), torch.from_numpy(idx)).numpy(),
                                  ops_naive.gather_points(f, idx))
    g = ops.group_points(torch.from_numpy(x), torch.from_numpy(f), torch.from_numpy(x[:, :4]), torch.from_numpy(idx))
    assert g.shape == (2, 4, 3, 8)
    np.testing.assert_allclose(g[..., 5:].numpy(), ops_naive.gather_points(x, idx) - x[:, :4, None])


@pytest.mark.parametrize("k", [1, 3])
def test_interpolate_matches_naive(rng, k):
    dst = _cloud(rng, 2, 40)
    src = np.concatenate([dst[:, :6], _cloud(rng, 2, 6)], axis=1)  # some dst points coincide with src
    f = rng.normal(size=(2, 12, 4))
    fast = ops.interpolate_knn(torch.from_numpy(dst), torch.from_numpy(src), torch.from_numpy(f), k=k)
    np.testing.assert_allclose(fast.numpy(), ops_naive.interpolate_knn(dst, src, f, k=k), rtol=1e-10, atol=1e-12)
    i_fast = ops.knn(torch.from_numpy(dst), torch.from_numpy(src), k).idx.numpy()
    np.testing.assert_array_equal(i_fast, ops_naive.knn(dst, src, k)[0])


def test_knn_ties_pick_lower_index():
    ref = torch.tensor([[[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], [5.0, 0, 0]]])
    assert ops.knn(torch.zeros(1, 1, 3), ref, 3).idx.tolist() == [[[0, 1, 2]]]


def test_interpolate_single_source_broadcasts():
    f = torch.randn(2, 1, 5)
    out = ops.interpolate_knn(torch.randn(2, 7, 3), torch.zeros(2, 1, 3), f, k=1)
    assert out.shape == (2, 7, 5) and torch.equal(out[:, 3], f[:, 0])


def test_interpolate_gradient_flows():
    f = torch.randn(1, 8, 2, requires_grad=True)
    ops.interpolate_knn(torch.randn(1, 5, 3), torch.randn(1, 8, 3), f).sum().backward()
    assert f.grad is not None and torch.isfinite(f.grad).all()


@pytest.mark.parametrize("k", [1, 3])
def test_knn_windowed_matches_naive(rng, k):
    q = _cloud(rng, 2, 90, scale=50.0)
    ref = np.concatenate([_cloud(rng, 2, 30, scale=50.0), _cloud(rng, 2, 10, scale=2.0)], axis=1)  # uneven density
    ref[:, -3:] = ref[:, :3]  # duplicates in ref
    fast = ops.knn(torch.from_numpy(q), torch.from_numpy(ref), k, chunk=5)
    idx, d2 = ops_naive.knn(q, ref, k)
    np.testing.assert_array_equal(fast.idx.numpy(), idx)
    np.testing.assert_allclose(fast.dist2.numpy(), d2, rtol=1e-9, atol=1e-9)


def test_brute_force_path_matches(rng, monkeypatch):
    """The GPU code path (no x windows), exercised on CPU."""
    x = _cloud(rng, 2, 80, dup=5)
    c = x[:, :30]
    ref_bq = ops.ball_query(torch.from_numpy(x), torch.from_numpy(c), 5.0, 8)
    ref_knn = ops.knn(torch.from_numpy(x), torch.from_numpy(c), 3, chunk=9)
    monkeypatch.setattr(ops, "WINDOWED_CPU", False)
    bq = ops.ball_query(torch.from_numpy(x), torch.from_numpy(c), 5.0, 8)
    kn = ops.knn(torch.from_numpy(x), torch.from_numpy(c), 3, chunk=9)
    assert torch.equal(bq.idx, ref_bq.idx) and torch.equal(kn.idx, ref_knn.idx)

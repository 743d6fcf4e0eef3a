"""EmbedAhead: background embedding hands submaps back in order, with the same features as in line."""
import threading
import time

import numpy as np
import pytest

from bathy_lc_ros.pipeline.embed_ahead import EmbedAhead
from bathy_lc_ros.types import Submap, SubmapFeatures


def submap(i: int) -> Submap:
    pts = np.random.default_rng(i).normal(size=(32, 3)).astype(np.float32)
    return Submap(id=i, stamp_ns=i, T_odom_submap=np.eye(4), first_ping_stamp_ns=i, last_ping_stamp_ns=i,
                  points=pts)


def fake_embed(s: Submap) -> SubmapFeatures:
    time.sleep(0.002 * (s.id % 3))  # uneven durations
    p = s.points[:4]
    return SubmapFeatures(keypoints=p, weights=np.full(4, s.id, np.float32), descriptors=p * 2)


@pytest.mark.parametrize("background", [True, False])
def test_order_and_features_as_in_line(background):
    ahead = EmbedAhead(fake_embed, background=background, max_pending=3)
    got = []
    for i in range(12):
        ahead.submit(submap(i))
        got += list(ahead.ready())
        assert len(ahead._pending) <= 3 + 1
    got += list(ahead.drain())
    ahead.close()
    assert [s.id for s in got] == list(range(12))
    for s in got:
        ref = fake_embed(submap(s.id))
        np.testing.assert_array_equal(s.features.descriptors, ref.descriptors)
        assert s.features.weights[0] == s.id
    assert ahead.time_s > 0


def test_worker_error_is_raised_in_the_caller():
    def bad(s):
        raise ValueError(f"submap {s.id}: boom")
    ahead = EmbedAhead(bad, background=True)
    ahead.submit(submap(7))
    with pytest.raises(ValueError, match="submap 7: boom"):
        list(ahead.drain())
    ahead.close()


def test_abandon_returns_every_waiting_submap():
    gate = threading.Event()

    def slow(s):
        gate.wait(5)
        return fake_embed(s)
    ahead = EmbedAhead(slow, background=True, max_pending=10)
    for i in range(4):
        ahead.submit(submap(i))
    left = ahead.abandon()
    gate.set()
    ahead.close()
    assert [s.id for s in left] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="max_pending"):
        EmbedAhead(fake_embed, max_pending=0)


def test_pipeline_results_identical_with_and_without_background(tmp_path_factory):
    import torch

    from bathy_lc_ros.config.base import from_dict
    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.learning.embed import SubmapEmbedder
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.pipeline import OfflinePipeline
    from bathy_lc_ros.sim.mission import simulate_mission, write_mission_bag
    from bathy_lc_ros.sim.presets import get_preset, replace_section

    bag = tmp_path_factory.mktemp("ahead") / "mission"
    cfg = replace_section(get_preset("tiny"), survey=dict(odom_rate_hz=2.0, num_lines=2, line_length_m=300.0,
                                                          num_revisit_lines=1),
                          mbes=dict(num_beams=128, intensity=False))
    write_mission_bag(simulate_mission(cfg, 3), bag, figure=False)
    torch.manual_seed(0)
    net = BathyNet(ModelConfig(num_points=1024, num_keypoints=128))
    runs = []
    for background in (True, False):
        pc = from_dict(PipelineConfig, {"submaps": {"num_points": 1024, "presample_points": 2048,
                                                    "min_points": 1500, "downsample": "grid"},
                                        "embedding": {"worker": "thread" if background else "none"},
                                        "detection": {"matching": {"min_matches": 3}}})
        res = OfflinePipeline(pc, embed=SubmapEmbedder(model=net)).run(bag, None, progress=False)
        runs.append(res)
    a, b = runs
    assert len(a.submaps) >= 5 and [s.id for s in a.submaps] == [s.id for s in b.submaps]
    for sa, sb in zip(a.submaps, b.submaps):
        np.testing.assert_array_equal(sa.features.descriptors, sb.features.descriptors)
    assert a.detector_stats["candidates_tested"] == b.detector_stats["candidates_tested"] > 0
    assert [(c.target_id, c.source_id) for c in a.closures] == [(c.target_id, c.source_id) for c in b.closures]
    for ca, cb in zip(a.closures, b.closures):
        np.testing.assert_array_equal(ca.T_target_source, cb.T_target_source)
    assert a.detector_stats["time_s"]["embed"] > 0 and b.detector_stats["time_s"]["embed"] > 0


def test_worker_process_matches_in_process_and_reports_bad_weights(tmp_path):
    import torch

    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.embed import SubmapEmbedder
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import WeightsError, save_weights

    torch.manual_seed(0)
    path = save_weights(BathyNet(ModelConfig(num_points=256, num_keypoints=32)), tmp_path / "w.safetensors")
    ref = SubmapEmbedder(weights_path=path)
    ahead = EmbedAhead(None, worker_kwargs=dict(weights_path=str(path)), num_workers=2)  # taking turns
    ahead.wait_ready()
    subs = []
    for i in range(3):
        s = submap(i)
        s.points = np.random.default_rng(i).uniform(-50, 50, (300, 3)).astype(np.float32)
        subs.append(s)
        ahead.submit(s)
    got = list(ahead.drain())
    ahead.close()
    assert [s.id for s in got] == [0, 1, 2] and ahead.time_s > 0
    for s in got:
        np.testing.assert_array_equal(s.features.descriptors, ref(s).descriptors)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(path.read_bytes()[:100])
    ahead = EmbedAhead(None, worker_kwargs=dict(weights_path=str(bad)))
    with pytest.raises(WeightsError, match="corrupted"):
        ahead.wait_ready()
    ahead.close()
    ahead = EmbedAhead(None, worker_kwargs=dict(weights_path=str(path)))
    ahead.submit(Submap(id=9, stamp_ns=0, T_odom_submap=np.eye(4), first_ping_stamp_ns=0, last_ping_stamp_ns=0,
                        points=np.zeros((10, 3), np.float32)))  # too few points: the embedder's ValueError
    with pytest.raises(ValueError, match="submap 9"):
        list(ahead.drain())
    ahead.close()


def test_submit_does_not_wait_for_the_worker_to_finish_the_previous_submap(tmp_path):
    """A submap is bigger than a pipe holds: the worker reads requests ahead, so the caller's submit returns while
    the worker still embeds the previous ones (before, each submit blocked for one embedding: 5.9 s of 57 on tiny)."""
    import torch

    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import save_weights

    torch.manual_seed(0)
    path = save_weights(BathyNet(ModelConfig()), tmp_path / "w.safetensors")  # full size: ~0.1-0.3 s per submap
    ahead = EmbedAhead(None, worker_kwargs=dict(weights_path=str(path), num_threads=1))
    ahead.wait_ready()
    subs = []
    for i in range(4):
        s = submap(i)
        s.points = np.random.default_rng(i).uniform(-50, 50, (20000, 3)).astype(np.float32)  # 240 kB
        subs.append(s)
    t0 = time.perf_counter()
    for s in subs:
        ahead.submit(s)
    t_submit = time.perf_counter() - t0
    got = list(ahead.drain())
    ahead.close()
    assert [s.id for s in got] == [0, 1, 2, 3] and all(s.features is not None for s in got)
    assert t_submit < 0.3 * ahead.time_s, (t_submit, ahead.time_s)

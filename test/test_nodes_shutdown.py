"""Nothing lost at shutdown: the three installed nodes on a bag that ends right after its last ping, stopped with
SIGINT one after the other (builder, detector, back-end), as `ros2 launch` / Ctrl-C stop them.

- the builder never flushes on its own here (``ros.flush_idle_s: 0``): its last, partial submaps reach the
  subscribers only because SIGINT makes it flush them; with them the nodes' submaps equal `bathy-lc process`'s;
- the detector finishes the submaps still queued (or reports how many it drops: its log says which);
- the back-end publishes at most once an hour here (``ros.path_period_s: 3600``): the final /slam/path,
  /slam/submap_poses, /loop_closures/markers and /slam/map_cloud come from its shutdown publish.
Plus the node logic without ROS: intake never waits for an iSAM2 update; the cores' shutdown paths.
"""
from __future__ import annotations

import re
import signal
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from conftest import ros_env
from helpers.missions import rewritten_copy
from helpers.processed import FAST, random_weights
from helpers.ros_procs import Listener, Proc, node
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader

DOMAIN = 73


@pytest.fixture(scope="module")
def cut_bag(tmp_path_factory):
    """The `two_lines` mission cut right after its last ping (+ the one DR sample that covers it)."""
    from helpers.missions import two_lines

    src = two_lines(tmp_path_factory)
    with BagReader(src) as r:
        last_ping = max(m.stamp_ns for m in r.messages(["/mbes/pings"]))
        dr_after = min(m.stamp_ns for m in r.messages(["/dr/odom"]) if m.stamp_ns >= last_ping)
    d = tmp_path_factory.mktemp("shutdown")
    bag = rewritten_copy(src, d / "cut", drop=lambda topic, msg: M.stamp_ns(msg.header.stamp) > dr_after
                         if topic != "/tf_static" else False)
    return bag, d


@pytest.fixture(scope="module")
def offline(cut_bag):
    from bathy_lc_ros.config.base import from_dict
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.pipeline import OfflinePipeline

    bag, d = cut_bag
    weights = random_weights(d / "w.safetensors")
    cfg = from_dict(PipelineConfig, {**FAST, "embedding": {"weights": str(weights)}})
    res = OfflinePipeline(cfg).run(bag, None, progress=False)
    return res, weights


@pytest.mark.timeout(300)
def test_sigint_loses_nothing(cut_bag, offline, tmp_path):
    bag, _ = cut_bag
    res, weights = offline
    n = len(res.submaps)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        **FAST, "embedding": {"weights": str(weights), "num_threads": 1},
        "viz": {"cloud_period_s": 3600.0},
        "ros": {"flush_idle_s": 0.0, "path_period_s": 3600.0, "sensor_qos_depth": 30000, "diagnostics_period_s": 0.5,
                "shutdown_timeout_s": 30.0}}}}))
    env = ros_env(DOMAIN)
    logs = tmp_path / "logs"
    logs.mkdir()
    listener = Listener(env, logs, timeout_s=280)
    p = ["--params-file", str(params)]
    backend, detector, builder = (node(x, env, logs, *p) for x in ("backend", "detector", "submap_builder"))
    procs = [backend, detector, builder]
    try:
        assert listener.wait(lambda: listener.of("ready"), 60, procs)
        with BagReader(bag) as r:
            n_pings = r.message_count("/mbes/pings")
        replay = Proc("replay", [sys.executable, "-m", "bathy_lc_ros", "replay", str(bag), "--rate", "0",
                                 "--qos-depth", "30000", "--wait-for", "/mbes/pings", "/dr/odom=3",
                                 "--wait-timeout", "90"], env, logs)
        b = lambda: listener.diagnostics("submap_builder")  # noqa: E731
        assert listener.wait(lambda: not replay.alive() and int(b().get("processed.pings", 0)) == n_pings, 150,
                             procs), (b(), replay.log())
        assert replay.p.wait(10) == 0, replay.log()
        held = len(listener.of("submaps"))
        assert held < n, f"the builder emitted all {n} submaps before its shutdown: the test would prove nothing"
        # SIGINT to the builder and the detector at once (as ros2 launch does): the builder flushes its partial
        # submaps, the detector takes them in and finishes them before it stops
        for x in (builder, detector):
            x.p.send_signal(signal.SIGINT)
        for x in (builder, detector):  # (not Proc.stop: a second SIGINT means "hurry", skip the waiting)
            assert x.p.wait(60) == 0, x.log()
        assert "submap(s) built and flushed" in builder.log()
        dlog = detector.log(20000)
        assert re.search(r"stopping: \d+ queued submap\(s\) finished at shutdown; 0 queued submap\(s\) dropped; "
                         rf"{n} submaps processed in all", dlog), dlog[-3000:]
        assert listener.wait(lambda: len(listener.of("submaps")) == n, 30, [backend]), \
            (len(listener.of("submaps")), n, builder.log())
        paths_before = len(listener.of("path"))
        assert backend.stop(60) == 0, backend.log()
        assert "final estimate published" in backend.log()
        time.sleep(1.0)
    finally:
        for x in procs:
            x.stop()
        listener.stop()
    # every submap and every closure of `process`, nothing lost at either end
    got = {d["id"]: d for d in listener.of("submaps")}
    assert sorted(got) == sorted(s.id for s in res.submaps)
    offline_pairs = sorted((lc.source_id, lc.target_id) for lc in res.closures)
    ros_pairs = sorted((d["source_id"], d["target_id"]) for d in listener.of("loop_closures"))
    assert set(offline_pairs) <= set(ros_pairs), (offline_pairs, ros_pairs)
    # the back-end's final publish: every submap centre in the path, markers at the final poses, the cloud
    assert len(listener.of("path")) > paths_before
    path = listener.of("path")[-1]
    assert {s.stamp_ns for s in res.submaps} <= set(path["stamps"])
    poses = listener.of("submap_poses")[-1]
    assert poses["n"] == n
    centre = dict(zip(sorted(got), poses["xyz"]))
    markers = listener.of("markers")[-1]
    assert markers["frame"] in ([], ["map"]) and len(markers["lines"]) >= len(offline_pairs)
    for ln in markers["lines"]:
        s, t = map(int, ln["text"].split(":")[0].split(" -> "))
        np.testing.assert_allclose(ln["points"], [centre[s], centre[t]], atol=1e-6)
    cloud = listener.of("map_cloud")[-1]
    assert cloud["frame"] == "map" and cloud["n"] > 1000 and cloud["fields"] == ["x", "y", "z"]


# ------------------------------------------------------------------------------------------- without ROS
def test_backend_intake_never_waits_for_the_graph():
    """While the worker is inside a (slow) iSAM2 update, submit() returns at once."""
    from bathy_lc_ros import geometry as geo
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.nodes.backend_core import BackendCore
    from bathy_lc_ros.nodes.diagnostics import Counters
    from bathy_lc_ros.nodes.params import RosConfig
    from bathy_lc_ros.types import Submap

    core = BackendCore(PipelineConfig(), RosConfig(), Counters())
    inside, release = threading.Event(), threading.Event()
    real = core.graph.add_submap

    def slow_add(*a, **kw):
        inside.set()
        release.wait(10)
        return real(*a, **kw)

    core.graph.add_submap = slow_add
    T0 = 1_700_000_000 * 10**9
    sub = lambda i: M.submap_msg(Submap(i, T0 + i * 10**10, geo.make_T(t=[20.0 * i, 0, -50]), T0, T0,  # noqa
                                        np.zeros((10, 3), np.float32), travelled_m=20.0 * i))
    core.submit("submaps", sub(0))
    worker = threading.Thread(target=core.step)
    worker.start()
    assert inside.wait(10)
    t0 = time.perf_counter()
    for i in range(1, 50):
        core.submit("submaps", sub(i))
        core.submit("odom", M.odometry(T0 + i * 10**9, geo.make_T(t=[2.0 * i, 0, -50])))
    dt = time.perf_counter() - t0
    release.set()
    worker.join(10)
    assert dt < 0.5, f"intake waited {dt:.2f} s for the graph"
    assert core.inbox == 98 and len(core.order) == 1
    core.step()
    assert core.inbox == 0 and len(core.order) == 50
    with pytest.raises(ValueError):
        core.submit("pings", None)


def test_backend_core_viz_outputs_follow_the_graph():
    from bathy_lc_ros import geometry as geo
    from bathy_lc_ros.products import viewer as viz
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.nodes.backend_core import BackendCore
    from bathy_lc_ros.nodes.diagnostics import Counters
    from bathy_lc_ros.nodes.params import RosConfig
    from bathy_lc_ros.types import LoopClosure, Submap

    core = BackendCore(PipelineConfig(), RosConfig(), Counters())
    T0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(0)
    subs = [Submap(i, T0 + i * 10**10, geo.make_T(t=[20.0 * i, 0, -50]), T0, T0,
                   rng.uniform(-30, 30, (500, 3)).astype(np.float32), travelled_m=20.0 * i) for i in range(5)]
    for s in subs:
        core.submit("submaps", M.submap_msg(s))
    lc = LoopClosure(4, 0, subs[4].stamp_ns, subs[0].stamp_ns, geo.inv(subs[0].T_odom_submap) @ subs[4].T_odom_submap,
                     np.eye(6) * 0.01, 10, 1.0, 0.5)
    core.submit("loop_closures", M.loop_closure_msg(lc))
    core.step()
    ma = core.closure_markers(T0)
    lines = [m for m in ma.markers if m.ns == viz.NS_LINES]
    assert len(lines) == 1 and lines[0].text == "4 -> 0: kept"
    ids, poses = core.submap_poses()
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in lines[0].points], [poses[4][:3, 3], poses[0][:3, 3]])
    pts = core.map_cloud()
    assert len(pts) > 500 and pts[:, 0].max() > 80 + 20  # the last submap's points, through its pose


def test_builder_core_finish_flushes_partial_submaps():
    from test_nodes_common import (NS, odom_msg, ping_msg, reference_submaps, ros_cfg, small_cfg, survey,
                                   tf_static_msg)
    from bathy_lc_ros.nodes.builder_core import BuilderCore
    from bathy_lc_ros.nodes.diagnostics import Counters

    cfg = small_cfg()
    odom, pings = survey()
    want = reference_submaps(cfg, odom, pings)
    core = BuilderCore(cfg, ros_cfg(flush_idle_s=0.0), Counters())
    core.add_tf_static(tf_static_msg())
    out, k = [], 0
    for s, pts in pings:  # DR half a second ahead, as a live stream; the stream ends right after the last ping
        while k < len(odom) and odom[k][0] <= s + NS // 2:
            core.add_odometry(odom_msg(*odom[k]))
            k += 1
        core.add_ping(ping_msg(s, pts))
        out += core.step()
    core.add_ping(ping_msg(odom[k - 1][0] + NS, pings[-1][1]))  # after the last DR sample: can never be built
    out += core.step()
    assert len(out) < len(want)  # the partial submaps are still held
    rest, dropped = core.finish()
    assert [(s.id, s.stamp_ns) for s in out + rest] == [(s.id, s.stamp_ns) for s in want]
    assert dropped == 1 and core.counters.get("bad.pings.no_dr") == 1


def test_detector_core_flushing_skips_gaps_at_shutdown():
    from bathy_lc_ros import geometry as geo
    from bathy_lc_ros.config.pipeline import PipelineConfig
    from bathy_lc_ros.nodes.detector_core import DetectorCore
    from bathy_lc_ros.nodes.diagnostics import Counters
    from bathy_lc_ros.nodes.params import RosConfig
    from bathy_lc_ros.types import Submap, SubmapFeatures

    def embed(s):
        d = np.random.default_rng(s.id).normal(size=(16, 8)).astype(np.float32)
        return SubmapFeatures(s.points[:16].copy(), np.ones(16, np.float32), d / np.linalg.norm(d, axis=1)[:, None])

    core = DetectorCore(PipelineConfig(), RosConfig(reorder_timeout_s=3600.0), embed, Counters())
    T0 = 1_700_000_000 * 10**9
    for i in (0, 2, 3):  # 1 never comes
        core.add_submap(M.submap_msg(Submap(i, T0 + i * 10**10, geo.make_T(t=[20.0 * i, 0, -50]), T0, T0,
                                            np.random.default_rng(i).normal(size=(50, 3)).astype(np.float32),
                                            travelled_m=20.0 * i)))
    assert core.next_submap().id == 0 and core.next_submap() is None  # waits for 1
    assert core.queued_ids() == [2, 3]
    core.flushing = True
    assert [core.next_submap().id, core.next_submap().id] == [2, 3] and core.queued == 0

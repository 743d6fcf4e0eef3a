"""Node logic without spinning: the node cores, validation and parameters on typestore messages."""
from dataclasses import replace

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.base import flatten
from bathy_lc_ros.config.pipeline import PipelineConfig
from bathy_lc_ros.config.submaps import SubmapConfig
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.typestore import typestore
from bathy_lc_ros.nodes.backend_core import BackendCore
from bathy_lc_ros.nodes.builder_core import BuilderCore, JumpGuard
from bathy_lc_ros.nodes.detector_core import DetectorCore
from bathy_lc_ros.nodes.diagnostics import Counters, diagnostic_array_bytes, parse_diagnostics
from bathy_lc_ros.nodes.params import RosConfig, constraint_text, parameter_specs
from bathy_lc_ros.nodes.params_docs import params_markdown_table
from bathy_lc_ros.nodes.sequencing import SubmapSequencer
from bathy_lc_ros.nodes.travel import TravelOdometer, TravelResolver
from bathy_lc_ros.nodes.validation import (LOOP_CLOSURE, ODOMETRY, POINTCLOUD2, SUBMAP, TF_MESSAGE, BadMessage,
                                           check_odometry, check_ping, decode)
from bathy_lc_ros.ingest.odometry import OdometryBuffer
from bathy_lc_ros.ingest.submaps import SubmapBuilder
from bathy_lc_ros.types import LoopClosure, Submap, SubmapFeatures

NS = 10**9
T0 = 1_700_000_000 * NS
T_BS = geo.make_T(geo.rpy_to_R(0.0, 0.0, 0.0), [0.5, 0.0, -0.3])


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def seabed(x, y):
    return -100.0 + 3.0 * np.sin(x / 20.0) + 2.0 * np.cos(y / 15.0)


def survey(n_pings=120, dr_per_ping=5, speed=2.0, beams=64):
    """Straight line east: (odometry [(stamp, T)], pings [(stamp, points in mbes_link)])."""
    odom, pings = [], []
    dt = 1.0 / dr_per_ping
    for k in range(n_pings * dr_per_ping + dr_per_ping):
        t = k * dt
        T = geo.make_T(geo.rot_z(0.05), [speed * t, 0.1 * t, -60.0])
        odom.append((T0 + int(round(t * NS)), T))
    across = np.linspace(-40, 40, beams)
    for i in range(n_pings):
        stamp, T = odom[i * dr_per_ping]
        T_ws = T @ T_BS
        xy = T_ws[:2, 3][None] + across[:, None] * T_ws[:2, 1][None]
        world = np.column_stack([xy, seabed(xy[:, 0], xy[:, 1])])
        pings.append((stamp, geo.transform_points(geo.inv(T_ws), world).astype(np.float32)))
    return odom, pings


def small_cfg(**submap_kw) -> PipelineConfig:
    kw = dict(spacing_m=20.0, radius_m=30.0, window_m=30.0, num_points=256, presample_points=512, min_points=256,
              downsample="random")
    kw.update(submap_kw)
    return replace(PipelineConfig(), submaps=SubmapConfig(**kw))


def ros_cfg(**kw) -> RosConfig:
    return replace(RosConfig(), **kw)


def odom_msg(stamp, T, frame="odom", child="base_link"):
    return M.odometry(stamp, T, frame_id=frame, child_frame_id=child)


def ping_msg(stamp, pts, frame="mbes_link"):
    return M.xyz_cloud(stamp, frame, pts)


def tf_static_msg():
    return M.tf_message(T0, [("base_link", "mbes_link", T_BS)])


def reference_submaps(cfg, odom, pings):
    """What `bathy-lc process` computes: full DR buffer, the same builder."""
    dr = OdometryBuffer(max_age_ns=2**62, max_gap_ns=int(PipelineConfig().input.dr_max_gap_s * 1e9))
    for s, T in odom:
        dr.add(s, T)
    b = SubmapBuilder(cfg.submaps, T_base_sonar=T_BS)
    out = []
    for s, pts in pings:
        pts64 = pts.astype(np.float64)
        sm = b.add_ping(s, pts64, dr.pose_at(s))
        out += [sm] if sm is not None else []
    return out + b.flush()


def run_builder(core, odom, pings, order="pings_first"):
    out = []
    if order == "pings_first":  # every ping arrives before the odometry that covers it
        for s, pts in pings:
            core.add_ping(ping_msg(s, pts))
        core.add_tf_static(tf_static_msg())
        for s, T in odom:
            core.add_odometry(odom_msg(s, T))
            out += core.step()
    else:  # interleaved, DR slightly ahead
        core.add_tf_static(tf_static_msg())
        k = 0
        for s, pts in pings:
            while k < len(odom) and odom[k][0] <= s + NS // 2:
                core.add_odometry(odom_msg(*odom[k]))
                k += 1
            core.add_ping(ping_msg(s, pts))
            out += core.step()
        for item in odom[k:]:
            core.add_odometry(odom_msg(*item))
        out += core.step()
    return out + core.flush()


@pytest.mark.parametrize("order", ["pings_first", "interleaved"])
def test_builder_core_matches_the_offline_computation(order):
    cfg = small_cfg()
    odom, pings = survey()
    ref = reference_submaps(cfg, odom, pings)
    counters = Counters()
    core = BuilderCore(cfg, ros_cfg(dr_window_s=1000.0), counters)
    got = run_builder(core, odom, pings, order)
    assert len(ref) >= 5 and len(got) == len(ref)
    for a, b in zip(ref, got):
        assert (a.id, a.stamp_ns, a.first_ping_stamp_ns, a.last_ping_stamp_ns) == \
               (b.id, b.stamp_ns, b.first_ping_stamp_ns, b.last_ping_stamp_ns)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.T_odom_submap, b.T_odom_submap)
        assert a.travelled_m == b.travelled_m
    assert counters.total_bad() == 0
    assert counters.get("processed.pings") == len(pings)
    assert core.extrinsic_source.startswith("/tf_static")


def test_pings_wait_in_a_bounded_queue_and_stale_ones_are_counted():
    cfg = small_cfg()
    odom, pings = survey(n_pings=30)
    counters = Counters()
    core = BuilderCore(cfg, ros_cfg(ping_queue=10, dr_window_s=5.0), counters, tf_available=False)
    for s, pts in pings[:15]:  # no DR yet: the queue keeps the newest 10
        core.add_ping(ping_msg(s, pts))
    assert core.queued == 10 and counters.get("bad.pings.queue_overflow") == 5
    for s, T in odom:
        core.add_odometry(odom_msg(s, T))
    # DR now spans 30 s with a 5 s window, but the queued pings 5..14 keep the DR they need
    assert core.dr.oldest_ns <= pings[5][0]
    core.step()
    assert counters.get("processed.pings") == 10 and counters.get("bad.pings.stale_stamp") == 0
    assert core.dr.oldest_ns >= odom[-1][0] - 6 * NS  # then the window applies again
    # a ping that arrives older than the window is stale
    with pytest.raises(BadMessage, match="stale_stamp"):
        core.add_ping(ping_msg(*pings[0]))
    s, pts = pings[-1]
    core.add_ping(ping_msg(s, pts))
    core.step()
    assert counters.get("processed.pings") == 11
    with pytest.raises(BadMessage, match="stale_stamp"):
        core.add_odometry(odom_msg(odom[0][0], odom[0][1]))


def test_out_of_order_future_and_jump_confirmation():
    cfg = small_cfg()
    odom, pings = survey(n_pings=20)
    counters = Counters()
    core = BuilderCore(cfg, ros_cfg(max_future_s=30.0), counters, tf_available=False)
    for s, T in odom:
        core.add_odometry(odom_msg(s, T))
    core.add_ping(ping_msg(*pings[5]))
    core.add_ping(ping_msg(*pings[3]))  # older than the previous ping
    core.step()
    assert counters.get("bad.pings.out_of_order") == 1
    far = pings[6][0] + 10**6 * NS
    with pytest.raises(BadMessage, match="future_stamp"):
        core.add_ping(ping_msg(far, pings[6][1]))
    with pytest.raises(BadMessage, match="future_stamp"):  # the node clock (wall) disagrees too
        core.add_ping(ping_msg(pings[7][0], pings[7][1]), now_ns=pings[7][0] - 3600 * NS)
    # a DR jump is accepted once the next sample confirms it (a DR outage, not a bad stamp)
    last = odom[-1][0]
    with pytest.raises(BadMessage, match="future_stamp"):
        core.add_odometry(odom_msg(last + 100 * NS, odom[-1][1]))
    core.add_odometry(odom_msg(last + 101 * NS, odom[-1][1]))
    assert core.dr.latest_ns == last + 101 * NS


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: setattr(m.header, "frame_id", "map"), "wrong_frame"),
    (lambda m: setattr(m, "child_frame_id", "mbes_link"), "wrong_frame"),
    (lambda m: setattr(m.pose.pose.orientation, "w", 3.0), "unnormalised_quaternion"),
    (lambda m: [setattr(m.pose.pose.orientation, a, 0.0) for a in "xyzw"], "bad_quaternion"),
    (lambda m: setattr(m.pose.pose.orientation, "x", float("nan")), "bad_quaternion"),
    (lambda m: setattr(m.pose.pose.position, "y", float("inf")), "nan_pose"),
    (lambda m: setattr(m.header.stamp, "nanosec", 2 * NS), "bad_stamp"),
])
def test_bad_odometry_reasons(mutate, reason):
    msg = odom_msg(T0, np.eye(4))
    mutate(msg)
    with pytest.raises(BadMessage) as e:
        check_odometry(msg, "odom", "base_link")
    assert e.value.reason == reason


def test_bad_ping_reasons():
    pts = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    ok = ping_msg(T0, pts)
    assert len(check_ping(ok).points) == 20
    m = ping_msg(T0, pts)
    m.fields = m.fields[:2]
    with pytest.raises(BadMessage, match="bad_cloud"):
        check_ping(m)
    m = ping_msg(T0, pts)
    m.data = m.data[:-5]
    with pytest.raises(BadMessage, match="bad_cloud.*truncated"):
        check_ping(m)
    m = ping_msg(T0, np.full((5, 3), np.nan, dtype=np.float32))
    with pytest.raises(BadMessage, match="empty") as e:
        check_ping(m)
    assert e.value.ping.stamp_ns == T0  # its pose still counts, as in `bathy-lc process`
    m = ping_msg(T0, pts, frame="")
    with pytest.raises(BadMessage, match="wrong_frame"):
        check_ping(m)
    m = ping_msg(T0, pts)
    m.width = 10**7
    with pytest.raises(BadMessage, match="too_large"):
        check_ping(m)
    with pytest.raises(BadMessage, match="decode"):
        decode(b"\x00\x01\x00\x00garbage", POINTCLOUD2)


def test_extrinsic_waits_for_tf_static_then_falls_back_to_the_parameter():
    cfg = replace(small_cfg(), frames=replace(PipelineConfig().frames, sonar_extrinsic=(1.0, 2.0, 3.0, 0.0, 0.0, 0.0)))
    odom, pings = survey(n_pings=10)
    clock = FakeClock()
    core = BuilderCore(cfg, ros_cfg(tf_static_wait_s=2.0), Counters(), tf_available=True, clock=clock)
    for s, T in odom:
        core.add_odometry(odom_msg(s, T))
    core.add_ping(ping_msg(*pings[0]))
    core.step()
    assert core.builder is None and core.queued == 1  # waiting for /tf_static
    clock.t = 2.5
    core.step()
    assert core.builder is not None and core.queued == 0
    np.testing.assert_allclose(core.builder.T_base_sonar[:3, 3], [1.0, 2.0, 3.0])
    assert core.extrinsic_source.startswith("frames.sonar_extrinsic")
    # georeferenced pings (odom frame) need no extrinsic
    core2 = BuilderCore(cfg, ros_cfg(), Counters(), tf_available=True, clock=clock)
    for s, T in odom:
        core2.add_odometry(odom_msg(s, T))
    core2.add_ping(ping_msg(pings[0][0], pings[0][1], frame="odom"))
    core2.step()
    assert core2.georeferenced and core2.builder is not None
    with pytest.raises(BadMessage, match="wrong_frame"):
        core2.add_ping(ping_msg(pings[1][0], pings[1][1], frame="mbes_link"))


def test_idle_flush_and_session_reset_keep_ids_increasing():
    cfg = small_cfg()
    odom, pings = survey(n_pings=60)
    clock = FakeClock()
    core = BuilderCore(cfg, ros_cfg(flush_idle_s=5.0), Counters(), clock=clock)
    core.add_tf_static(tf_static_msg())
    out = []
    for s, T in odom:
        core.add_odometry(odom_msg(s, T))
    for s, pts in pings:
        core.add_ping(ping_msg(s, pts))
        out += core.step()
    assert core.flush_if_idle() == []
    clock.t = 6.0
    rest = core.flush_if_idle()
    assert rest and core.flush_if_idle() == []  # once
    ids = [s.id for s in out + rest]
    assert ids == list(range(len(ids)))
    core.reset()
    core.add_tf_static(tf_static_msg())
    for s, T in odom:
        core.add_odometry(odom_msg(s, T))
    again = []
    for s, pts in pings:
        core.add_ping(ping_msg(s, pts))
        again += core.step()
    again += core.flush()
    assert [s.id for s in again] == list(range(len(ids), len(ids) + len(again)))


def test_jump_guard():
    g = JumpGuard(10)
    g.check(100)
    g.check(95)  # older is not the guard's business
    with pytest.raises(BadMessage):
        g.check(1000)
    with pytest.raises(BadMessage):
        g.check(5000)  # not consistent with the previous candidate
    g.check(5005)  # confirms 5000 -> accepted
    assert g.newest == 5005


def test_travel_odometer_and_resolver():
    od = TravelOdometer()
    for k in range(11):
        assert od.add(k * NS, [3.0 * k, 4.0 * k, 0.0])
    assert not od.add(5 * NS, [0, 0, 0])
    assert od.at(5 * NS) == pytest.approx(25.0) and od.at(int(5.5 * NS)) == pytest.approx(27.5)
    assert od.at(11 * NS) is None
    clock = FakeClock()
    res = TravelResolver(ros_cfg(travel_wait_s=3.0), clock)
    for k in range(11):
        res.add_odometry(k * NS + 10 * NS, geo.make_T(t=[3.0 * k, 4.0 * k, 0.0]))

    def sm(i, stamp, x):
        return Submap(i, stamp, geo.make_T(t=[x, 0.0, 0.0]), stamp, stamp, np.zeros((10, 3), np.float32))

    a = sm(0, 5 * NS, 0.0)  # before the DR: can never be covered -> centres at once
    assert res.resolve(a, None) == "centres" and a.travelled_m == 0.0
    b = sm(1, 12 * NS, 30.0)  # DR: continues from the centre estimate
    assert res.resolve(b, None) == "dr" and b.travelled_m == pytest.approx(30.0)
    c = sm(2, 14 * NS, 40.0)
    assert res.resolve(c, None) == "dr" and c.travelled_m - b.travelled_m == pytest.approx(10.0)
    d = sm(3, 30 * NS, 100.0)  # ahead of the DR: wait, then estimate from the centres
    assert res.resolve(d, None) is None
    clock.t = 3.5
    assert res.resolve(d, None) == "centres" and d.travelled_m == pytest.approx(c.travelled_m + 60.0)
    e = sm(4, 31 * NS, 0.0)
    assert res.resolve(e, 123.0) == "message"


def test_sequencer_orders_ids_waits_for_gaps_and_drops_duplicates():
    clock = FakeClock()
    seq = SubmapSequencer(window=3, timeout_s=5.0, clock=clock)
    seq.push(0, "a")
    seq.push(2, "c")
    assert seq.pop() == "a" and seq.pop() is None  # 1 missing: wait
    seq.push(1, "b")
    assert seq.pop() == "b" and seq.pop() == "c"
    with pytest.raises(BadMessage, match="duplicate_id"):
        seq.push(2, "again")
    seq.push(5, "f")
    assert seq.pop() is None
    clock.t = 6.0
    assert seq.pop() == "f" and seq.missing == 2  # 3 and 4 never came
    for i in (7, 8, 9, 10):
        seq.push(i, i)
    assert seq.pop() == 7  # window exceeded


def test_backend_core_waits_for_submaps_and_publishes_every_centre():
    cfg, ros = PipelineConfig(), ros_cfg(path_stride_s=1.0)
    counters = Counters()
    core = BackendCore(cfg, ros, counters)
    for k in range(60):
        core.add_odometry(odom_msg(T0 + k * NS, geo.make_T(t=[2.0 * k, 0.0, -50.0])))
    subs = [Submap(i, T0 + 10 * i * NS, geo.make_T(t=[20.0 * i, 0.0, -50.0]), T0, T0,
                   np.random.default_rng(i).normal(size=(50, 3)).astype(np.float32)) for i in range(5)]
    lc = LoopClosure(4, 0, subs[4].stamp_ns, subs[0].stamp_ns, geo.inv(subs[0].T_odom_submap) @ subs[4].T_odom_submap,
                     np.eye(6) * 0.01, 10, 1.0, 0.5)
    core.add_loop_closure(M.loop_closure_msg(lc))  # before its submaps
    for s in subs[:3]:
        core.add_submap(M.submap_msg(s))
    core.step()
    assert len(core.pending) == 1 and not core.closures
    for s in subs[3:]:
        core.add_submap(M.submap_msg(s))
    assert core.step()
    assert len(core.closures) == 1 and not core.pending
    bad = replace(lc, source_id=2, target_id=7)  # 7 never comes... but is newer: waits
    core.add_loop_closure(M.loop_closure_msg(bad))
    core.step()
    assert len(core.pending) == 1
    core.add_loop_closure(M.loop_closure_msg(lc))  # the same pair again: the graph refuses it
    core.step()
    assert counters.get("bad.loop_closures.rejected") == 1 and len(core.closures) == 1
    path = core.path()
    assert len(path) >= 60
    ids, poses = core.submap_poses()
    assert ids == [0, 1, 2, 3, 4]
    at = dict(zip(path.stamps_ns.tolist(), path.poses))
    for s, T in zip(subs, poses):  # every submap centre, with its optimised pose
        np.testing.assert_allclose(at[s.stamp_ns], T, atol=1e-12)
    # a submap older than the previous one: a new session (its DR comes again)
    core.add_submap(M.submap_msg(replace(subs[0], id=5)))
    core.step()
    for k in range(20):
        core.add_odometry(odom_msg(T0 + k * NS, geo.make_T(t=[2.0 * k, 0.0, -50.0])))
    core.step()
    assert counters.get("session_resets") == 1 and core.order == [5] and len(core.pending) == 1
    # the builder restarted: ids start again, time goes on
    core.add_submap(M.submap_msg(replace(subs[1], id=0, stamp_ns=T0 + 15 * NS)))
    core.step()
    assert counters.get("session_resets") == 2 and core.order == [0] and not core.pending


def test_detector_core_processes_in_id_order():
    seen = []

    def embed(s):
        seen.append(s.id)
        rng = np.random.default_rng(s.id)
        d = rng.normal(size=(16, 8)).astype(np.float32)
        return SubmapFeatures(s.points[:16].copy(), np.ones(16, np.float32), d / np.linalg.norm(d, axis=1)[:, None])

    cfg = PipelineConfig()
    core = DetectorCore(cfg, ros_cfg(), embed, Counters())
    for k in range(50):
        core.add_odometry(odom_msg(T0 + k * NS, geo.make_T(t=[2.0 * k, 0.0, -50.0])))
    subs = [Submap(i, T0 + 10 * i * NS, geo.make_T(t=[20.0 * i, 0.0, -50.0]), T0, T0,
                   np.random.default_rng(i).normal(size=(50, 3)).astype(np.float32), travelled_m=20.0 * i)
            for i in range(4)]
    for i in (0, 2, 1, 3):
        core.add_submap(M.submap_msg(subs[i]))
    while (sm := core.next_submap()) is not None:
        core.process(sm)
    assert seen == [0, 1, 2, 3]
    assert core.detector.submap(3).travelled_m == pytest.approx(60.0)
    with pytest.raises(BadMessage, match="duplicate_id"):  # the same submap again
        core.add_submap(M.submap_msg(subs[2]))
    # the builder restarted: id 0 again, stamped later -> a new detector session
    core.add_submap(M.submap_msg(replace(subs[0], stamp_ns=T0 + 45 * NS)))
    core.process(core.next_submap())
    assert len(core.detector) == 1 and core.counters.get("session_resets") == 1


def test_counters_throttle_and_diagnostics_round_trip():
    logged = []
    c = Counters(log=logged.append, throttle_s=60.0)
    c.inc("received.pings", 3)
    for _ in range(5):
        c.bad("pings", "bad_cloud", "x")
    c.bad("pings", "empty")
    c.gauge("queue.pings", lambda: 7)
    assert len(logged) == 2 and c.get("bad.pings.bad_cloud") == 5 and c.total_bad("pings") == 6
    d = parse_diagnostics(diagnostic_array_bytes(T0, "n: bathy_lc_ros", c))["n: bathy_lc_ros"]
    assert d["level"] == 1 and d["values"]["bad.pings.bad_cloud"] == "5" and d["values"]["queue.pings"] == "7"
    d = parse_diagnostics(diagnostic_array_bytes(T0, "n", c))["n"]
    assert d["level"] == 0  # nothing new since the last report


def test_parameter_specs_cover_the_config_and_the_docs_table():
    specs = {name: (default, help_text) for name, default, help_text, _ in parameter_specs()}
    flat = flatten(PipelineConfig())
    assert set(flat) <= set(specs) and all(specs[k][0] == v for k, v in flat.items())
    assert all(help_text for _, help_text in specs.values()), "every parameter needs a description"
    assert {k for k in specs if k.startswith("ros.")} == {f"ros.{k}" for k in flatten(RosConfig())}
    assert constraint_text(PipelineConfig, "embedding.device") == "one of cpu, cuda"
    assert constraint_text(PipelineConfig, "submaps.spacing_m") == ">= 1.0"
    table = params_markdown_table()
    assert all(f"`{k}`" in table for k in specs)


def test_typestore_has_every_type_the_nodes_use():
    for t in (POINTCLOUD2, ODOMETRY, TF_MESSAGE, SUBMAP, LOOP_CLOSURE, "nav_msgs/msg/Path",
              "geometry_msgs/msg/PoseArray", "diagnostic_msgs/msg/DiagnosticArray", "rosgraph_msgs/msg/Clock"):
        assert t in typestore().types

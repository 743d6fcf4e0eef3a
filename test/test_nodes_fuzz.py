"""Malformed PointCloud2 / Odometry streams: in-process through the validation layer (thousands) and through a
running ``submap_builder`` process (hundreds): it survives, counts every bad message and reports them."""
import subprocess
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from conftest import ROOT, ros_env
from helpers.ros_fuzz import MAX_POINTS, ODOM, PINGS, fuzz_stream
from bathy_lc_ros.config.pipeline import PipelineConfig
from bathy_lc_ros.config.submaps import SubmapConfig
from bathy_lc_ros.nodes.builder_core import BuilderCore
from bathy_lc_ros.nodes.diagnostics import Counters
from bathy_lc_ros.nodes.params import RosConfig
from bathy_lc_ros.nodes.validation import ODOMETRY, POINTCLOUD2, BadMessage, decode

CONTENT_REASONS = {"decode", "bad_cloud", "empty", "too_large", "wrong_frame", "bad_stamp", "bad_quaternion",
                   "unnormalised_quaternion", "nan_pose"}
STATE_REASONS = {"stale_stamp", "future_stamp", "out_of_order", "no_dr", "wrong_frame", "queue_overflow"}
SMALL = SubmapConfig(spacing_m=20.0, radius_m=40.0, window_m=20.0, num_points=64, presample_points=128,
                     min_points=64, downsample="random")
BUILDER = ROOT / "install" / "bathy_lc_ros" / "lib" / "bathy_lc_ros" / "submap_builder"


def feed(core, counters, stream):
    """What the node's callbacks + worker do, in-process."""
    sent = Counter()
    for topic, raw, _ in stream:
        stream_name = "pings" if topic == PINGS else "odom"
        sent[stream_name] += 1
        counters.inc(f"received.{stream_name}")
        try:
            if topic == PINGS:
                core.add_ping(decode(raw, POINTCLOUD2))
            else:
                core.add_odometry(decode(raw, ODOMETRY))
                counters.inc("processed.odom")
        except BadMessage as exc:
            counters.bad(stream_name, exc.reason, exc.detail)
        core.step()
    return sent


def bad_counts(snapshot: dict, stream: str) -> Counter:
    pre = f"bad.{stream}."
    return Counter({k[len(pre):]: int(v) for k, v in snapshot.items() if k.startswith(pre)})


def test_thousands_of_malformed_messages_in_process():
    rng = np.random.default_rng(7)
    stream = list(fuzz_stream(rng, 3000))
    content = Counter(r for _, _, r in stream if r is not None)
    assert sum(content.values()) >= 1000 and set(content) <= CONTENT_REASONS
    assert {"decode", "bad_cloud", "empty", "too_large", "unnormalised_quaternion", "bad_quaternion",
            "nan_pose", "wrong_frame", "bad_stamp"} <= set(content), content
    counters = Counters()
    cfg = replace(PipelineConfig(), submaps=SMALL)
    core = BuilderCore(cfg, replace(RosConfig(), max_ping_points=MAX_POINTS), counters, tf_available=False)
    t0 = time.perf_counter()
    sent = feed(core, counters, stream)
    dt = time.perf_counter() - t0
    assert dt < 60, f"{len(stream)} messages took {dt:.1f} s"
    snap = {k: v for k, v in counters.snapshot().items()}
    for name in ("pings", "odom"):
        bad = bad_counts(snap, name)
        assert set(bad) <= CONTENT_REASONS | STATE_REASONS, bad
        expected_content = Counter(r for t, _, r in stream if r is not None and (t == PINGS) == (name == "pings"))
        for reason, n in expected_content.items():  # content-only problems are found exactly
            if reason != "wrong_frame":
                assert bad[reason] == n, (name, reason, bad[reason], n)
        processed = counters.get(f"processed.{name}")
        waiting = core.queued if name == "pings" else 0
        assert sent[name] == processed + sum(bad.values()) + waiting, (name, sent[name], processed, bad, waiting)
    assert counters.get("processed.pings") > 100  # the valid survey still went through
    assert bad_counts(snap, "odom")["future_stamp"] > 0 and bad_counts(snap, "pings")["out_of_order"] > 0


def _spin_until(node, ctx, cond, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        _spin_once(node, ctx)
    return cond()


def _spin_once(node, ctx):
    from rclpy.executors import SingleThreadedExecutor

    ex = getattr(node, "_fuzz_executor", None)
    if ex is None:
        ex = node._fuzz_executor = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
    ex.spin_once(timeout_sec=0.05)


def test_running_submap_builder_survives_and_reports_on_diagnostics(tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2

    from bathy_lc_msgs.msg import Submap as SubmapMsg
    from bathy_lc_ros.nodes.qos import qos_diagnostics, qos_sensor, qos_submaps

    domain = 63
    params = tmp_path / "fuzz.yaml"
    params.write_text("/**:\n  ros__parameters:\n    submaps:\n" +
                      "".join(f"      {k}: {str(v).lower() if isinstance(v, bool) else v}\n"
                              for k, v in SMALL.__dict__.items() if k in
                              ("spacing_m", "radius_m", "window_m", "num_points", "presample_points",
                               "min_points", "downsample")) +
                      f"    ros:\n      max_ping_points: {MAX_POINTS}\n      diagnostics_period_s: 0.25\n"
                      "      tf_static_wait_s: 0.0\n      log_throttle_s: 1.0\n")
    env = ros_env(domain)
    log = open(tmp_path / "builder.log", "w")
    proc = subprocess.Popen([str(BUILDER), "--ros-args", "--params-file",
                             str(ROOT / "launch_scripts" / "params" / "default.yaml"), "--params-file", str(params)],
                            env=env, stdout=log, stderr=subprocess.STDOUT)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[], domain_id=domain)
    node = rclpy.create_node("fuzzer", context=ctx)
    try:
        latest: dict = {}
        submaps = []

        def on_diag(msg):
            for s in msg.status:
                if s.name.startswith("submap_builder"):
                    latest.clear()
                    latest.update({kv.key: kv.value for kv in s.values})

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos_diagnostics())
        node.create_subscription(SubmapMsg, "/submaps", lambda m: submaps.append(m.id), qos_submaps())
        pubs = {PINGS: node.create_publisher(PointCloud2, PINGS, qos_sensor(1000)),
                ODOM: node.create_publisher(Odometry, ODOM, qos_sensor(1000))}
        assert _spin_until(node, ctx, lambda: all(p.get_subscription_count() for p in pubs.values()) and latest, 60), \
            "the submap_builder did not come up"
        rng = np.random.default_rng(11)
        stream = list(fuzz_stream(rng, 600, bad_fraction=0.5))
        sent = Counter("pings" if t == PINGS else "odom" for t, _, _ in stream)
        content = Counter(("pings" if t == PINGS else "odom", r) for t, _, r in stream if r is not None)
        for i, (topic, raw, _) in enumerate(stream):
            pubs[topic].publish(raw)
            if i % 100 == 99:  # never more than a queue depth (1000) in flight
                _spin_until(node, ctx, lambda: False, 0.1)
        # the node must still work afterwards: a clean survey after the fuzz builds submaps
        from helpers.ros_fuzz import NS, T0, _valid_odom, _valid_ping
        from bathy_lc_ros.io.typestore import serialize
        clean = []
        t1 = T0 + (len(stream) // 10 + 100) * NS
        for k in range(600):
            s = t1 + k * NS // 10
            clean.append((ODOM, serialize(_valid_odom(s), ODOMETRY)))
            if k % 5 == 0:
                clean.append((PINGS, serialize(_valid_ping(rng, s), POINTCLOUD2)))
        for i, (topic, raw) in enumerate(clean):
            pubs[topic].publish(raw)
            if i % 100 == 99:
                _spin_until(node, ctx, lambda: False, 0.1)
        sent += Counter("pings" if t == PINGS else "odom" for t, _ in clean)

        def settled():
            return (int(latest.get("received.pings", -1)) == sent["pings"]
                    and int(latest.get("received.odom", -1)) == sent["odom"] and len(submaps) >= 2)

        ok = _spin_until(node, ctx, settled, 60)
        assert proc.poll() is None, "the submap_builder died: " + (tmp_path / "builder.log").read_text()[-3000:]
        assert ok, f"diagnostics: {latest}, submaps {submaps}, sent {dict(sent)}"
        _spin_until(node, ctx, lambda: False, 0.6)  # one more report after the last message
        for name in ("pings", "odom"):
            bad = bad_counts(latest, name)
            assert set(bad) <= CONTENT_REASONS | STATE_REASONS, bad
            for (s, reason), n in content.items():
                if s == name and reason != "wrong_frame":
                    assert bad[reason] == n, (name, reason, bad, content)
            processed = int(latest.get(f"processed.{name}", 0))
            waiting = int(latest.get("queue.pings_waiting_for_dr", 0)) if name == "pings" else 0
            assert sent[name] == processed + sum(bad.values()) + waiting, (name, sent[name], latest)
        assert sum(content.values()) >= 150
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(2)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
    out = (tmp_path / "builder.log").read_text()
    assert proc.returncode == 0, out[-3000:]
    assert "bad_cloud" in out  # logged (throttled)

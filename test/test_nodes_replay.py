"""`bathy-lc replay`: the bag's CDR bytes, in order, with their timing (scaled by --rate) and /clock; waits
for subscribers first; `bathy-lc live` and the executables start, report and stop cleanly."""
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ros_env
from helpers.ros_procs import LIB, PARAMS, Listener, Proc
from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader, BagWriter

NS = 10**9
T0 = 1_700_000_000 * NS


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    """20 s: DR at 10 Hz, pings at 2 Hz, one /tf_static."""
    path = tmp_path_factory.mktemp("replay") / "bag"
    rng = np.random.default_rng(0)
    with BagWriter(path, "mcap") as w:
        w.write("/tf_static", T0, M.tf_message(T0, [("base_link", "mbes_link", np.eye(4))]), "tf2_msgs/msg/TFMessage")
        for k in range(201):
            s = T0 + k * NS // 10
            w.write("/dr/odom", s, M.odometry(s, geo.make_T(t=[0.2 * k, 0, -50])), "nav_msgs/msg/Odometry")
            if k % 5 == 0:
                w.write("/mbes/pings", s, M.xyz_cloud(s, "mbes_link", rng.normal(size=(50, 3)).astype(np.float32)),
                        "sensor_msgs/msg/PointCloud2")
    return path


RECORDER = r"""
import sys, time, json, hashlib, rclpy
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2
from tf2_msgs.msg import TFMessage
from rosgraph_msgs.msg import Clock
from bathy_lc_ros.io.typestore import deserialize, serialize
from bathy_lc_ros.nodes.qos import qos_sensor, qos_tf_static
rclpy.init()
n = rclpy.create_node("recorder")
last = [None]
def rec(topic, msgtype):
    # DDS pads a payload to 4 bytes (and says so in the encapsulation options): compare the content
    def cb(raw):
        last[0] = time.monotonic()
        print(json.dumps({"t": topic, "wall": last[0], "n": len(raw),
                          "sha": hashlib.sha1(serialize(deserialize(raw, msgtype), msgtype)).hexdigest()}), flush=True)
    return cb
n.create_subscription(Odometry, "/dr/odom", rec("/dr/odom", "nav_msgs/msg/Odometry"), qos_sensor(), raw=True)
n.create_subscription(PointCloud2, "/mbes/pings", rec("/mbes/pings", "sensor_msgs/msg/PointCloud2"), qos_sensor(),
                      raw=True)
n.create_subscription(TFMessage, "/tf_static", rec("/tf_static", "tf2_msgs/msg/TFMessage"), qos_tf_static(), raw=True)
n.create_subscription(Clock, "/clock", lambda m: print(json.dumps({"t": "/clock", "wall": time.monotonic(),
                      "clock": m.clock.sec * 10**9 + m.clock.nanosec}), flush=True), qos_sensor(100))
print(json.dumps({"t": "ready"}), flush=True)
deadline = time.monotonic() + float(sys.argv[1])
while time.monotonic() < deadline and (last[0] is None or time.monotonic() - last[0] < 3.0):  # until 3 s quiet
    rclpy.spin_once(n, timeout_sec=0.05)
"""


def record(tmp_path, env, bag, *replay_args, duration=25.0):
    import json

    script = tmp_path / "recorder.py"
    script.write_text(RECORDER)
    rec = subprocess.Popen([sys.executable, str(script), str(duration)], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True)
    assert json.loads(rec.stdout.readline())["t"] == "ready"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "bathy_lc_ros", "replay", str(bag), *replay_args], env=env,
                       capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - t0
    out, _ = rec.communicate(timeout=duration + 30)
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return r, rows, wall


def bag_rows(bag):
    import hashlib

    with BagReader(bag) as r:
        return [(t, hashlib.sha1(raw).hexdigest()) for t, _, _, raw in r.raw_messages()]


def test_replay_publishes_the_bag_bytes_in_order_with_timing_and_clock(small_bag, tmp_path):
    env = ros_env(65)
    r, rows, wall = record(tmp_path, env, small_bag, "--rate", "5", "--clock", "--wait-for", "/mbes/pings",
                           "/dr/odom", "/tf_static")
    assert r.returncode == 0, r.stderr + r.stdout
    assert "subscribers matched" in r.stdout, r.stdout
    speed = float(r.stdout.split("x real time")[0].split()[-1])
    assert 4.5 < speed < 5.2, r.stdout  # the achieved rate
    expected = bag_rows(small_bag)
    got = [(d["t"], d["sha"]) for d in rows if d["t"] != "/clock"]
    for topic in ("/dr/odom", "/mbes/pings", "/tf_static"):  # every message, the same content, in order
        assert [s for t, s in got if t == topic] == [s for t, s in expected if t == topic], topic
    sizes = {d["n"] % 4 for d in rows if d["t"] != "/clock"}
    assert sizes == {0}  # (what DDS delivers: the CDR bytes, padded to a multiple of 4)
    odom_wall = [d["wall"] for d in rows if d["t"] == "/dr/odom"]
    span = odom_wall[-1] - odom_wall[0]
    assert 20.0 / 5 * 0.6 < span < 20.0 / 5 * 1.5, span  # 20 s of bag at 5x (received: the recorder may lag)
    clock = [d["clock"] for d in rows if d["t"] == "/clock"]
    assert len(clock) > 40 and clock == sorted(clock) and T0 <= clock[0] and clock[-1] == T0 + 20 * NS


def test_replay_as_fast_as_possible_and_topic_selection(small_bag, tmp_path):
    env = ros_env(66)
    r, rows, wall = record(tmp_path, env, small_bag, "--rate", "0", "--topics", "/dr/odom", duration=15.0)
    assert r.returncode == 0, r.stderr
    assert [d["t"] for d in rows] == ["/dr/odom"] * 201
    assert "replayed 201 messages on 1 topics" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "bathy_lc_ros", "replay", str(small_bag), "--topics", "/nope"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "/nope" in bad.stderr


def test_replay_starts_anyway_after_the_wait_timeout(small_bag):
    env = ros_env(67)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "bathy_lc_ros", "replay", str(small_bag), "--rate", "0",
                        "--wait-timeout", "1"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "no subscriber" in r.stdout and time.monotonic() - t0 < 30


def test_live_runs_three_nodes_and_stops_cleanly(tmp_path):
    """`bathy-lc live` with the shipped default weights (a seeded random network where none are shipped)."""
    from bathy_lc_ros.learning.weights import DEFAULT_WEIGHTS

    extra = []
    if not DEFAULT_WEIGHTS.is_file():
        import torch

        from bathy_lc_ros.config.learning import ModelConfig
        from bathy_lc_ros.learning.model import BathyNet
        from bathy_lc_ros.learning.weights import save_weights

        torch.manual_seed(0)
        extra = ["--weights", str(save_weights(BathyNet(ModelConfig()), tmp_path / "w.safetensors"))]
    env = ros_env(68)
    logs = tmp_path
    listener = Listener(env, logs, timeout_s=120)
    live = Proc("live", [sys.executable, "-m", "bathy_lc_ros", "live", "--params-file", str(PARAMS), *extra], env,
                logs)
    try:
        names = ("submap_builder", "detector", "backend")
        ok = listener.wait(lambda: all(listener.diagnostics(n) for n in names), 90, [live])
        assert ok, live.log()
    finally:
        rc = live.stop()
        listener.stop()
    assert rc == 0, live.log()


@pytest.mark.parametrize("exe, arg, key", [("backend", "backend.robust_kernel:=tukey", "backend.robust_kernel"),
                                           ("submap_builder", "ros.dr_window_s:=-1.0", "ros.dr_window_s")])
def test_a_bad_parameter_stops_the_node_with_the_key(exe, arg, key):
    r = subprocess.run([str(LIB / exe), "--ros-args", "--params-file", str(PARAMS), "-p", arg], env=ros_env(69),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr, r.stderr

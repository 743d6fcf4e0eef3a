"""`bathy-lc replay BAG --dr-tf`: the DR odometry also goes out on /tf (odom -> base_link), so viewers can place the
pings; without the flag nothing is published on /tf. With the flag the replay can wait for the /tf subscriber too
(``--wait-for /tf``: at --rate 0 the 50 messages are gone before discovery matches a later /tf subscription).
--wait-for of a topic the replay does not publish is one clear error."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ros_env
from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagWriter

NS = 10**9
T0 = 1_700_000_000 * NS
TF_RECORDER = r"""
import json, sys, time, rclpy
from tf2_msgs.msg import TFMessage
from nav_msgs.msg import Odometry
from bathy_lc_ros.nodes.qos import qos_sensor, qos_tf
rclpy.init()
n = rclpy.create_node("tf_recorder")
seen, last = [], [None]  # the idle timeout starts with the first message (the replay may take seconds to start)
def cb(m):
    last[0] = time.monotonic()
    for t in m.transforms:
        seen.append([t.header.frame_id, t.child_frame_id, t.header.stamp.sec * 10**9 + t.header.stamp.nanosec,
                     t.transform.translation.x])
n.create_subscription(TFMessage, "/tf", cb, qos_tf())
n.create_subscription(Odometry, "/dr/odom", lambda m: last.__setitem__(0, time.monotonic()), qos_sensor())
print("ready", flush=True)
deadline = time.monotonic() + float(sys.argv[1])
while time.monotonic() < deadline and (last[0] is None or time.monotonic() - last[0] < 4.0):
    rclpy.spin_once(n, timeout_sec=0.05)
print(json.dumps(seen), flush=True)
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("flag", [True, False])
def test_replay_broadcasts_dr_on_tf(tmp_path, flag):
    bag = tmp_path / "bag"
    with BagWriter(bag, "mcap") as w:
        for k in range(50):
            s = T0 + k * NS // 10
            w.write("/dr/odom", s, M.odometry(s, geo.make_T(t=[0.2 * k, 0, -50])), "nav_msgs/msg/Odometry")
    env = ros_env(74 if flag else 75)
    script = tmp_path / "rec.py"
    script.write_text(TF_RECORDER)
    rec = subprocess.Popen([sys.executable, str(script), "40"], env=env, stdout=subprocess.PIPE, text=True,
                           stderr=subprocess.DEVNULL)
    assert rec.stdout.readline().strip() == "ready"
    r = subprocess.run([sys.executable, "-m", "bathy_lc_ros", "replay", str(bag), "--rate", "0",
                        "--wait-for", "/dr/odom", *(["/tf", "--dr-tf"] if flag else [])], env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out, _ = rec.communicate(timeout=60)
    seen = json.loads(out.strip().splitlines()[-1])
    if not flag:
        assert seen == []
        r = subprocess.run([sys.executable, "-m", "bathy_lc_ros", "replay", str(bag), "--rate", "0", "--wait-for",
                            "/tf"], env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and "--wait-for /tf: not a replayed topic (replayed: /dr/odom)" in r.stderr, r.stderr
        return
    assert len(seen) == 50 and {(a, b) for a, b, _, _ in seen} == {("odom", "base_link")}
    np.testing.assert_allclose([x for *_, x in seen], 0.2 * np.arange(50), atol=1e-9)
    assert [s for _, _, s, _ in seen] == [T0 + k * NS // 10 for k in range(50)]

"""bathy_lc_msgs/LoopClosure between two processes over rclpy (discovery restricted to localhost).

The publisher sends CDR bytes made by the core (rosbags typestore); the subscriber decodes them with the
rosidl-generated Python type: this proves the two message layers agree byte for byte.
"""
import json
import subprocess
import sys
from pathlib import Path

from conftest import ros_env

HELPERS = Path(__file__).parent / "helpers"


def test_loop_closure_crosses_processes():
    env = ros_env(domain_id=61)
    sub = subprocess.Popen([sys.executable, str(HELPERS / "lc_subscriber.py"), "40"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = subprocess.Popen([sys.executable, str(HELPERS / "lc_publisher.py"), "45"], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        out, err = sub.communicate(timeout=90)
    finally:
        pub.kill()
        pub.wait()
    assert sub.returncode == 0, err
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert len(rows) == 3, f"received {len(rows)} closures; stderr: {err[-2000:]}"
    for r in rows:
        i = r["target_id"]
        assert r["source_id"] == 100 + i and r["num_matches"] == 3 + i
        assert abs(r["x"] - i) < 1e-9 and abs(r["y"] - 2 * i) < 1e-9
        assert r["target_stamp"] == [i, 7] and abs(r["cov0"] - 0.1) < 1e-12
        assert abs(r["rms"][0] - 3.25) < 1e-6 and abs(r["rms"][1] - 1.5) < 1e-6 and r["frame"] == "odom"

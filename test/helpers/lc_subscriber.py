"""Receive LoopClosure messages with the rosidl-generated type and print them as JSON lines."""
import json
import sys
import time

import rclpy
from bathy_lc_msgs.msg import LoopClosure as LoopClosureMsg

rclpy.init()
node = rclpy.create_node("lc_test_subscriber")
got = []
node.create_subscription(LoopClosureMsg, "/loop_closures", lambda m: got.append(m), 10)
deadline = time.time() + float(sys.argv[1])
while time.time() < deadline and len(got) < 3:
    rclpy.spin_once(node, timeout_sec=0.1)
for m in got[:3]:
    p = m.relative_pose.pose.position
    print(json.dumps({"source_id": m.source_id, "target_id": m.target_id, "x": p.x, "y": p.y,
                      "target_stamp": [m.target_stamp.sec, m.target_stamp.nanosec], "num_matches": m.num_matches,
                      "cov0": m.relative_pose.covariance[0], "rms": [m.consistency_rms_before, m.consistency_rms_after],
                      "frame": m.header.frame_id}))
node.destroy_node()
rclpy.shutdown()

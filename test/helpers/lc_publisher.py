"""Publish LoopClosure messages as CDR bytes built by the core (rosbags) until told to stop."""
import sys
import time

import numpy as np
import rclpy
from bathy_lc_msgs.msg import LoopClosure as LoopClosureMsg

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.typestore import LOOP_CLOSURE, serialize
from bathy_lc_ros.types import LoopClosure

rclpy.init()
node = rclpy.create_node("lc_test_publisher")
pub = node.create_publisher(LoopClosureMsg, "/loop_closures", 10)
deadline = time.time() + float(sys.argv[1])
i = 0
while time.time() < deadline:
    T = geo.make_T(geo.rot_z(0.01 * i), [i, 2.0 * i, -0.5])
    lc = LoopClosure(100 + i, i, 10**9 * (100 + i), 10**9 * i + 7, T, np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03]),
                     3 + i, 3.25, 1.5)
    pub.publish(serialize(M.loop_closure_msg(lc), LOOP_CLOSURE))
    i += 1
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.shutdown()

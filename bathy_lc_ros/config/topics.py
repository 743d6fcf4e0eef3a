"""Topic and frame names (REP 105: map -> odom -> base_link -> mbes_link), shared by `process` and the nodes."""
from dataclasses import dataclass

from .base import param


@dataclass(frozen=True)
class TopicsConfig:
    pings: str = param("/mbes/pings", help="sensor_msgs/PointCloud2, one message per MBES ping")
    dr_odom: str = param("/dr/odom", help="nav_msgs/Odometry dead reckoning (odom -> base_link)")
    gt_odom: str = param("/gt/odom", help="nav_msgs/Odometry ground truth (simulated bags; evaluation only)")
    tf_static: str = param("/tf_static", help="tf2_msgs/TFMessage with base_link -> sonar frame")
    submaps: str = param("/submaps", help="bathy_lc_msgs/Submap output")
    loop_closures: str = param("/loop_closures", help="bathy_lc_msgs/LoopClosure output")
    submap_features: str = param("/submaps/features", help="bathy_lc_msgs/SubmapFeatures: the network's features "
                                 "of each submap, cached in output bags (a prior map loads without the network)")
    path: str = param("/slam/path", help="nav_msgs/Path corrected trajectory of base_link in map")
    submap_poses: str = param("/slam/submap_poses", help="geometry_msgs/PoseArray optimised submap poses in map")
    diagnostics: str = param("/diagnostics", help="diagnostic_msgs/DiagnosticArray")
    closure_markers: str = param("/loop_closures/markers", help="visualization_msgs/MarkerArray: one line per loop "
                                 "closure between the submap centres in map, coloured by the back-end's verdict")
    map_cloud: str = param("/slam/map_cloud", help="sensor_msgs/PointCloud2: the corrected mosaic of all submaps in "
                           "map (voxel-downsampled, bounded)")


@dataclass(frozen=True)
class FramesConfig:
    map: str = param("map", help="corrected world frame (coincides with odom at the first submap)")
    odom: str = param("odom", help="DR frame")
    base: str = param("base_link", help="vehicle body frame (x forward, y left, z up)")
    sonar: str = param("mbes_link", help="default MBES frame when /tf_static does not give one")
    sonar_extrinsic: tuple[float, float, float, float, float, float] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), help="T_base_sonar as x y z roll pitch yaw (m, rad) when /tf_static lacks it")

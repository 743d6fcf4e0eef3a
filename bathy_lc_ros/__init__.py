"""bathy_lc_ros: learned loop-closure detection for bathymetric (MBES) SLAM.

The core (everything outside ``bathy_lc_ros.nodes``) never imports rclpy.
"""
__version__ = "0.1.0"

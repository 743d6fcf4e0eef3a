"""The pipeline on a recorded mission: pipeline.launch.py with use_sim_time true + `ros2 bag play --clock BAG`.

    ros2 launch bathy_lc_ros pipeline_with_bag.launch.py bag:=/path/to/mission [rate:=1.0] [params_file:=...]
"""
import os
import tempfile

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, IncludeLaunchDescription, TimerAction
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

# Bags written by `bathy-lc simulate` (rosbags) record no offered QoS; play /tf_static latched, as tf2 does,
# so that the submap_builder's TRANSIENT_LOCAL subscription matches it.
QOS_OVERRIDES = """/tf_static:
  history: keep_last
  depth: 100
  reliability: reliable
  durability: transient_local
"""


def qos_overrides_file() -> str:
    path = os.path.join(tempfile.gettempdir(), f"bathy_lc_ros_bag_qos_{os.getpid()}.yaml")
    with open(path, "w") as f:
        f.write(QOS_OVERRIDES)
    return path


def generate_launch_description():
    bag = LaunchConfiguration("bag")
    rate = LaunchConfiguration("rate")
    delay = LaunchConfiguration("delay")
    params_file = LaunchConfiguration("params_file")
    weights = LaunchConfiguration("weights")
    args = [
        DeclareLaunchArgument("bag", description="rosbag2 directory of the mission (mcap or sqlite3)"),
        DeclareLaunchArgument("rate", default_value="1.0", description="playback rate of ros2 bag play"),
        DeclareLaunchArgument(
            "delay", default_value="5.0",
            description="seconds between starting the nodes and starting the bag (the detector loads its network)"),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("bathy_lc_ros"), "params", "default.yaml"]),
            description="ROS parameters file of all three nodes"),
        DeclareLaunchArgument(
            "weights", default_value="",
            description="network weights (.safetensors) for the detector; empty = the params file's "
                        "embedding.weights (empty there too = the shipped default weights)"),
    ]
    pipeline = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(
            PathJoinSubstitution([FindPackageShare("bathy_lc_ros"), "launch", "pipeline.launch.py"])),
        launch_arguments={"params_file": params_file, "use_sim_time": "true", "weights": weights}.items())
    play = ExecuteProcess(cmd=["ros2", "bag", "play", "--clock", "--rate", rate,
                               "--qos-profile-overrides-path", qos_overrides_file(), bag], output="screen")
    return LaunchDescription(args + [pipeline, TimerAction(period=delay, actions=[play])])

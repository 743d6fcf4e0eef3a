"""The bathy_lc_ros pipeline: submap_builder, detector and backend with one parameters file.

    ros2 launch bathy_lc_ros pipeline.launch.py [params_file:=...] [use_sim_time:=true] [weights:=...]
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    params_file = LaunchConfiguration("params_file")
    use_sim_time = LaunchConfiguration("use_sim_time")
    weights = LaunchConfiguration("weights")
    log_level = LaunchConfiguration("log_level")
    args = [
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("bathy_lc_ros"), "params", "default.yaml"]),
            description="ROS parameters file of all three nodes (generated from bathy_lc_ros/config)"),
        DeclareLaunchArgument(
            "use_sim_time", default_value="false",
            description="follow /clock (true when a bag is played with --clock)"),
        DeclareLaunchArgument(
            "weights", default_value="",
            description="network weights (.safetensors) for the detector, overriding embedding.weights; empty = "
                        "the params file's embedding.weights (empty there too = the shipped default weights)"),
        DeclareLaunchArgument(
            "log_level", default_value="info", description="ROS log level of the nodes (debug, info, warn, error)"),
    ]
    common = {"use_sim_time": use_sim_time}
    weights_given = PythonExpression(["'", weights, "' != ''"])
    nodes = [
        Node(package="bathy_lc_ros", executable="submap_builder", name="submap_builder", output="screen",
             parameters=[params_file, common], ros_arguments=["--log-level", log_level]),
        Node(package="bathy_lc_ros", executable="detector", name="detector", output="screen",
             parameters=[params_file, common, {"embedding.weights": weights}],
             ros_arguments=["--log-level", log_level], condition=IfCondition(weights_given)),
        Node(package="bathy_lc_ros", executable="detector", name="detector", output="screen",
             parameters=[params_file, common], ros_arguments=["--log-level", log_level],
             condition=UnlessCondition(weights_given)),
        Node(package="bathy_lc_ros", executable="backend", name="backend", output="screen",
             parameters=[params_file, common], ros_arguments=["--log-level", log_level]),
    ]
    return LaunchDescription(args + nodes)

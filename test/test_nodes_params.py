"""Node parameters: declared from the typed config, loadable from the params file, validated with the key.

In-process rclpy nodes (a private context each), never spun.
"""
import os
from pathlib import Path

import pytest

from bathy_lc_ros.config.base import ConfigError, flatten
from bathy_lc_ros.config.pipeline import PipelineConfig, load_pipeline_config, ros_params_yaml
from bathy_lc_ros.nodes.params import RosConfig, declare_parameters
from bathy_lc_ros.nodes.params_docs import params_markdown_table

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "launch_scripts" / "params" / "default.yaml"
DOCS = ROOT / "docs" / "ros.md"

rclpy = pytest.importorskip("rclpy")


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    yield ctx
    rclpy.try_shutdown(context=ctx)


def make_node(context, *cli, overrides=None):
    from rclpy.node import Node

    node = Node("param_probe", context=context, cli_args=["--ros-args", *cli] if cli else None,
                parameter_overrides=overrides or [])
    return node


def test_default_params_file_is_in_sync_with_the_config():
    assert PARAMS.read_text() == ros_params_yaml(), "regenerate it: python scripts/gen_params.py"
    assert load_pipeline_config(PARAMS) == PipelineConfig()  # `bathy-lc process --config` reads it too


def test_docs_parameter_table_is_generated_from_describe():
    text = DOCS.read_text()
    assert params_markdown_table() in text, ("regenerate the table in docs/ros.md: "
                                             "python -m bathy_lc_ros.nodes.params_docs")


def test_declared_parameters_have_typed_defaults_and_descriptions(context):
    node = make_node(context)
    try:
        p = declare_parameters(node)
        assert p.pipeline == PipelineConfig() and p.ros == RosConfig()
        for name, value in flatten(PipelineConfig()).items():
            got = node.get_parameter(name).value
            assert (list(got) if not isinstance(got, (str, bool, int, float)) else got) == value, name
            d = node.describe_parameters([name])[0]
            assert d.description and d.read_only and d.dynamic_typing
        d = node.describe_parameters(["submaps.spacing_m"])[0]
        assert d.additional_constraints == ">= 1.0"
    finally:
        node.destroy_node()


def test_params_file_and_overrides(context, tmp_path):
    extra = tmp_path / "extra.yaml"
    extra.write_text("/**:\n  ros__parameters:\n    submaps:\n      spacing_m: 40\n    ros:\n      flush_idle_s: 2\n")
    node = make_node(context, "--params-file", str(PARAMS), "--params-file", str(extra),
                     "-p", "detection.matching.min_matches:=5", "-p", "frames.sonar_extrinsic:=[1,2,3,0,0,0]",
                     "-p", "use_sim_time:=true")
    try:
        p = declare_parameters(node)
        assert p.pipeline.submaps.spacing_m == 40.0 and isinstance(p.pipeline.submaps.spacing_m, float)
        assert p.pipeline.detection.matching.min_matches == 5
        assert p.pipeline.frames.sonar_extrinsic == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
        assert p.ros.flush_idle_s == 2.0
        assert node.get_clock().ros_time_is_active  # use_sim_time is honoured (rclpy's own parameter)
    finally:
        node.destroy_node()


@pytest.mark.parametrize("arg, key", [
    ("submaps.num_points:=abc", "submaps.num_points"),
    ("submaps.spacing_m:=0.5", "submaps.spacing_m"),
    ("embedding.device:=tpu", "embedding.device"),
    ("frames.sonar_extrinsic:=[1.0,2.0]", "frames.sonar_extrinsic"),
    ("ros.ping_queue:=0", "ros.ping_queue"),
    ("detection.candidates.search_radius_max_m:=1.0", "search_radius_max_m"),
])
def test_bad_values_raise_a_config_error_naming_the_key(context, arg, key):
    node = make_node(context, "-p", arg)
    try:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            declare_parameters(node)
    finally:
        node.destroy_node()


def test_topics_come_from_the_config_and_remap(context):
    from bathy_lc_ros.nodes.submap_builder import SubmapBuilderNode

    node = SubmapBuilderNode(context=context, cli_args=["--ros-args", "-p", "topics.pings:=/sonar/pings",
                                                        "-r", "/dr/odom:=/nav/odom"])
    try:
        subs = {s.topic_name for s in node.subscriptions}
        assert "/sonar/pings" in subs and "/nav/odom" in subs and "/dr/odom" not in subs
        assert {p.topic_name for p in node.publishers} >= {"/submaps", "/diagnostics"}
        qos = {s.topic_name: s.qos_profile for s in node.subscriptions}
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

        assert qos["/sonar/pings"].depth == 1000 and qos["/sonar/pings"].reliability == ReliabilityPolicy.RELIABLE
        if "/tf_static" in qos:
            assert qos["/tf_static"].durability == DurabilityPolicy.TRANSIENT_LOCAL
    finally:
        node.destroy_node()


def test_executables_are_installed(repo_root):
    lib = repo_root / "install" / "bathy_lc_ros" / "lib" / "bathy_lc_ros"
    for exe in ("submap_builder", "detector", "backend"):
        assert os.access(lib / exe, os.X_OK), f"{lib / exe} missing: run scripts/setup_env.sh"


def test_prior_map_parameters_and_a_missing_prior_map(context, tmp_path):
    from bathy_lc_ros.ingest.prior_map import PriorMapError
    from bathy_lc_ros.nodes.backend_core import BackendCore
    from bathy_lc_ros.nodes.detector_core import DetectorCore
    from bathy_lc_ros.nodes.diagnostics import Counters

    extra = tmp_path / "prior.yaml"
    missing = tmp_path / "earlier_survey"
    extra.write_text(f"/**:\n  ros__parameters:\n    prior_map:\n      bags: ['{missing}']\n      offset_m: 200\n")
    node = make_node(context, "--params-file", str(extra))
    try:
        p = declare_parameters(node)
    finally:
        node.destroy_node()
    assert p.pipeline.prior_map.bags == (str(missing),) and p.pipeline.prior_map.offset_m == 200.0
    node = make_node(context)
    try:
        assert declare_parameters(node).pipeline.prior_map.bags == ()  # none by default
    finally:
        node.destroy_node()
    for core in (lambda: BackendCore(p.pipeline, p.ros, Counters()),
                 lambda: DetectorCore(p.pipeline, p.ros, None, Counters())):
        with pytest.raises(PriorMapError, match=f"prior map not found: {missing}"):
            core()  # at start-up, before anything is subscribed (the node exits 2 with this line)

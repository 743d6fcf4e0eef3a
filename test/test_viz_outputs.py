"""/loop_closures/markers and /slam/map_cloud: the pure builders (bathy_lc_ros.products.viewer) and what `process` writes.

The output bag of a small simulated mission (helpers/processed.py) must hold both topics with their ROS types;
decoded (with our typestore and with the rosidl-generated classes a viewer uses), the last MarkerArray has one
line per closure the back-end was offered, between the two submap centres of /slam/submap_poses, coloured by
verdict, and the cloud covers the corrected submaps, bounded in size.
"""
from __future__ import annotations

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.products import viewer as viz
from bathy_lc_ros.config.viz import VizConfig
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagReader
from bathy_lc_ros.io.pointcloud2 import read_xyz
from bathy_lc_ros.io.typestore import deserialize, serialize
from helpers.processed import small_processed


# ------------------------------------------------------------------------------------------------ pure builders
def test_closure_markers_one_line_per_pair_coloured_by_verdict_with_reason():
    poses = {0: geo.make_T(t=[0, 0, -50]), 1: geo.make_T(t=[50, 0, -50]), 5: geo.make_T(t=[10, 20, -49])}
    status = {(5, 0): "kept", (5, 1): "pcm_inconsistent", (1, 0): "removed:map_inconsistent",
              (9, 0): "unknown_submap"}  # submap 9 has no pose: no line
    lines = viz.closure_lines(status, poses)
    assert [(ln.source_id, ln.target_id) for ln in lines] == [(1, 0), (5, 0), (5, 1)]
    msg = deserialize(serialize(viz.closure_marker_array(lines, 10**18, "map"), viz.MARKER_ARRAY), viz.MARKER_ARRAY)
    assert msg.markers[0].action == viz.DELETEALL  # the array is the full state
    drawn = {m.text.split(":")[0]: m for m in msg.markers if m.ns == viz.NS_LINES}
    assert set(drawn) == {"1 -> 0", "5 -> 0", "5 -> 1"}
    for m in drawn.values():
        assert m.type == viz.LINE_LIST and m.action == viz.ADD and m.header.frame_id == "map" and len(m.points) == 2
    kept = drawn["5 -> 0"]
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in kept.points], [[10, 20, -49], [0, 0, -50]])
    assert kept.text == "5 -> 0: kept" and (kept.color.r, kept.color.g) == pytest.approx(viz.COLOURS["kept"][:2])
    assert drawn["5 -> 1"].color.r == pytest.approx(viz.COLOURS["held"][0])
    assert drawn["1 -> 0"].color.r == pytest.approx(viz.COLOURS["rejected"][0])
    labels = {m.text for m in msg.markers if m.ns == viz.NS_LABELS}  # the reason, for the ones not in the graph
    assert labels == {"1 -> 0: removed:map_inconsistent", "5 -> 1: pcm_inconsistent"}
    ids = [m.id for m in msg.markers if m.ns == viz.NS_LINES]
    assert len(set(ids)) == len(ids) and viz.marker_id(5, 0) == viz.marker_id(0, 5)
    no_labels = viz.closure_marker_array(lines, 0, "map", VizConfig(labels=False))
    assert not [m for m in no_labels.markers if m.ns == viz.NS_LABELS]


def test_marker_ids_are_unique_per_pair():
    ids = {viz.marker_id(s, t) for s in range(300) for t in range(s)}
    assert len(ids) == 300 * 299 // 2


def test_voxel_downsample_centroids_and_mosaic_bounded():
    pts = np.array([[0.1, 0.1, 0.0], [0.9, 0.9, 0.0], [1.5, 0.5, 0.0]])
    np.testing.assert_allclose(viz.voxel_downsample(pts, 1.0), [[0.5, 0.5, 0.0], [1.5, 0.5, 0.0]])
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-100, 100, size=(20000, 3)) * [1, 1, 0.02]
    poses = {0: geo.make_T(t=[0, 0, -50]), 1: geo.make_T(geo.rot_z(0.3), [150, 0, -50])}
    cfg = VizConfig(cloud_voxel_m=1.0, cloud_max_points=5000)
    clouds = {i: viz.reduce_submap(cloud, cfg) for i in poses}
    out, voxel = viz.map_mosaic(clouds | {7: cloud[:10]}, poses, cfg)  # 7: no pose, left out
    assert len(out) <= 5000 and voxel > 1.0 and out.dtype == np.float32
    want = np.concatenate([geo.transform_points(T, cloud) for T in poses.values()])
    assert np.all(out.min(0) >= want.min(0) - 1e-3) and np.all(out.max(0) <= want.max(0) + 1e-3)
    np.testing.assert_allclose(out[:, :2].min(0), want[:, :2].min(0), atol=voxel)
    np.testing.assert_allclose(out[:, :2].max(0), want[:, :2].max(0), atol=voxel)
    empty, _ = viz.map_mosaic({}, poses, cfg)
    assert empty.shape == (0, 3)


# ------------------------------------------------------------------------------------------ `process` output bag
@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    return small_processed(tmp_path_factory)


def read_viz(bag):
    with BagReader(bag) as r:
        topics = r.topics
        markers = [m.msg for m in r.messages(["/loop_closures/markers"])]
        clouds = [m.msg for m in r.messages(["/slam/map_cloud"])]
        poses = [m.msg for m in r.messages(["/slam/submap_poses"])][-1]
        submaps = sorted((M.submap_from_msg(m.msg) for m in r.messages(["/submaps"])), key=lambda s: s.id)
        closures = [M.loop_closure_from_msg(m.msg) for m in r.messages(["/loop_closures"])]
    return topics, markers, clouds, poses, submaps, closures


@pytest.mark.timeout(120)
def test_process_writes_markers_and_map_cloud(processed):
    topics, markers, clouds, pose_array, submaps, closures = read_viz(processed.output_bag)
    assert topics["/loop_closures/markers"] == "visualization_msgs/msg/MarkerArray"
    assert topics["/slam/map_cloud"] == "sensor_msgs/msg/PointCloud2"
    res = processed.result
    assert len(res.closures) >= 2, "the small mission should give closures"
    assert len(markers) >= 2 and len(clouds) == 1  # markers whenever the verdicts changed, + the final ones
    # the last MarkerArray: one line per closure offered to the back-end, at the submap centres in map
    last = markers[-1]
    assert last.markers[0].action == viz.DELETEALL
    lines = [m for m in last.markers if m.ns == viz.NS_LINES and m.action == viz.ADD]
    assert len(lines) == res.closures_offered
    centre = {s.id: np.array([p.position.x, p.position.y, p.position.z]) for s, p in zip(submaps, pose_array.poses)}
    status_of = {}
    for m in lines:
        assert m.header.frame_id == "map" and m.type == viz.LINE_LIST
        head, status = m.text.split(": ")
        s, t = map(int, head.split(" -> "))
        status_of[(s, t)] = status
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in m.points], [centre[s], centre[t]], atol=1e-6)
        assert (m.color.r, m.color.g, m.color.b) == pytest.approx(viz.COLOURS[viz.verdict(status)][:3])
    assert len(status_of) == len(lines)  # one marker per closure
    kept = {(lc.source_id, lc.target_id) for lc in res.closures}
    assert {p for p, st in status_of.items() if st == "kept"} == kept
    assert {(lc.source_id, lc.target_id) for lc in closures} >= kept  # every kept one was written
    # the cloud: in map, bounded, covering the corrected submaps
    cloud = clouds[0]
    assert cloud.header.frame_id == "map"
    pts = read_xyz(cloud)
    assert 1000 < len(pts) <= processed.config.viz.cloud_max_points
    poses = {s.id: M.T_from_pose_msg(p) for s, p in zip(submaps, pose_array.poses)}
    allpts = np.concatenate([geo.transform_points(poses[s.id], s.points.astype(float)) for s in submaps])
    v = processed.config.viz.cloud_voxel_m
    lo, hi = allpts.min(0), allpts.max(0)
    assert np.all(pts.min(0) >= lo - 1e-3) and np.all(pts.max(0) <= hi + 1e-3)
    np.testing.assert_allclose(pts[:, :2].min(0), lo[:2], atol=2 * v)
    np.testing.assert_allclose(pts[:, :2].max(0), hi[:2], atol=2 * v)


def test_viz_messages_decode_as_the_ros_types(processed):
    """What Foxglove / rviz2 receive: the rosidl-generated classes read the bag's CDR bytes."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    with BagReader(processed.output_bag) as r:
        raw = {t: b for t, _, _, b in r.raw_messages(["/loop_closures/markers", "/slam/map_cloud"])}
    ma = deserialize_message(raw["/loop_closures/markers"], MarkerArray)
    pc = deserialize_message(raw["/slam/map_cloud"], PointCloud2)
    assert len([m for m in ma.markers if m.ns == viz.NS_LINES]) == processed.result.closures_offered
    assert [f.name for f in pc.fields] == ["x", "y", "z"] and pc.width * pc.height > 1000

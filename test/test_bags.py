"""rosbag2 round trips (mcap and sqlite3) with the custom messages, and clear errors on bad bags."""
import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.bags import BagError, BagReader, BagWriter
from bathy_lc_ros.io.typestore import LOOP_CLOSURE, SUBMAP
from bathy_lc_ros.types import LoopClosure, Submap


def make_closure(rng, i):
    T = geo.make_T(geo.rpy_to_R(*rng.normal(0, 0.02, 3)), rng.normal(0, 5, 3))
    A = rng.normal(size=(6, 6))
    return LoopClosure(source_id=10 + i, target_id=i, source_stamp_ns=5_000_000_123 + i, target_stamp_ns=1_000_000_007,
                       T_target_source=T, covariance=A @ A.T, num_matches=5 + i, consistency_rms_before=3.5,
                       consistency_rms_after=1.25)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_custom_messages(tmp_path, rng, storage):
    closures = [make_closure(rng, i) for i in range(3)]
    pts = rng.normal(0, 30, size=(8192, 3)).astype(np.float32)
    T_odom_submap = geo.make_T(geo.rot_z(0.3), [10, 20, -3])
    sm = Submap(4, 7_000_000_000, T_odom_submap, 6_000_000_000, 8_000_000_000, pts, travelled_m=1234.5)
    path = tmp_path / "bag"
    with BagWriter(path, storage) as w:
        w.write("/submaps", sm.stamp_ns, M.submap_msg(sm), SUBMAP)
        for lc in closures:
            w.write("/loop_closures", lc.source_stamp_ns, M.loop_closure_msg(lc), LOOP_CLOSURE)
    with BagReader(path) as r:
        assert r.topics == {"/submaps": SUBMAP, "/loop_closures": LOOP_CLOSURE}
        assert r.message_count("/loop_closures") == 3
        got = [M.loop_closure_from_msg(m.msg) for m in r.messages(["/loop_closures"])]
        sm2 = M.submap_from_msg(next(iter(r.messages(["/submaps"]))).msg)
    for a, b in zip(closures, got):
        assert (a.source_id, a.target_id, a.source_stamp_ns, a.target_stamp_ns, a.num_matches) == \
               (b.source_id, b.target_id, b.source_stamp_ns, b.target_stamp_ns, b.num_matches)
        np.testing.assert_allclose(b.T_target_source, a.T_target_source, atol=1e-12)
        np.testing.assert_allclose(b.covariance, a.covariance)
        assert b.consistency_rms_before == pytest.approx(3.5) and b.consistency_rms_after == pytest.approx(1.25)
    np.testing.assert_array_equal(sm2.points, pts)
    assert sm2.travelled_m == 1234.5
    np.testing.assert_allclose(sm2.T_odom_submap, T_odom_submap, atol=1e-12)
    assert (sm2.id, sm2.stamp_ns, sm2.first_ping_stamp_ns, sm2.last_ping_stamp_ns) == (4, 7e9, 6e9, 8e9)


def write_odom_bag(path, n=50, storage="mcap"):
    with BagWriter(path, storage) as w:
        for i in range(n):
            w.write("/dr/odom", i * 10**8, M.odometry(i * 10**8, geo.make_T(t=[i, 0, 0])), "nav_msgs/msg/Odometry")


def test_missing_topic_and_wrong_type_are_named(tmp_path):
    write_odom_bag(tmp_path / "b")
    with BagReader(tmp_path / "b") as r:
        assert list(r.messages(["/absent"])) == [] and list(r.raw_messages(["/absent"])) == []
        with pytest.raises(BagError, match="missing topic /mbes/pings"):
            r.require({"/mbes/pings": "sensor_msgs/msg/PointCloud2"})
        with pytest.raises(BagError, match="/dr/odom has type nav_msgs/msg/Odometry, expected sensor_msgs"):
            r.require({"/dr/odom": "sensor_msgs/msg/PointCloud2"})


def test_unreadable_and_missing_bags(tmp_path):
    with pytest.raises(BagError, match="not found"):
        BagReader(tmp_path / "nope")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("this: [is not a bag")
    with pytest.raises(BagError, match="cannot read bag"):
        BagReader(junk)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag_is_an_error_not_silence(tmp_path, storage):
    path = tmp_path / "b"
    write_odom_bag(path, n=2000, storage=storage)
    data = next(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BagError):
        with BagReader(path) as r:
            msgs = list(r.messages(["/dr/odom"]))
            assert len(msgs) == 2000, "a truncated bag must not read back complete"


def test_writer_refuses_to_clobber(tmp_path):
    write_odom_bag(tmp_path / "b", n=1)
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "b")
    with pytest.raises(BagError, match="unknown storage"):
        BagWriter(tmp_path / "c", storage="rosbag1")

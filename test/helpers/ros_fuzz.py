"""Malformed PointCloud2 / Odometry streams for the fuzz tests (deterministic for a seed).

``fuzz_stream(rng, n)`` yields ``(topic, raw_bytes, intrinsic_reason)``: the CDR bytes to publish and the
reason the message's content alone makes it bad (``None``: well-formed; then only the stream state —
order, stale or future stamps, frame — may still reject it). Valid DR and pings of a straight survey are
interleaved with the bad ones so that the state-dependent checks run too.
"""
from __future__ import annotations

import copy

import numpy as np

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.io import messages as M
from bathy_lc_ros.io.typestore import serialize
from bathy_lc_ros.nodes.validation import ODOMETRY, POINTCLOUD2, BadMessage, check_odometry, check_ping, decode

NS = 10**9
T0 = 1_700_000_000 * NS
PINGS, ODOM = "/mbes/pings", "/dr/odom"
MAX_POINTS = 100_000  # ros.max_ping_points for the fuzzed node


def _valid_ping(rng, stamp, beams=32):
    pts = np.column_stack([np.zeros(beams), np.linspace(-30, 30, beams), -50 + rng.normal(0, 0.5, beams)])
    return M.xyz_cloud(stamp, "mbes_link", pts.astype(np.float32))


def _valid_odom(stamp):
    t = (stamp - T0) / NS
    return M.odometry(stamp, geo.make_T(geo.rot_z(0.01), [2.0 * t, 0.0, -40.0]))


def _mutate_cloud(rng, msg):
    m = copy.deepcopy(msg)
    kind = int(rng.integers(0, 16))
    if kind == 0:  # drop a coordinate field
        m.fields = [f for f in m.fields if f.name != ("x", "y", "z")[rng.integers(3)]]
    elif kind == 1:  # random datatype
        f = m.fields[rng.integers(len(m.fields))]
        f.datatype = int(rng.integers(0, 12))
    elif kind == 2:  # offset outside the point
        f = m.fields[rng.integers(len(m.fields))]
        f.offset = int(rng.integers(m.point_step - 3, 1000))
    elif kind == 3:  # truncated data
        m.data = m.data[: int(rng.integers(0, len(m.data)))]
    elif kind == 4:  # NaN/Inf everywhere
        m.data = np.full(len(m.data) // 4, rng.choice([np.nan, np.inf, -np.inf]), dtype=np.float32).view(np.uint8)
    elif kind == 5:  # some NaN points (valid: is_dense false)
        a = m.data.view(np.float32).copy()
        a[rng.integers(0, len(a), 10)] = np.nan
        m.data = a.view(np.uint8)
    elif kind == 6:  # empty
        m.width, m.row_step, m.data = 0, 0, m.data[:0]
    elif kind == 7:  # claims to be huge
        m.width = int(rng.integers(MAX_POINTS + 1, 10**9))
        m.row_step = m.width * m.point_step
    elif kind == 8:  # point_step 0 / row_step too small
        if rng.random() < 0.5:
            m.point_step = 0
        else:
            m.row_step = m.point_step * m.width - 1
    elif kind == 9:  # random field names
        for f in m.fields:
            f.name = rng.choice(["x", "y", "z", "intensity", "", "X", "xx"])
    elif kind == 10:  # height > 1 with inconsistent data
        m.height = int(rng.integers(2, 50))
    elif kind == 11:  # big endian flag (decodes to garbage values, still a cloud)
        m.is_bigendian = True
    elif kind == 12:  # empty / random frame
        m.header.frame_id = rng.choice(["", "base_link", "odom", "sonar_link", "mbes_link "])
    elif kind == 13:  # invalid nanosec
        m.header.stamp.nanosec = int(rng.integers(NS, 2**32))
    elif kind == 14:  # far future
        m.header.stamp = M.time_msg(M.stamp_ns(m.header.stamp) + int(rng.integers(10**3, 10**8)) * NS)
    else:  # out of order (a few seconds back) / far past
        back = int(rng.integers(1, 20)) if rng.random() < 0.5 else int(rng.integers(1000, 10**6))
        m.header.stamp = M.time_msg(max(M.stamp_ns(m.header.stamp) - back * NS, 0))
    return m


def _mutate_odom(rng, msg):
    m = copy.deepcopy(msg)
    kind = int(rng.integers(0, 9))
    q = m.pose.pose.orientation
    if kind == 0:
        q.w = float(rng.uniform(1.01, 5.0))  # unnormalised
    elif kind == 1:
        q.x = q.y = q.z = q.w = 0.0
    elif kind == 2:
        setattr(m.pose.pose.position, "xyz"[rng.integers(3)], float(rng.choice([np.nan, np.inf])))
    elif kind == 3:
        setattr(q, "xyzw"[rng.integers(4)], float("nan"))
    elif kind == 4:
        m.header.frame_id = rng.choice(["", "map", "world"])
    elif kind == 5:
        m.child_frame_id = rng.choice(["", "mbes_link", "odom"])
    elif kind == 6:
        m.header.stamp.nanosec = int(rng.integers(NS, 2**32))
    elif kind == 7:
        m.header.stamp = M.time_msg(M.stamp_ns(m.header.stamp) + int(rng.integers(10**3, 10**8)) * NS)
    else:
        m.header.stamp = M.time_msg(max(M.stamp_ns(m.header.stamp) - int(rng.integers(200, 10**6)) * NS, 0))
    return m


def _corrupt_bytes(rng, raw: bytes) -> bytes:
    kind = int(rng.integers(0, 4))
    if kind == 0:
        return raw[: int(rng.integers(0, max(len(raw) // 3, 1)))]
    if kind == 1:
        return bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8))
    if kind == 2:
        b = bytearray(raw)
        b[4:8] = rng.integers(200, 256, 4, dtype=np.uint8).tobytes()  # a huge first length field
        return bytes(b)[:200]
    return raw[:4]


def intrinsic_reason(topic: str, raw: bytes) -> str | None:
    """The content-only verdict of the node's validators (decode + check_*): reason or None."""
    try:
        if topic == PINGS:
            check_ping(decode(raw, POINTCLOUD2), MAX_POINTS)
        else:
            check_odometry(decode(raw, ODOMETRY), "odom", "base_link")
    except BadMessage as exc:
        return exc.reason
    return None


def fuzz_stream(rng: np.random.Generator, n: int, bad_fraction: float = 0.6):
    """n messages: a valid survey (10 Hz DR, 1 Hz pings) with bad ones mixed in."""
    k = 0
    for i in range(n):
        stamp = T0 + k * NS // 10
        is_ping = i % 4 == 0
        good = _valid_ping(rng, stamp) if is_ping else _valid_odom(stamp)
        k += 1
        topic, msgtype = (PINGS, POINTCLOUD2) if is_ping else (ODOM, ODOMETRY)
        if i < 40 or rng.random() > bad_fraction:
            raw = serialize(good, msgtype)
        elif rng.random() < 0.15:
            raw = _corrupt_bytes(rng, serialize(good, msgtype))
        else:
            bad = _mutate_cloud(rng, good) if is_ping else _mutate_odom(rng, good)
            try:
                raw = serialize(bad, msgtype)
            except Exception:  # a mutation rosbags cannot even serialize (e.g. nanosec overflow)
                raw = _corrupt_bytes(rng, serialize(good, msgtype))
        yield topic, raw, intrinsic_reason(topic, raw)

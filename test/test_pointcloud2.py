"""PointCloud2 decoding against hand-built messages: padding, offsets, endianness, NaN, bad input."""
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from bathy_lc_ros.io.pointcloud2 import (FLOAT32, FLOAT64, UINT8, UINT16, PointCloud2Error, pack_xyz, read_fields,
                                         read_xyz)


def field(name, offset, datatype, count=1):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count)


def cloud(fields, data, width, height=1, point_step=16, row_step=None, big=False):
    return SimpleNamespace(fields=fields, data=data, width=width, height=height, point_step=point_step,
                           row_step=row_step if row_step is not None else width * point_step, is_bigendian=big)


def packed_msg(pts):
    packed = pack_xyz(pts)
    return cloud([field(f.name, f.offset, f.datatype) for f in packed.fields], packed.data.tobytes(), len(pts),
                 point_step=packed.point_step)


def test_padded_layout_with_reordered_offsets():
    # intensity u16 at 0, pad, z f32 at 4, x f32 at 8, y f32 at 12, 8 bytes of padding -> point_step 24.
    pts = np.array([[1.5, -2.0, -300.25], [4.0, 5.0, -301.0], [-7.0, 8.5, -299.5]])
    buf = b"".join(struct.pack("<H2xfff8x", 7, z, x, y) for x, y, z in pts)
    msg = cloud([field("intensity", 0, UINT16), field("z", 4, FLOAT32), field("x", 8, FLOAT32), field("y", 12, FLOAT32)],
                buf, 3, point_step=24)
    np.testing.assert_allclose(read_xyz(msg), pts, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(read_fields(msg, ["intensity"])[:, 0], [7, 7, 7])


def test_big_endian_float64_and_row_padding():
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [10.0, 11.0, 12.0]])
    rows = [b"".join(struct.pack(">ddd", *p) for p in pts[2 * r:2 * r + 2]) + b"\0" * 5 for r in range(2)]
    msg = cloud([field("x", 0, FLOAT64), field("y", 8, FLOAT64), field("z", 16, FLOAT64)], b"".join(rows), 2,
                height=2, point_step=24, row_step=53, big=True)
    np.testing.assert_array_equal(read_xyz(msg), pts)


def test_nan_and_inf_points_are_dropped_not_the_rest():
    pts = np.array([[1, 2, 3], [np.nan, 0, 0], [4, np.inf, 6], [7, 8, 9]], dtype=np.float32)
    np.testing.assert_array_equal(read_xyz(packed_msg(pts)), pts[[0, 3]])


def test_pack_round_trip_with_extra_field(rng):
    pts = rng.normal(size=(500, 3)).astype(np.float32)
    inten = rng.uniform(0, 1, 500).astype(np.float32)
    packed = pack_xyz(pts, {"intensity": inten})
    msg = cloud([field(f.name, f.offset, f.datatype) for f in packed.fields], packed.data, 500,
                point_step=packed.point_step)
    np.testing.assert_array_equal(read_xyz(msg), pts.astype(np.float64))
    np.testing.assert_array_equal(read_fields(msg, ["intensity"])[:, 0], inten.astype(np.float64))


@pytest.mark.parametrize("mutate, expect", [
    (lambda m: setattr(m, "fields", m.fields[:2]), "missing field"),
    (lambda m: setattr(m, "data", m.data[:-5]), "truncated"),
    (lambda m: setattr(m, "fields", [field("x", 0, UINT8), *m.fields[1:]]), "must be FLOAT32"),
    (lambda m: setattr(m, "fields", [field("x", 0, 99), *m.fields[1:]]), "datatype 99"),
    (lambda m: setattr(m, "fields", [field("x", 10, FLOAT32), *m.fields[1:]]), "outside point_step"),
    (lambda m: setattr(m, "row_step", 3), "row_step"),
    (lambda m: setattr(m, "point_step", 0), "point_step"),
])
def test_bad_clouds_get_clear_errors(mutate, expect):
    msg = packed_msg(np.zeros((4, 3)))
    mutate(msg)
    with pytest.raises(PointCloud2Error, match=expect):
        read_xyz(msg, context="/mbes/pings[3]")
    with pytest.raises(PointCloud2Error, match=r"/mbes/pings\[3\]"):
        read_xyz(msg, context="/mbes/pings[3]")


def test_empty_cloud_gives_empty_array():
    msg = cloud([field("x", 0, FLOAT32), field("y", 4, FLOAT32), field("z", 8, FLOAT32)], b"", 0, point_step=12)
    assert read_xyz(msg).shape == (0, 3)

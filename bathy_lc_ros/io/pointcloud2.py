"""PointCloud2 <-> numpy for any field layout (offsets, padding, endianness, NaN), ROS-library free.

Works on any object with PointCloud2's attributes (rosbags or rclpy messages): the core never imports rclpy.
"""
from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

# sensor_msgs/PointField datatypes.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_DTYPES = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4", FLOAT32: "f4", FLOAT64: "f8"}
_NUMPY_TO_DATATYPE = {np.dtype(v).str[1:]: k for k, v in _DTYPES.items()}


class PointCloud2Error(ValueError):
    """A PointCloud2 message cannot be decoded; the message says why."""


class FieldSpec(NamedTuple):
    name: str
    offset: int
    datatype: int
    count: int = 1


class PackedCloud(NamedTuple):
    """What a PointCloud2 needs besides its header: build either a rosbags or an rclpy message from it."""

    fields: list[FieldSpec]
    point_step: int
    width: int
    data: np.ndarray  # uint8 bytes, little endian


def _data_bytes(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1) if data.dtype != np.uint8 else data.reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    try:  # array.array('B') from rclpy
        return np.frombuffer(memoryview(data), dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def read_fields(msg: Any, names: Sequence[str] = ("x", "y", "z"), *, skip_nans: bool = True,
                context: str = "PointCloud2") -> np.ndarray:
    """Decode the named fields of ``msg`` into an (N, len(names)) float64 array.

    Handles arbitrary offsets, point_step/row_step padding, big/little endian and ``height > 1``.
    With ``skip_nans`` rows with any NaN/Inf value are dropped (``is_dense=False`` clouds).
    Raises :class:`PointCloud2Error` prefixed with ``context`` on missing fields, wrong datatypes,
    inconsistent steps or truncated data.
    """
    try:
        height, width = int(msg.height), int(msg.width)
        point_step, row_step = int(msg.point_step), int(msg.row_step)
        big = bool(msg.is_bigendian)
        fields = {f.name: f for f in msg.fields}
        raw = _data_bytes(msg.data)
    except AttributeError as exc:
        raise PointCloud2Error(f"{context}: not a PointCloud2 ({exc})") from None
    except (ValueError, TypeError, OverflowError) as exc:
        raise PointCloud2Error(f"{context}: data is not a byte buffer ({type(exc).__name__}: {exc})") from None
    if height < 0 or width < 0:
        raise PointCloud2Error(f"{context}: negative size {height}x{width}")
    n = height * width
    if n == 0:
        return np.zeros((0, len(names)))
    missing = [nm for nm in names if nm not in fields]
    if missing:
        raise PointCloud2Error(f"{context}: missing field(s) {missing}; has {sorted(fields)}")
    if point_step <= 0:
        raise PointCloud2Error(f"{context}: point_step {point_step} must be positive")
    if row_step < width * point_step:
        raise PointCloud2Error(f"{context}: row_step {row_step} < width*point_step {width * point_step}")
    need = (height - 1) * row_step + width * point_step
    if raw.size < need:
        raise PointCloud2Error(f"{context}: truncated data: {raw.size} bytes, need {need} for {height}x{width} points")
    cols = []
    for nm in names:
        f = fields[nm]
        dt = _DTYPES.get(int(f.datatype))
        if dt is None:
            raise PointCloud2Error(f"{context}: field '{nm}' has unknown datatype {f.datatype}")
        size = np.dtype(dt).itemsize
        off = int(f.offset)
        if off < 0 or off + size > point_step:
            raise PointCloud2Error(f"{context}: field '{nm}' (offset {off}, {size} B) outside point_step {point_step}")
        dtype = np.dtype(dt).newbyteorder(">" if big else "<")
        rows = []
        for r in range(height):
            base = r * row_step + off
            view = np.ndarray(shape=(width,), dtype=dtype, buffer=raw, offset=base, strides=(point_step,))
            rows.append(view)
        cols.append(np.concatenate(rows).astype(np.float64))
    out = np.stack(cols, axis=1)
    if skip_nans:
        out = out[np.all(np.isfinite(out), axis=1)]
    return out


def read_xyz(msg: Any, context: str = "PointCloud2") -> np.ndarray:
    """(N, 3) float64 x, y, z of ``msg`` with NaN/Inf points dropped. x/y/z must be float32 or float64."""
    fields = {f.name: f for f in getattr(msg, "fields", [])}
    for nm in ("x", "y", "z"):
        if nm in fields and int(fields[nm].datatype) not in (FLOAT32, FLOAT64):
            raise PointCloud2Error(f"{context}: field '{nm}' must be FLOAT32 or FLOAT64, has datatype {fields[nm].datatype}")
    return read_fields(msg, ("x", "y", "z"), skip_nans=True, context=context)


def pack_fields(columns: Mapping[str, np.ndarray], dtype: str = "f4") -> PackedCloud:
    """Pack named equal-length columns (default float32) into a dense little-endian cloud."""
    names = list(columns)
    if not names:
        raise PointCloud2Error("pack_fields: no columns")
    n = len(np.asarray(columns[names[0]]))
    arrays = []
    for nm in names:
        a = np.asarray(columns[nm])
        if a.ndim != 1 or len(a) != n:
            raise PointCloud2Error(f"pack_fields: column '{nm}' has shape {a.shape}, expected ({n},)")
        arrays.append(a.astype(dtype))
    rec = np.empty(n, dtype=[(nm, "<" + dtype) for nm in names])
    for nm, a in zip(names, arrays):
        rec[nm] = a
    size = np.dtype(dtype).itemsize
    dt_code = _NUMPY_TO_DATATYPE[np.dtype(dtype).str[1:]]
    fields = [FieldSpec(nm, i * size, dt_code, 1) for i, nm in enumerate(names)]
    return PackedCloud(fields, size * len(names), n, rec.view(np.uint8).reshape(-1).copy())


def pack_xyz(points: np.ndarray, extra: Mapping[str, np.ndarray] | None = None) -> PackedCloud:
    """Pack (N, 3) points (+ optional extra float columns, e.g. intensity) as float32 x, y, z[, ...]."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PointCloud2Error(f"pack_xyz: points must be (N, 3), got {points.shape}")
    cols = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
    cols.update(extra or {})
    return pack_fields(cols)

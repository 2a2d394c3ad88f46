"""sensor_msgs/PointCloud2 <-> numpy, for rospy messages and rosbags messages alike.

The codec is duck-typed: a message is anything with `height`, `width`, `fields` (each with `name`,
`offset`, `datatype`, `count`), `is_bigendian`, `point_step`, `row_step` and `data`. rospy gives
`data` as `bytes`, rosbags as a numpy uint8 array; both are viewed in place through one structured
numpy dtype (never point by point). rospy and rosbags types are imported lazily, inside the two
helpers that build messages, so importing this module needs numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from stair_detector.errors import StairDetectorError

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

# PointField datatype -> numpy type code (byte order added per message).
DATATYPE_TO_NUMPY = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2",
                     INT32: "i4", UINT32: "u4", FLOAT32: "f4", FLOAT64: "f8"}
_NUMPY_TO_DATATYPE = {np.dtype(code).newbyteorder("<").str[1:]: dt for dt, code in DATATYPE_TO_NUMPY.items()}
_DATATYPE_NAMES = {INT8: "INT8", UINT8: "UINT8", INT16: "INT16", UINT16: "UINT16",
                   INT32: "INT32", UINT32: "UINT32", FLOAT32: "FLOAT32", FLOAT64: "FLOAT64"}

XYZ = ("x", "y", "z")


class CloudError(StairDetectorError):
    """A PointCloud2 message cannot be decoded, or arrays cannot be encoded into one."""


@dataclass
class DecodedCloud:
    """xyz (N, 3) float64 with non-finite rows dropped, or (height, width, 3) with NaNs kept when
    decoded with keep_organized=True; `extra` holds the other fields for the same rows/cells,
    shape (N,) or (N, count) (organized: (height, width) or (height, width, count)), native byte
    order, the message's own dtype."""
    xyz: np.ndarray
    extra: dict = field(default_factory=dict)
    height: int = 0
    width: int = 0

    def __len__(self) -> int:
        return int(np.prod(self.xyz.shape[:-1]))


def _field_names(fields: Sequence[Any]) -> str:
    return ", ".join(str(f.name) for f in fields) or "(none)"


def cloud_dtype(fields: Sequence[Any], point_step: int, is_bigendian: bool = False,
                names: Optional[Iterable[str]] = None) -> np.dtype:
    """Structured dtype of one point (itemsize = point_step) holding `names` (default: every field).

    Fields named "" or "_" (PCL's padding) are left out unless asked for by name.
    """
    order = ">" if is_bigendian else "<"
    wanted = None if names is None else list(names)
    by_name: dict = {}
    for f in fields:
        name = str(f.name)
        if wanted is None and name in ("", "_"):
            continue
        if wanted is not None and name not in wanted:
            continue
        if name in by_name:
            raise CloudError(f"PointCloud2 has the field '{name}' twice (fields: {_field_names(fields)})")
        by_name[name] = f
    if wanted is not None:
        missing = [n for n in wanted if n not in by_name]
        if missing:
            raise CloudError(f"PointCloud2 has no field '{missing[0]}' (fields: {_field_names(fields)})")
    else:
        wanted = list(by_name)

    out_names, formats, offsets = [], [], []
    for name in wanted:
        f = by_name[name]
        datatype, offset = int(f.datatype), int(f.offset)
        count = max(int(f.count), 1)  # some publishers write count 0 for a scalar
        if datatype not in DATATYPE_TO_NUMPY:
            raise CloudError(f"PointCloud2 field '{name}' has unknown datatype {datatype}; "
                             f"expected 1 (INT8) to 8 (FLOAT64)")
        base = np.dtype(order + DATATYPE_TO_NUMPY[datatype])
        end = offset + base.itemsize * count
        if offset < 0 or end > point_step:
            raise CloudError(f"PointCloud2 field '{name}' ends at byte {end} but point_step is {point_step}")
        out_names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
    return np.dtype({"names": out_names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _byte_buffer(data: Any) -> np.ndarray:
    """A flat uint8 view of `data` (bytes, bytearray, memoryview or uint8 array) - no copy."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8 or data.ndim != 1 or not data.flags.c_contiguous:
            data = np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        return data
    if isinstance(data, (list, tuple)):  # a hand-built message; costs a copy
        return np.asarray(data, dtype=np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError) as exc:
        raise CloudError(f"PointCloud2 data of type {type(data).__name__} is not a byte buffer ({exc})") from None


def _grid(msg: Any, dtype: np.dtype) -> np.ndarray:
    """The (height, width) structured view of the message's data, honouring row_step padding."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    buf = _byte_buffer(msg.data)
    if height * width == 0:
        return np.zeros((height, width), dtype=dtype)
    if row_step < width * point_step:
        raise CloudError(f"PointCloud2 row_step {row_step} is smaller than width*point_step "
                         f"({width}*{point_step} = {width * point_step})")
    need = row_step * height
    if buf.size < need:
        raise CloudError(f"PointCloud2 data has {buf.size} bytes, shorter than row_step*height "
                         f"({row_step}*{height} = {need})")
    if row_step == width * point_step:
        return np.frombuffer(buf, dtype=dtype, count=height * width).reshape(height, width)
    return np.ndarray((height, width), dtype=dtype, buffer=buf, offset=0, strides=(row_step, point_step))


def _native(a: np.ndarray) -> np.ndarray:
    return a.astype(a.dtype.newbyteorder("="), copy=False) if not a.dtype.isnative else a


def decode(msg: Any, fields: Optional[Iterable[str]] = None, keep_organized: bool = False) -> DecodedCloud:
    """Decode a PointCloud2 (rospy or rosbags) into float64 xyz plus the other fields.

    `fields` names the extra fields to return (default: all but x, y, z and padding "_"); an
    unknown name is an error. Rows whose x, y or z is not finite are dropped unless
    `keep_organized`, which returns (height, width, 3) with NaNs kept. An empty cloud (height*width
    == 0) decodes to 0 points.
    """
    try:
        msg_fields = list(msg.fields)
        height, width = int(msg.height), int(msg.width)
        point_step, is_big = int(msg.point_step), bool(msg.is_bigendian)
        _ = (int(msg.row_step), msg.data)
    except (AttributeError, TypeError, ValueError) as exc:
        raise CloudError(f"not a PointCloud2 message: {exc}") from None
    if height * width == 0:
        # An empty cloud is not a format error: 0 points (the detector refuses it later). Its
        # fields are still honoured when they are valid, so the extra keys match a full cloud's.
        try:
            return _decode(msg, msg_fields, height, width, point_step, is_big, fields, keep_organized)
        except CloudError:
            shape = (height, width, 3) if keep_organized else (0, 3)
            return DecodedCloud(xyz=np.empty(shape), extra={}, height=height, width=width)
    return _decode(msg, msg_fields, height, width, point_step, is_big, fields, keep_organized)


def _decode(msg, msg_fields, height, width, point_step, is_big, fields, keep_organized) -> DecodedCloud:
    present = {str(f.name) for f in msg_fields}
    for axis in XYZ:
        if axis not in present:
            raise CloudError(f"PointCloud2 has no '{axis}' field (fields: {_field_names(msg_fields)})")
    if fields is None:
        extra_names = [str(f.name) for f in msg_fields if str(f.name) not in XYZ and str(f.name) not in ("", "_")]
    else:
        extra_names = list(dict.fromkeys(str(n) for n in fields if n not in XYZ))
    dtype = cloud_dtype(msg_fields, point_step, is_big, names=list(XYZ) + extra_names)
    for axis in XYZ:
        if dtype.fields[axis][0].shape:
            raise CloudError(f"PointCloud2 field '{axis}' has count {dtype.fields[axis][0].shape[0]}; expected 1")
    grid = _grid(msg, dtype)

    xyz = np.empty(grid.shape + (3,), dtype=np.float64)
    for i, axis in enumerate(XYZ):
        xyz[..., i] = grid[axis]
    if keep_organized:
        extra = {name: np.array(_native(grid[name])) for name in extra_names}
        return DecodedCloud(xyz=xyz, extra=extra, height=height, width=width)

    xyz = xyz.reshape(-1, 3)
    flat = grid.reshape(-1)
    # Column by column and take() on indices: several times faster than isfinite(xyz).all(axis=1)
    # and boolean row indexing, which matters at 10 Hz x 130k points.
    finite = np.isfinite(xyz[:, 0])
    finite &= np.isfinite(xyz[:, 1])
    finite &= np.isfinite(xyz[:, 2])
    if finite.all():
        extra = {name: np.ascontiguousarray(_native(flat[name])) for name in extra_names}
    else:
        keep = np.flatnonzero(finite)
        xyz = xyz.take(keep, axis=0)
        extra = {name: _native(flat[name].take(keep, axis=0)) for name in extra_names}
    return DecodedCloud(xyz=xyz, extra=extra, height=height, width=width)


# --------------------------------------------------------------------------------------- encode

def _as_points(xyz: Any) -> np.ndarray:
    a = np.asarray(xyz)
    if a.ndim < 2 or a.shape[-1] != 3 or a.ndim > 3:
        raise CloudError(f"points must have shape (N, 3) or (H, W, 3), got {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise CloudError(f"points must be real numbers, got dtype {a.dtype}")
    return a


def _extra_column(name: str, values: Any, lead: tuple) -> np.ndarray:
    a = np.asarray(values)
    if a.shape[:len(lead)] != lead or a.ndim > len(lead) + 1:
        raise CloudError(f"extra field '{name}' has shape {a.shape}; expected {lead} or {lead + ('count',)}")
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    elif a.dtype.kind in "iu" and a.dtype.itemsize == 8:
        # PointCloud2 has no 64-bit integers; numpy's default int is one, so narrow when it fits.
        target = np.int32 if a.dtype.kind == "i" else np.uint32
        info = np.iinfo(target)
        if a.size and (a.min() < info.min or a.max() > info.max):
            raise CloudError(f"extra field '{name}' ({a.dtype}) has values outside {np.dtype(target).name}; "
                             f"PointCloud2 has no 64-bit integers")
        a = a.astype(target)
    elif a.dtype == np.float16:
        a = a.astype(np.float32)
    key = a.dtype.newbyteorder("<").str[1:] if a.dtype.kind in "iuf" else None
    if key not in _NUMPY_TO_DATATYPE:
        raise CloudError(f"extra field '{name}' has dtype {a.dtype}, which PointCloud2 cannot hold")
    return a


def _layout(xyz: np.ndarray, extra: Optional[Mapping[str, Any]]):
    lead = xyz.shape[:-1]
    columns = [(axis, np.dtype("<f4"), 1) for axis in XYZ]
    arrays = {}
    for name, values in (extra or {}).items():
        name = str(name)
        if name in XYZ or name in arrays or not name:
            raise CloudError(f"extra field name '{name}' is empty or clashes with another field")
        a = _extra_column(name, values, lead)
        count = a.shape[-1] if a.ndim == len(lead) + 1 else 1
        if count < 1:
            raise CloudError(f"extra field '{name}' has count 0")
        arrays[name] = a
        columns.append((name, a.dtype.newbyteorder("<"), count))
    fields, names, formats, offsets = [], [], [], []
    offset, align = 0, 1
    for name, dt, count in columns:
        offset = -(-offset // dt.itemsize) * dt.itemsize  # natural alignment, as PCL and drivers do
        fields.append((name, offset, _NUMPY_TO_DATATYPE[dt.str[1:]], count))
        names.append(name)
        formats.append(dt if count == 1 else (dt, (count,)))
        offsets.append(offset)
        offset += dt.itemsize * count
        align = max(align, dt.itemsize)
    point_step = -(-offset // align) * align
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    return fields, point_step, dtype, arrays


def encode_fields_and_data(xyz: Any, extra: Optional[Mapping[str, Any]] = None):
    """The message-free part of encoding: ([(name, offset, datatype, count)], point_step, data bytes).

    x, y, z become FLOAT32 at 0, 4, 8; each extra array keeps its dtype (float32, uint16 ring,
    int32 step index...; int64 is narrowed to int32 when its values fit, bool becomes UINT8), at
    its natural alignment; little-endian. Points are written row-major, so an (H, W, 3) input gives
    an organized layout of H rows.
    """
    pts = _as_points(xyz)
    fields, point_step, dtype, arrays = _layout(pts, extra)
    n = int(np.prod(pts.shape[:-1]))
    out = np.zeros(n, dtype=dtype)
    flat = pts.reshape(n, 3)
    for i, axis in enumerate(XYZ):
        out[axis] = flat[:, i]
    for name, a in arrays.items():
        out[name] = a.reshape((n,) + a.shape[len(pts.shape) - 1:])
    return fields, point_step, out.tobytes()


def message_parts(xyz: Any, extra: Optional[Mapping[str, Any]] = None) -> dict:
    """Every PointCloud2 member except the header, as plain Python values (data is bytes)."""
    pts = _as_points(xyz)
    fields, point_step, data = encode_fields_and_data(pts, extra)
    height, width = (pts.shape[0], pts.shape[1]) if pts.ndim == 3 else (1, pts.shape[0])
    return {"height": int(height), "width": int(width), "fields": fields, "is_bigendian": False,
            "point_step": int(point_step), "row_step": int(point_step * width), "data": data,
            "is_dense": bool(np.isfinite(pts).all())}


def stamp_parts(stamp: Any) -> tuple:
    """(sec, nsec) from None, float seconds, (sec, nsec), rospy/genpy Time or rosbags Time."""
    if stamp is None:
        return 0, 0
    if isinstance(stamp, (tuple, list)) and len(stamp) == 2:
        return int(stamp[0]), int(stamp[1])
    if hasattr(stamp, "secs") and hasattr(stamp, "nsecs"):
        return int(stamp.secs), int(stamp.nsecs)
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        return int(stamp.sec), int(stamp.nanosec)
    try:
        value = float(stamp)
    except (TypeError, ValueError):
        raise CloudError(f"stamp {stamp!r} is not seconds, (sec, nsec) or a Time") from None
    if not np.isfinite(value) or value < 0:
        raise CloudError(f"stamp {stamp!r} is not a finite non-negative time")
    sec = int(value // 1)
    nsec = int(round((value - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return sec, nsec


def to_rospy(xyz: Any, extra: Optional[Mapping[str, Any]] = None, header: Any = None):
    """A rospy `sensor_msgs.msg.PointCloud2`; `header` is a std_msgs Header (default: empty)."""
    from sensor_msgs.msg import PointCloud2, PointField
    from std_msgs.msg import Header

    parts = message_parts(xyz, extra)
    parts["fields"] = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in parts["fields"]]
    return PointCloud2(header=header if header is not None else Header(), **parts)


def to_rosbags(xyz: Any, extra: Optional[Mapping[str, Any]] = None, frame_id: str = "",
               stamp_sec: int = 0, stamp_nsec: int = 0):
    """A rosbags ROS 1 (noetic store) `sensor_msgs__msg__PointCloud2`; data is a uint8 array."""
    from rosbags.typesys.stores.ros1_noetic import (builtin_interfaces__msg__Time, sensor_msgs__msg__PointCloud2,
                                                    sensor_msgs__msg__PointField, std_msgs__msg__Header)

    parts = message_parts(xyz, extra)
    parts["fields"] = [sensor_msgs__msg__PointField(name=n, offset=o, datatype=d, count=c)
                       for n, o, d, c in parts["fields"]]
    parts["data"] = np.frombuffer(parts["data"], dtype=np.uint8)
    header = std_msgs__msg__Header(seq=0, stamp=builtin_interfaces__msg__Time(sec=int(stamp_sec),
                                                                             nanosec=int(stamp_nsec)),
                                   frame_id=str(frame_id))
    return sensor_msgs__msg__PointCloud2(header=header, **parts)


MsgFactory = Union[None, str, Callable[..., Any]]


def encode(xyz: Any, extra: Optional[Mapping[str, Any]] = None, frame_id: str = "", stamp: Any = None,
           msg_factory: MsgFactory = None):
    """Encode points (and extra per-point arrays) into a PointCloud2 message.

    msg_factory: None or "rospy" -> rospy message (header.stamp a rospy.Time); "rosbags" -> rosbags
    ROS 1 message; a callable -> called as `msg_factory(frame_id=, stamp_sec=, stamp_nsec=,
    **message_parts(xyz, extra))` (fields as (name, offset, datatype, count) tuples, data as bytes)
    and its return value is returned. `stamp`: None, seconds, (sec, nsec) or a Time.
    """
    sec, nsec = stamp_parts(stamp)
    if msg_factory is None or msg_factory == "rospy":
        import rospy
        from std_msgs.msg import Header

        return to_rospy(xyz, extra, Header(seq=0, stamp=rospy.Time(sec, nsec), frame_id=str(frame_id)))
    if msg_factory == "rosbags":
        return to_rosbags(xyz, extra, frame_id, sec, nsec)
    if callable(msg_factory):
        return msg_factory(frame_id=str(frame_id), stamp_sec=sec, stamp_nsec=nsec, **message_parts(xyz, extra))
    raise CloudError(f"msg_factory {msg_factory!r} is not 'rospy', 'rosbags' or a callable")


__all__ = ["CloudError", "DecodedCloud", "decode", "encode", "encode_fields_and_data", "message_parts",
           "to_rospy", "to_rosbags", "cloud_dtype", "stamp_parts", "DATATYPE_TO_NUMPY",
           "INT8", "UINT8", "INT16", "UINT16", "INT32", "UINT32", "FLOAT32", "FLOAT64"]

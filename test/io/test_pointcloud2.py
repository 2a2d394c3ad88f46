"""PointCloud2 codec: against Debian's sensor_msgs.point_cloud2, rospy and rosbags serialization,
driver layouts (Velodyne), organized clouds, every datatype, big-endian data and every error."""
from __future__ import annotations

import io
import math
from types import SimpleNamespace

import numpy as np
import pytest

from stair_detector.errors import StairDetectorError
from stair_detector.io import pointcloud2 as pc2
from stair_detector.io.pointcloud2 import CloudError, decode, encode, encode_fields_and_data

NUMPY_OF = {pc2.INT8: np.int8, pc2.UINT8: np.uint8, pc2.INT16: np.int16, pc2.UINT16: np.uint16,
            pc2.INT32: np.int32, pc2.UINT32: np.uint32, pc2.FLOAT32: np.float32, pc2.FLOAT64: np.float64}

# velodyne_pointcloud's PointXYZIR with a per-point time, as the newer drivers publish it; PCL pads
# xyz to 16 bytes, so intensity sits at 16. point_step 32 leaves padding at 12-15, 22-23, 28-31.
VELODYNE = [("x", 0, pc2.FLOAT32), ("y", 4, pc2.FLOAT32), ("z", 8, pc2.FLOAT32),
            ("intensity", 16, pc2.FLOAT32), ("ring", 20, pc2.UINT16), ("time", 24, pc2.FLOAT32)]
VELODYNE_STEP = 32


def fake_msg(fields, data, height, width, point_step, row_step=None, is_bigendian=False):
    """A duck-typed message: what the codec must accept besides rospy and rosbags classes."""
    return SimpleNamespace(
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        data=data, height=height, width=width, point_step=point_step,
        row_step=point_step * width if row_step is None else row_step, is_bigendian=is_bigendian, is_dense=False)


def structured(fields, point_step, order="<"):
    return np.dtype({"names": [f[0] for f in fields],
                     "formats": [np.dtype(NUMPY_OF[f[2]]).newbyteorder(order) if f[3] == 1
                                 else (np.dtype(NUMPY_OF[f[2]]).newbyteorder(order), (f[3],)) for f in fields],
                     "offsets": [f[1] for f in fields], "itemsize": point_step})


def random_xyz(n, seed=0, nan_rows=()):
    xyz = np.random.default_rng(seed).uniform(-10, 10, (n, 3)).astype(np.float32)
    for r in nan_rows:
        xyz[r, r % 3] = np.nan
    return xyz


# ----------------------------------------------------------------------------- Debian / rospy

def test_decode_matches_debian_create_cloud_and_read_points():
    from sensor_msgs import point_cloud2 as debian
    from sensor_msgs.msg import PointField
    from std_msgs.msg import Header

    fields = [PointField("x", 0, PointField.FLOAT32, 1), PointField("y", 4, PointField.FLOAT32, 1),
              PointField("z", 8, PointField.FLOAT32, 1), PointField("intensity", 12, PointField.FLOAT32, 1),
              PointField("ring", 16, PointField.UINT16, 1)]
    xyz = random_xyz(40, seed=1, nan_rows=(3, 17, 29))
    points = [(float(p[0]), float(p[1]), float(p[2]), float(i) * 0.5, i % 16) for i, p in enumerate(xyz)]
    msg = debian.create_cloud(Header(frame_id="velodyne"), fields, points)

    out = decode(msg)
    expected = np.array(list(debian.read_points(msg, skip_nans=True)), dtype=np.float64)
    assert out.xyz.dtype == np.float64 and out.xyz.shape == (37, 3)
    np.testing.assert_array_equal(out.xyz, expected[:, :3])
    np.testing.assert_array_equal(out.extra["intensity"], expected[:, 3].astype(np.float32))
    np.testing.assert_array_equal(out.extra["ring"], expected[:, 4])
    assert out.extra["ring"].dtype == np.uint16 and out.extra["intensity"].dtype == np.float32
    assert (out.height, out.width) == (1, 40)


@pytest.mark.parametrize("datatype", sorted(NUMPY_OF))
def test_every_datatype_matches_debian(datatype):
    from sensor_msgs import point_cloud2 as debian
    from sensor_msgs.msg import PointField
    from std_msgs.msg import Header

    size = np.dtype(NUMPY_OF[datatype]).itemsize
    fields = [PointField("x", 0, PointField.FLOAT32, 1), PointField("y", 4, PointField.FLOAT32, 1),
              PointField("z", 8, PointField.FLOAT32, 1), PointField("v", 12, datatype, 1)]
    info = np.iinfo(NUMPY_OF[datatype]) if np.issubdtype(NUMPY_OF[datatype], np.integer) else None
    values = [info.min, info.max, 0, 1] if info else [-1.5, 2.25, 1e-3, 7.0]
    points = [(float(i), 2.0 * i, -1.0 * i, v) for i, v in enumerate(values)]
    msg = debian.create_cloud(Header(), fields, points)
    assert msg.point_step == 12 + size

    out = decode(msg)
    assert out.extra["v"].dtype == NUMPY_OF[datatype]
    np.testing.assert_array_equal(out.extra["v"], [p[3] for p in debian.read_points(msg)])
    np.testing.assert_array_equal(out.xyz, [p[:3] for p in debian.read_points(msg)])


def test_encoded_rospy_message_reads_back_with_debian_and_survives_serialization():
    from sensor_msgs import point_cloud2 as debian
    from sensor_msgs.msg import PointCloud2

    xyz = random_xyz(25, seed=2)
    extra = {"intensity": np.linspace(0, 1, 25, dtype=np.float32), "ring": (np.arange(25) % 4).astype(np.uint16),
             "step": np.arange(25, dtype=np.int32) - 3}
    msg = encode(xyz, extra, frame_id="base_link", stamp=12.25)
    assert isinstance(msg, PointCloud2)
    assert msg.header.frame_id == "base_link"
    assert (msg.header.stamp.secs, msg.header.stamp.nsecs) == (12, 250_000_000)
    assert msg.is_dense and not msg.is_bigendian and msg.height == 1 and msg.width == 25
    assert msg.row_step == msg.point_step * 25
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1), ("ring", 16, 4, 1),
        ("step", 20, 5, 1)]

    rows = list(debian.read_points(msg))
    np.testing.assert_array_equal(np.array([r[:3] for r in rows], dtype=np.float32), xyz)
    assert [r[4] for r in rows] == extra["ring"].tolist()
    assert [r[5] for r in rows] == extra["step"].tolist()

    buf = io.BytesIO()
    msg.serialize(buf)
    back = PointCloud2()
    back.deserialize(buf.getvalue())
    assert isinstance(back.data, bytes)
    out = decode(back)
    np.testing.assert_array_equal(out.xyz, xyz.astype(np.float64))
    for name, values in extra.items():
        np.testing.assert_array_equal(out.extra[name], values)
        assert out.extra[name].dtype == values.dtype


# ---------------------------------------------------------------------------------------- rosbags

@pytest.fixture(scope="module")
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def test_rosbags_round_trip_through_serialize_ros1(typestore):
    xyz = random_xyz(30, seed=3, nan_rows=(0, 11))
    extra = {"intensity": np.arange(30, dtype=np.float32), "ring": (np.arange(30) % 8).astype(np.uint16)}
    msg = encode(xyz, extra, frame_id="laser", stamp=(5, 7), msg_factory="rosbags")
    assert type(msg).__name__ == "sensor_msgs__msg__PointCloud2"
    assert msg.header.stamp.sec == 5 and msg.header.stamp.nanosec == 7 and msg.header.frame_id == "laser"
    assert not msg.is_dense

    raw = typestore.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2")
    back = typestore.deserialize_ros1(raw, "sensor_msgs/msg/PointCloud2")
    assert isinstance(back.data, np.ndarray) and back.data.dtype == np.uint8
    out = decode(back)
    keep = np.isfinite(xyz).all(axis=1)
    np.testing.assert_array_equal(out.xyz, xyz[keep].astype(np.float64))
    np.testing.assert_array_equal(out.extra["intensity"], extra["intensity"][keep])
    np.testing.assert_array_equal(out.extra["ring"], extra["ring"][keep])


def test_rospy_bytes_deserialized_by_rosbags_decode_the_same(typestore):
    xyz = random_xyz(20, seed=4)
    msg = encode(xyz, {"intensity": np.ones(20, np.float32)})
    buf = io.BytesIO()
    msg.serialize(buf)
    back = typestore.deserialize_ros1(buf.getvalue(), "sensor_msgs/msg/PointCloud2")
    a, b = decode(msg), decode(back)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.extra["intensity"], b.extra["intensity"])


def test_rosbags_data_is_viewed_in_place(typestore):
    msg = encode(random_xyz(10), msg_factory="rosbags")
    grid = pc2._grid(msg, pc2.cloud_dtype(msg.fields, msg.point_step, names=["x", "y", "z"]))
    assert np.shares_memory(grid, msg.data)
    raw = msg.data.tobytes()
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    as_bytes = fake_msg(fields, raw, 1, 10, msg.point_step)
    assert np.shares_memory(pc2._grid(as_bytes, grid.dtype), np.frombuffer(raw, np.uint8))  # bytes: no copy either
    padded = fake_msg(fields, raw + bytes(10), 2, 5, msg.point_step, row_step=5 * msg.point_step + 5)
    assert np.shares_memory(pc2._grid(padded, grid.dtype), np.frombuffer(padded.data, np.uint8))


# ------------------------------------------------------------------------------------- layouts

def velodyne_msg(n=64, seed=5, nan_rows=(2, 40)):
    rng = np.random.default_rng(seed)
    dtype = structured([(n_, o, d, 1) for n_, o, d in VELODYNE], VELODYNE_STEP)
    raw = np.full(n * VELODYNE_STEP, 0xAB, dtype=np.uint8)  # padding bytes hold garbage
    a = raw.view(dtype)
    xyz = random_xyz(n, seed, nan_rows)
    a["x"], a["y"], a["z"] = xyz.T
    a["intensity"] = rng.uniform(0, 255, n)
    a["ring"] = np.arange(n) % 32
    a["time"] = np.linspace(0.0, 0.1, n)
    return fake_msg([(n_, o, d, 1) for n_, o, d in VELODYNE], raw.tobytes(), 1, n, VELODYNE_STEP), a.copy(), xyz


def test_velodyne_layout_with_padding():
    msg, a, xyz = velodyne_msg()
    out = decode(msg)
    keep = np.isfinite(xyz).all(axis=1)
    assert len(out) == 62
    np.testing.assert_array_equal(out.xyz, xyz[keep])
    assert set(out.extra) == {"intensity", "ring", "time"}
    np.testing.assert_array_equal(out.extra["ring"], a["ring"][keep])
    np.testing.assert_array_equal(out.extra["time"], a["time"][keep])
    assert out.extra["ring"].dtype == np.uint16

    only_ring = decode(msg, fields=["ring"])
    assert set(only_ring.extra) == {"ring"}
    assert decode(msg, fields=[]).extra == {}


def test_row_step_padding_at_row_end():
    height, width, step, pad = 4, 5, 16, 7
    fields = [("x", 0, pc2.FLOAT32, 1), ("y", 4, pc2.FLOAT32, 1), ("z", 8, pc2.FLOAT32, 1), ("i", 12, pc2.UINT32, 1)]
    row_step = width * step + pad
    raw = np.full(height * row_step, 0xFF, dtype=np.uint8)  # 0xFF padding would decode to NaN if read
    xyz = random_xyz(height * width, seed=6).reshape(height, width, 3)
    ids = np.arange(height * width, dtype=np.uint32).reshape(height, width)
    dt = structured(fields, step)
    for r in range(height):
        row = raw[r * row_step:r * row_step + width * step].view(dt)
        row["x"], row["y"], row["z"] = xyz[r].T
        row["i"] = ids[r]
    msg = fake_msg(fields, raw.tobytes(), height, width, step, row_step)

    org = decode(msg, keep_organized=True)
    assert org.xyz.shape == (4, 5, 3) and org.extra["i"].shape == (4, 5)
    np.testing.assert_array_equal(org.xyz, xyz)
    np.testing.assert_array_equal(org.extra["i"], ids)
    flat = decode(msg)
    assert flat.xyz.shape == (20, 3)
    np.testing.assert_array_equal(flat.extra["i"], ids.reshape(-1))


def test_organized_cloud_with_nans():
    height, width = 3, 4
    xyz = random_xyz(height * width, seed=7).reshape(height, width, 3)
    xyz[0, 1] = np.nan
    xyz[2, 3, 2] = np.nan
    xyz[1, 2, 0] = np.inf
    ids = np.arange(12, dtype=np.int32).reshape(height, width)
    msg = encode(xyz, {"id": ids}, msg_factory="rosbags")
    assert (msg.height, msg.width) == (3, 4) and not msg.is_dense and msg.row_step == 4 * msg.point_step

    org = decode(msg, keep_organized=True)
    assert org.xyz.shape == (3, 4, 3)
    np.testing.assert_array_equal(np.isnan(org.xyz), np.isnan(xyz))
    np.testing.assert_array_equal(org.extra["id"], ids)

    flat = decode(msg)
    assert flat.xyz.shape == (9, 3) and np.isfinite(flat.xyz).all()
    np.testing.assert_array_equal(flat.extra["id"], [0, 2, 3, 4, 5, 7, 8, 9, 10])


def test_float64_fields_keep_full_precision():
    fields = [("x", 0, pc2.FLOAT64, 1), ("y", 8, pc2.FLOAT64, 1), ("z", 16, pc2.FLOAT64, 1),
              ("t", 24, pc2.FLOAT64, 1)]
    xyz = np.array([[1.0 + 1e-12, 2.0, 3.0], [np.nan, 0, 0], [-4.123456789012345, 5.5, 1e10]])
    a = np.zeros(3, dtype=structured(fields, 32))
    a["x"], a["y"], a["z"] = xyz.T
    a["t"] = [1e-15, 2.0, 3.0]
    out = decode(fake_msg(fields, a.tobytes(), 1, 3, 32))
    np.testing.assert_array_equal(out.xyz, xyz[[0, 2]])
    np.testing.assert_array_equal(out.extra["t"], [1e-15, 3.0])

    encoded = decode(encode(xyz[[0, 2]], {"t": np.array([1e-15, 3.0])}, msg_factory="rosbags"))
    assert encoded.extra["t"].dtype == np.float64
    np.testing.assert_array_equal(encoded.extra["t"], [1e-15, 3.0])


def test_count_greater_than_one():
    fields = [("x", 0, pc2.FLOAT32, 1), ("y", 4, pc2.FLOAT32, 1), ("z", 8, pc2.FLOAT32, 1),
              ("normal", 12, pc2.FLOAT32, 3), ("label", 24, pc2.UINT8, 2)]
    n = 6
    a = np.zeros(n, dtype=structured(fields, 28))
    xyz = random_xyz(n, seed=8, nan_rows=(4,))
    a["x"], a["y"], a["z"] = xyz.T
    a["normal"] = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    a["label"] = np.arange(n * 2, dtype=np.uint8).reshape(n, 2)
    out = decode(fake_msg(fields, a.tobytes(), 1, n, 28))
    keep = [0, 1, 2, 3, 5]
    assert out.extra["normal"].shape == (5, 3) and out.extra["label"].shape == (5, 2)
    np.testing.assert_array_equal(out.extra["normal"], a["normal"][keep])
    np.testing.assert_array_equal(out.extra["label"], a["label"][keep])

    fl, step, data = encode_fields_and_data(xyz, {"normal": a["normal"]})
    assert fl[3] == ("normal", 12, pc2.FLOAT32, 3) and step == 24 and len(data) == 24 * n
    back = decode(encode(xyz, {"normal": a["normal"]}, msg_factory="rosbags"))
    np.testing.assert_array_equal(back.extra["normal"], a["normal"][keep])


def test_big_endian_data():
    fields = [("x", 0, pc2.FLOAT32, 1), ("y", 4, pc2.FLOAT32, 1), ("z", 8, pc2.FLOAT32, 1),
              ("ring", 12, pc2.UINT16, 1), ("t", 16, pc2.FLOAT64, 1)]
    n = 9
    a = np.zeros(n, dtype=structured(fields, 24, order=">"))
    xyz = random_xyz(n, seed=9, nan_rows=(1,))
    a["x"], a["y"], a["z"] = xyz.T
    a["ring"] = np.arange(n) + 300  # > 255 so a byte-order mistake shows
    a["t"] = np.arange(n) * 0.125
    out = decode(fake_msg(fields, a.tobytes(), 1, n, 24, is_bigendian=True))
    keep = np.isfinite(xyz).all(axis=1)
    np.testing.assert_array_equal(out.xyz, xyz[keep])
    np.testing.assert_array_equal(out.extra["ring"], (np.arange(n) + 300)[keep])
    assert out.extra["ring"].dtype.isnative and out.extra["t"].dtype.isnative
    little = decode(fake_msg(fields, a.tobytes(), 1, n, 24, is_bigendian=False))
    assert not np.array_equal(little.extra["ring"], out.extra["ring"])


def test_padding_fields_named_underscore_are_skipped():
    fields = [("x", 0, pc2.FLOAT32, 1), ("y", 4, pc2.FLOAT32, 1), ("z", 8, pc2.FLOAT32, 1),
              ("_", 12, pc2.UINT8, 4), ("rgb", 16, pc2.FLOAT32, 1)]
    a = np.zeros(2, dtype=structured(fields, 20))
    out = decode(fake_msg(fields, a.tobytes(), 1, 2, 20))
    assert set(out.extra) == {"rgb"}


def test_hand_built_list_data_and_bytearray_are_accepted():
    msg = encode(random_xyz(3), msg_factory="rosbags")
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    for data in (list(msg.data), bytearray(msg.data.tobytes()), memoryview(msg.data.tobytes())):
        out = decode(fake_msg(fields, data, 1, 3, msg.point_step))
        np.testing.assert_array_equal(out.xyz, decode(msg).xyz)


# ----------------------------------------------------------------------------------------- empty

def test_empty_cloud_decodes_to_zero_points():
    from sensor_msgs.msg import PointCloud2

    out = decode(PointCloud2())  # no fields at all: still 0 points, not an error
    assert out.xyz.shape == (0, 3) and len(out) == 0
    msg = encode(np.empty((0, 3)), {"ring": np.empty(0, np.uint16)}, msg_factory="rosbags")
    assert msg.width == 0 and msg.row_step == 0
    out = decode(msg)
    assert out.xyz.shape == (0, 3) and out.extra["ring"].shape == (0,)
    out = decode(fake_msg([("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)], b"", 0, 640, 12))
    assert out.xyz.shape == (0, 3)


def test_all_nan_cloud_decodes_to_zero_points():
    out = decode(encode(np.full((5, 3), np.nan), msg_factory="rosbags"))
    assert out.xyz.shape == (0, 3)


# ---------------------------------------------------------------------------------------- errors

XYZ_FIELDS = [("x", 0, pc2.FLOAT32, 1), ("y", 4, pc2.FLOAT32, 1), ("z", 8, pc2.FLOAT32, 1)]


def check_error(msg, *needles, **kwargs):
    with pytest.raises(CloudError) as info:
        decode(msg, **kwargs)
    text = str(info.value)
    assert "\n" not in text
    for needle in needles:
        assert needle in text, text
    assert isinstance(info.value, StairDetectorError)


def test_missing_field_names_it_and_lists_the_present_ones():
    fields = [("x", 0, 7, 1), ("y", 4, 7, 1), ("intensity", 8, 7, 1)]
    check_error(fake_msg(fields, bytes(24), 1, 2, 12), "'z'", "x, y, intensity")


def test_short_data_says_both_numbers():
    check_error(fake_msg(XYZ_FIELDS, bytes(100), 1, 10, 12), "100", "120")
    check_error(fake_msg(XYZ_FIELDS, bytes(12 * 10 * 3 - 1), 3, 10, 12), "359", "360")


def test_point_step_smaller_than_a_field_end():
    fields = XYZ_FIELDS + [("t", 12, pc2.FLOAT64, 1)]
    check_error(fake_msg(fields, bytes(160), 1, 10, 16), "'t'", "20", "16")
    check_error(fake_msg(XYZ_FIELDS, bytes(80), 1, 10, 8), "'z'", "12", "8")
    count_fields = XYZ_FIELDS + [("n", 12, pc2.FLOAT32, 3)]
    check_error(fake_msg(count_fields, bytes(200), 1, 10, 20), "'n'", "24")


def test_unknown_datatype():
    check_error(fake_msg(XYZ_FIELDS[:2] + [("z", 8, 9, 1)], bytes(120), 1, 10, 12), "'z'", "datatype 9")
    check_error(fake_msg(XYZ_FIELDS + [("w", 12, 0, 1)], bytes(160), 1, 10, 16), "'w'", "datatype 0")
    # an unknown field the caller did not ask for is not decoded, so it is no error
    assert len(decode(fake_msg(XYZ_FIELDS + [("w", 12, 0, 1)], bytes(160), 1, 10, 16), fields=[])) == 10


def test_row_step_smaller_than_a_row():
    check_error(fake_msg(XYZ_FIELDS, bytes(240), 2, 10, 12, row_step=100), "row_step 100", "120")


def test_other_malformed_messages():
    check_error(fake_msg(XYZ_FIELDS + [("x", 12, 7, 1)], bytes(160), 1, 10, 16), "'x' twice")
    check_error(fake_msg(XYZ_FIELDS[1:] + [("x", 12, 7, 3)], bytes(240), 1, 10, 24), "'x'", "count 3")
    check_error(fake_msg(XYZ_FIELDS, bytes(120), 1, 10, 12), "'rgb'", "x, y, z", fields=["rgb"])
    check_error(fake_msg(XYZ_FIELDS, 12345, 1, 10, 12), "int")
    with pytest.raises(CloudError, match="not a PointCloud2"):
        decode(object())


def test_encode_errors():
    with pytest.raises(CloudError, match=r"\(N, 3\)"):
        encode_fields_and_data(np.zeros((4, 2)))
    with pytest.raises(CloudError, match="'ring'"):
        encode_fields_and_data(np.zeros((4, 3)), {"ring": np.zeros(3, np.uint16)})
    with pytest.raises(CloudError, match="'big'.*64-bit"):
        encode_fields_and_data(np.zeros((2, 3)), {"big": np.array([0, 2**40])})
    with pytest.raises(CloudError, match="'x'"):
        encode_fields_and_data(np.zeros((2, 3)), {"x": np.zeros(2)})
    with pytest.raises(CloudError, match="'name'"):
        encode_fields_and_data(np.zeros((2, 3)), {"name": np.array(["a", "b"])})
    with pytest.raises(CloudError, match="msg_factory"):
        encode(np.zeros((2, 3)), msg_factory="ros2")
    with pytest.raises(CloudError, match="stamp"):
        encode(np.zeros((2, 3)), stamp="yesterday", msg_factory="rosbags")


# ---------------------------------------------------------------------------------------- encode

def test_encode_layout_alignment_and_narrowing():
    fields, step, data = encode_fields_and_data(
        np.zeros((3, 3)), {"ring": np.zeros(3, np.uint16), "t": np.zeros(3), "step": np.arange(3),
                           "valid": np.ones(3, bool)})
    assert fields == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("ring", 12, 4, 1), ("t", 16, 8, 1),
                      ("step", 24, 5, 1), ("valid", 28, 2, 1)]
    assert step == 32 and len(data) == 96


def test_encode_with_a_callable_factory():
    seen = {}

    def factory(**parts):
        seen.update(parts)
        return "made"

    xyz = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0]])
    assert encode(xyz, frame_id="odom", stamp=1.5, msg_factory=factory) == "made"
    assert seen["frame_id"] == "odom" and (seen["stamp_sec"], seen["stamp_nsec"]) == (1, 500_000_000)
    assert seen["height"] == 1 and seen["width"] == 2 and seen["point_step"] == 12 and not seen["is_dense"]
    assert isinstance(seen["data"], bytes) and len(seen["data"]) == 24
    out = decode(fake_msg(seen["fields"], seen["data"], 1, 2, 12))
    np.testing.assert_array_equal(out.xyz, [[1.0, 2.0, 3.0]])


def test_stamp_parts():
    import rospy

    assert pc2.stamp_parts(None) == (0, 0)
    assert pc2.stamp_parts(3) == (3, 0)
    assert pc2.stamp_parts(1.999999999) == (1, 999_999_999)
    assert pc2.stamp_parts((4, 5)) == (4, 5)
    assert pc2.stamp_parts(rospy.Time(6, 7)) == (6, 7)
    assert pc2.stamp_parts(SimpleNamespace(sec=8, nanosec=9)) == (8, 9)
    for bad in (-1.0, math.inf, "x"):
        with pytest.raises(CloudError):
            pc2.stamp_parts(bad)


def test_to_rospy_and_to_rosbags_helpers():
    from std_msgs.msg import Header

    xyz = random_xyz(4, seed=10)
    r = pc2.to_rospy(xyz, {"i": np.arange(4, dtype=np.float32)}, Header(frame_id="a"))
    b = pc2.to_rosbags(xyz, {"i": np.arange(4, dtype=np.float32)}, "a", 1, 2)
    assert r.header.frame_id == b.header.frame_id == "a"
    assert bytes(r.data) == b.data.tobytes()
    np.testing.assert_array_equal(decode(r).xyz, decode(b).xyz)

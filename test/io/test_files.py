"""Cloud file readers and writers: round trips on generated clouds, NaN handling in every reader,
open3d-written files as an independent reference, every CloudFileError case and the real clouds."""
from __future__ import annotations

import os

import numpy as np
import pytest

from stair_detector.errors import StairDetectorError
from stair_detector.io.files import (CloudFileError, LoadedCloud, lzf_decompress, read_cloud, unpack_rgba,
                                     write_npy, write_pcd)



def assert_one_line_error(path: str, needles) -> None:
    """read_cloud(path) raises CloudFileError: one line, naming the file and each needle."""
    with pytest.raises(CloudFileError) as info:
        read_cloud(path)
    text = str(info.value)
    assert path in text and "\n" not in text
    for needle in needles:
        assert needle in text, text

def cloud(n=50, seed=0, nan_rows=(3, 20, 41)):
    """Points on a known staircase-ish grid plus extra fields; some rows non-finite in x, y or z."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([np.linspace(0.5, 3.0, n), rng.uniform(-1, 1, n), np.floor(np.linspace(0, 4, n)) * 0.17])
    xyz = xyz.astype(np.float32).astype(np.float64)  # what survives a float32 file exactly
    for k, r in enumerate(r for r in nan_rows if r < n):
        xyz[r, k % 3] = (np.nan, np.inf, -np.inf)[k % 3]
    extra = {"intensity": rng.uniform(0, 1, n).astype(np.float32), "ring": (np.arange(n) % 16).astype(np.uint16),
             "step": (np.arange(n) // 10).astype(np.int32), "normal": rng.normal(size=(n, 3)).astype(np.float32)}
    keep = np.isfinite(xyz).all(axis=1)
    return xyz, extra, keep


def check_same(loaded: LoadedCloud, xyz, extra, keep):
    assert loaded.xyz.dtype == np.float64 and loaded.xyz.shape == (int(keep.sum()), 3)
    assert np.isfinite(loaded.xyz).all()
    np.testing.assert_array_equal(loaded.xyz, xyz[keep])
    for name, values in extra.items():
        np.testing.assert_array_equal(loaded.extra[name], values[keep], err_msg=name)


def write(path, content: bytes) -> str:
    with open(path, "wb") as fh:
        fh.write(content)
    return str(path)


def lzf_compress(data: bytes) -> bytes:
    """A small greedy LZF compressor (test only), with overlapping matches for runs."""
    out, literal, table, i, n = bytearray(), bytearray(), {}, 0, len(data)

    def flush():
        while literal:
            chunk = literal[:32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
            del literal[:32]

    while i < n:
        if i + 2 < n:
            key = data[i:i + 3]
            j = table.get(key)
            table[key] = i
            if j is not None and i - j - 1 < 8192:
                length, limit = 3, min(264, n - i)
                while length < limit and data[j + length] == data[i + length]:
                    length += 1
                flush()
                offset, code = i - j - 1, length - 2
                if code < 7:
                    out.append((code << 5) | (offset >> 8))
                else:
                    out.extend(((7 << 5) | (offset >> 8), code - 7))
                out.append(offset & 0xFF)
                i += length
                continue
        literal.append(data[i])
        i += 1
    flush()
    return bytes(out)


def compressed_pcd(path, xyz, extra, mangle=None) -> str:
    """A binary_compressed PCD as PCL writes it: field-major arrays after LZF."""
    columns = [("x", xyz[:, 0].astype("<f4")), ("y", xyz[:, 1].astype("<f4")), ("z", xyz[:, 2].astype("<f4"))]
    columns += [(k, v.astype(v.dtype.newbyteorder("<"))) for k, v in extra.items()]
    types = {"f": "F", "i": "I", "u": "U"}
    header = ("VERSION 0.7\nFIELDS " + " ".join(k for k, _ in columns)
              + "\nSIZE " + " ".join(str(v.dtype.itemsize) for _, v in columns)
              + "\nTYPE " + " ".join(types[v.dtype.kind] for _, v in columns)
              + "\nCOUNT " + " ".join(str(v.shape[1] if v.ndim == 2 else 1) for _, v in columns)
              + f"\nWIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(xyz)}\nDATA binary_compressed\n")
    raw = b"".join(v.tobytes() for _, v in columns)
    packed = lzf_compress(raw)
    sizes = np.array([len(packed), len(raw)], dtype="<u4").tobytes()
    body = sizes + packed
    if mangle:
        body = mangle(body)
    return write(path, header.encode() + body)


# --------------------------------------------------------------------------------------- LZF

def test_lzf_literals_back_references_and_overlap():
    # literal "abc", then a back-reference of 6 bytes at distance 3 (overlapping: "abcabc"),
    # then a long reference (length 7 + 3 + 2 = 12) at distance 1 after literal "z" (a run of z).
    stream = bytes([2]) + b"abc" + bytes([(4 << 5) | 0, 2]) + bytes([0]) + b"z" + bytes([(7 << 5), 3, 0])
    assert lzf_decompress(stream, 22) == b"abcabcabcz" + b"z" * 12
    data = bytes(range(256)) * 20 + b"\0" * 5000 + os.urandom(3000)
    assert lzf_decompress(lzf_compress(data), len(data)) == data


@pytest.mark.parametrize("stream, size, needle", [
    (bytes([5]) + b"ab", 6, "past the end"),
    (bytes([(1 << 5) | 0, 5]), 3, "before the start"),
    (bytes([0]) + b"a" + bytes([(7 << 5)]), 10, "cut short"),
    (bytes([2]) + b"abc", 5, "3 bytes, 5 announced"),
    (bytes([2]) + b"abc", 2, "more than"),
])
def test_lzf_corrupt_streams(stream, size, needle):
    with pytest.raises(ValueError, match=needle):
        lzf_decompress(stream, size)


# --------------------------------------------------------------------------------------- PCD

@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_pcd_round_trip_drops_non_finite_rows_in_every_field(tmp_path, binary):
    xyz, extra, keep = cloud()
    path = write_pcd(tmp_path / "c.pcd", xyz, extra, binary=binary)
    loaded = read_cloud(path)
    assert loaded.format == ("pcd binary" if binary else "pcd ascii")
    assert loaded.organized_shape is None and loaded.path == path
    check_same(loaded, xyz, extra, keep)
    assert loaded.extra["ring"].dtype == np.uint16 and loaded.extra["step"].dtype == np.int32
    assert loaded.extra["normal"].shape == (47, 3)


def test_pcd_float64_and_int64_extras(tmp_path):
    xyz = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    extra = {"t": np.array([1e-15, 1.0 + 1e-12]), "id": np.array([2**40, -5], dtype=np.int64),
             "flag": np.array([True, False])}
    for binary in (True, False):
        loaded = read_cloud(write_pcd(tmp_path / f"t{binary}.pcd", xyz, extra, binary=binary))
        np.testing.assert_array_equal(loaded.extra["t"], extra["t"])
        np.testing.assert_array_equal(loaded.extra["id"], extra["id"])
        assert loaded.extra["id"].dtype == np.int64  # 2**40 does not fit in 32 bits
        np.testing.assert_array_equal(loaded.extra["flag"], [1, 0])
    small = read_cloud(write_pcd(tmp_path / "s.pcd", xyz, {"step": np.array([1, 2])}))
    assert small.extra["step"].dtype == np.int32  # numpy's default int64, narrowed for PCL


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_pcd_with_zero_points(tmp_path, binary):
    path = write_pcd(tmp_path / "e.pcd", np.empty((0, 3)), {"n": np.empty((0, 3), np.float32)}, binary=binary)
    loaded = read_cloud(path)
    assert loaded.xyz.shape == (0, 3) and loaded.extra["n"].shape == (0, 3)


def test_pcd_organized(tmp_path):
    xyz = np.random.default_rng(1).uniform(-1, 1, (4, 6, 3)).astype(np.float32).astype(np.float64)
    xyz[0, 0] = np.nan
    xyz[3, 5, 1] = np.nan
    label = np.arange(24, dtype=np.uint8).reshape(4, 6)
    loaded = read_cloud(write_pcd(tmp_path / "o.pcd", xyz, {"label": label}))
    assert loaded.organized_shape == (4, 6)
    assert loaded.xyz.shape == (22, 3)
    np.testing.assert_array_equal(loaded.extra["label"], np.delete(np.arange(24), [0, 23]))
    header = open(tmp_path / "o.pcd", "rb").read(300)
    assert b"WIDTH 6\nHEIGHT 4\n" in header


def test_pcd_binary_compressed_with_nans_and_extras(tmp_path):
    xyz, extra, keep = cloud(n=300, seed=2, nan_rows=(0, 150, 299))
    loaded = read_cloud(compressed_pcd(tmp_path / "c.pcd", xyz, extra))
    assert loaded.format == "pcd binary_compressed"
    check_same(loaded, xyz, extra, keep)


def test_pcd_binary_compressed_written_by_open3d(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(3)
    xyz = rng.uniform(-2, 2, (2000, 3))
    colors = rng.integers(0, 256, (2000, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pcd.colors = o3d.utility.Vector3dVector(colors / 255.0)
    path = str(tmp_path / "o3d.pcd")
    assert o3d.io.write_point_cloud(path, pcd, compressed=True)
    loaded = read_cloud(path)
    assert loaded.format == "pcd binary_compressed"
    np.testing.assert_allclose(loaded.xyz, xyz, atol=1e-6)
    np.testing.assert_array_equal(unpack_rgba(loaded.extra["rgb"])[:, :3], colors)


@pytest.mark.parametrize("ascii_", [True, False], ids=["ascii", "binary"])
def test_pcd_written_by_open3d(tmp_path, ascii_):
    import open3d as o3d

    xyz = np.random.default_rng(4).uniform(-2, 2, (500, 3))
    path = str(tmp_path / "o3d.pcd")
    o3d.io.write_point_cloud(path, o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)), write_ascii=ascii_)
    np.testing.assert_allclose(read_cloud(path).xyz, xyz, atol=1e-6)


def test_pcd_rgb_packed_float_and_padding_fields(tmp_path):
    rgba = np.array([[255, 0, 0, 255], [0, 128, 255, 10]], dtype=np.uint32)
    bits = (rgba[:, 3] << 24) | (rgba[:, 0] << 16) | (rgba[:, 1] << 8) | rgba[:, 2]
    header = (b"VERSION .7\nFIELDS x y z _ rgb\nSIZE 4 4 4 1 4\nTYPE F F F U F\nCOUNT 1 1 1 4 1\n"
              b"WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n")
    rec = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", 4), ("rgb", "<u4")])
    rec["x"] = [1, 2]
    rec["rgb"] = bits
    loaded = read_cloud(write(tmp_path / "rgb.pcd", header + rec.tobytes()))
    assert set(loaded.extra) == {"rgb"} and loaded.extra["rgb"].dtype == np.float32
    np.testing.assert_array_equal(unpack_rgba(loaded.extra["rgb"]), rgba)


def test_pcd_ascii_with_nan_text_and_integer_fields(tmp_path):
    text = (b"# comment\nVERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
            b"WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n"
            b"1 2 3 4294967295\nnan nan nan 7\n-1.5 0.25 1e-3 0\n")
    loaded = read_cloud(write(tmp_path / "a.pcd", text))
    np.testing.assert_array_equal(loaded.xyz, np.array([[1, 2, 3], [-1.5, 0.25, 1e-3]], dtype=np.float32))
    np.testing.assert_array_equal(loaded.extra["label"], [4294967295, 0])
    assert loaded.extra["label"].dtype == np.uint32


PCD_HEAD = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\nPOINTS 4\n"


@pytest.mark.parametrize("content, needles", [
    (PCD_HEAD + b"DATA binary\n" + bytes(47), ["truncated", "47 bytes", "48"]),
    (PCD_HEAD + b"DATA ascii\n1 2 3\n4 5 6\n7 8\n", ["truncated", "8 values", "12"]),
    (PCD_HEAD + b"DATA ascii\n1 2 3\n4 five 6\n7 8 9\n1 1 1\n", ["'five'", "point 1", "field 'y'"]),
    (PCD_HEAD + b"DATA binary_compressed\n" + bytes(5), ["no size header"]),
    (PCD_HEAD + b"DATA binary_compressed\n" + np.array([100, 48], "<u4").tobytes() + bytes(10), ["10 bytes", "100"]),
    (PCD_HEAD + b"DATA binary_compressed\n" + np.array([2, 48], "<u4").tobytes() + bytes([5, 0]),
     ["corrupt", "past the end"]),
    (PCD_HEAD + b"DATA binary_compressed\n" + np.array([1, 20], "<u4").tobytes() + bytes(1), ["20 bytes", "48"]),
    (PCD_HEAD + b"DATA lzma\n", ["'lzma'"]),
    (PCD_HEAD, ["DATA"]),
    (PCD_HEAD.replace(b"FIELDS x y z", b"FIELDS x y intensity") + b"DATA binary\n" + bytes(48),
     ["no 'z'", "x, y, intensity"]),
    (PCD_HEAD.replace(b"SIZE 4 4 4", b"SIZE 4 4 2") + b"DATA binary\n" + bytes(48), ["'z'", "SIZE 2"]),
    (PCD_HEAD.replace(b"SIZE 4 4 4", b"SIZE 4 4") + b"DATA binary\n" + bytes(48), ["SIZE has 2 entries"]),
    (PCD_HEAD.replace(b"WIDTH 4", b"WIDTH four") + b"DATA binary\n" + bytes(48), ["WIDTH", "four"]),
    (PCD_HEAD.replace(b"COUNT 1 1 1", b"COUNT 1 1 2") + b"DATA binary\n" + bytes(64), ["'z'", "COUNT 2"]),
    (PCD_HEAD.replace(b"FIELDS x y z", b"FIELDS x y z x").replace(b"SIZE 4 4 4", b"SIZE 4 4 4 4")
     .replace(b"TYPE F F F", b"TYPE F F F F").replace(b"COUNT 1 1 1", b"COUNT 1 1 1 1") + b"DATA binary\n" + bytes(64),
     ["'x' appears twice"]),
    (PCD_HEAD.replace(b"HEIGHT 1", b"COLOUR 1") + b"DATA binary\n" + bytes(48), ["COLOUR"]),
    (b"\x89PNG\r\n\x1a\n" + bytes(100), ["not a PCD file"]),
    (b"", ["DATA"]),
])
def test_pcd_errors(tmp_path, content, needles):
    path = write(tmp_path / "bad.pcd", content)
    assert_one_line_error(path, needles)


# --------------------------------------------------------------------------------------- PLY

def ply_bytes(fmt, xyz, extra, before=b"", after_vertex=b"", prefix=b"", suffix=b""):
    order = "<" if fmt == "binary_little_endian" else ">"
    props = [("x", "float"), ("y", "float"), ("z", "float")] + [(k, t) for k, (t, _) in extra.items()]
    header = b"ply\nformat " + fmt.encode() + b" 1.0\ncomment made by a test\n" + before
    header += f"element vertex {len(xyz)}\n".encode()
    header += b"".join(f"property {t} {k}\n".encode() for k, t in props) + after_vertex + b"end_header\n"
    if fmt == "ascii":
        rows = [" ".join([repr(float(v)) for v in p] + [str(e[1][i]) for e in extra.values()])
                for i, p in enumerate(xyz.astype(np.float32))]
        return header + prefix + ("\n".join(rows) + "\n").encode() + suffix
    codes = {"float": "f4", "uchar": "u1", "ushort": "u2", "int": "i4", "double": "f8"}
    rec = np.zeros(len(xyz), dtype=[(k, order + codes[t]) for k, t in props])
    rec["x"], rec["y"], rec["z"] = xyz.T
    for k, (_, v) in extra.items():
        rec[k] = v
    return header + prefix + rec.tobytes() + suffix


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_vertices_with_extra_properties_and_nans(tmp_path, fmt):
    xyz, _, keep = cloud(n=30, seed=5, nan_rows=(0, 7, 29))
    red = (np.arange(30) * 7 % 256).astype(np.uint8)
    quality = np.linspace(0, 1, 30)
    extra = {"red": ("uchar", red), "quality": ("double", quality)}
    path = write(tmp_path / "v.ply", ply_bytes(fmt, xyz, extra))
    loaded = read_cloud(path)
    assert loaded.format == f"ply {fmt}"
    np.testing.assert_array_equal(loaded.xyz, xyz[keep])
    np.testing.assert_array_equal(loaded.extra["red"], red[keep])
    assert loaded.extra["red"].dtype == np.uint8
    np.testing.assert_allclose(loaded.extra["quality"], quality[keep], rtol=1e-15 if fmt != "ascii" else 1e-6)


def test_ply_skips_elements_around_the_vertices(tmp_path):
    xyz = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], dtype=np.float64)
    before = b"element camera 1\nproperty float fx\nproperty float fy\n"
    faces = b"element face 1\nproperty list uchar int vertex_indices\n"
    binary = ply_bytes("binary_little_endian", xyz, {}, before, faces, prefix=bytes(8),
                       suffix=bytes([3]) + np.array([0, 1, 2], "<i4").tobytes())
    np.testing.assert_array_equal(read_cloud(write(tmp_path / "b.ply", binary)).xyz, xyz)
    ascii_ = ply_bytes("ascii", xyz, {}, before, faces, prefix=b"500 500\n", suffix=b"3 0 1 2\n")
    np.testing.assert_array_equal(read_cloud(write(tmp_path / "a.ply", ascii_)).xyz, xyz)


@pytest.mark.parametrize("ascii_", [True, False], ids=["ascii", "binary"])
def test_ply_written_by_open3d(tmp_path, ascii_):
    import open3d as o3d

    rng = np.random.default_rng(6)
    xyz = rng.uniform(-2, 2, (200, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pcd.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, 1.0], (200, 1)))
    path = str(tmp_path / "o3d.ply")
    assert o3d.io.write_point_cloud(path, pcd, write_ascii=ascii_)
    loaded = read_cloud(path)
    np.testing.assert_allclose(loaded.xyz, xyz, atol=1e-5 if ascii_ else 1e-12)  # open3d's ascii: 6 decimals
    np.testing.assert_array_equal(loaded.extra["nz"], np.ones(200))


@pytest.mark.parametrize("content, needles", [
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + bytes(47), ["truncated", "47 bytes", "48"]),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n4 5 6\n", ["truncated", "2 vertex lines", "3"]),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n4 x 6\n", ["'y'", "not a number"]),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n4 6\n", ["5 values"]),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
     ["no 'z'", "x, y"]),
    (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
     ["no vertex element"]),
    (b"ply\nformat binary_middle_endian 1.0\nend_header\n", ["binary_middle_endian"]),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", ["float128"]),
    (b"ply\nformat ascii 1.0\nelement vertex 1\n", ["end_header"]),
    (b"PK\x03\x04 zip file", ["not a PLY file"]),
])
def test_ply_errors(tmp_path, content, needles):
    path = write(tmp_path / "bad.ply", content)
    assert_one_line_error(path, needles)


# ---------------------------------------------------------------------------------- XYZ / TXT

@pytest.mark.parametrize("ext, sep", [(".xyz", " "), (".txt", "\t"), (".csv", ","), (".txt", ", ")])
def test_text_points_with_comments_and_nans(tmp_path, ext, sep):
    xyz, _, keep = cloud(n=12, seed=7, nan_rows=(2, 5, 11))
    intensity = np.arange(12) * 0.5
    lines = ["# a comment line", ""]
    for p, i in zip(xyz, intensity):
        lines.append(sep.join(repr(float(v)) for v in (*p, i)) + "  # trailing comment")
    path = write(tmp_path / f"p{ext}", "\n".join(lines).encode())
    loaded = read_cloud(path)
    np.testing.assert_array_equal(loaded.xyz, xyz[keep])
    np.testing.assert_array_equal(loaded.extra["col3"], intensity[keep])
    assert loaded.format == "text"


def test_text_points_with_a_header_line(tmp_path):
    path = write(tmp_path / "h.csv", b"x,y,z,intensity\n1,2,3,0.5\nnan,1,1,0.7\n4,5,6,0.9\n")
    loaded = read_cloud(path)
    np.testing.assert_array_equal(loaded.xyz, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(loaded.extra["intensity"], [0.5, 0.9])


@pytest.mark.parametrize("content, needles", [
    (b"1 2 3\n4 5 6\n7 8\n", ["line 3", "2 columns", "expected 3"]),
    (b"1 2 3\n4 5 six\n", ["line 2", "'six'"]),
    (b"1 2\n3 4\n", ["at least 3 columns"]),
    (b"a b c\n1 2 3\n", ["must start with x y z"]),
    (b"\x00\x01\x02garbage", ["binary data"]),
    (b"# only a comment\n\n", ["no points"]),
    (b"x y z\n", ["no points"]),
])
def test_text_errors(tmp_path, content, needles):
    path = write(tmp_path / "bad.xyz", content)
    assert_one_line_error(path, needles)


# ---------------------------------------------------------------------------------------- NPY

def test_npy_plain_and_with_columns(tmp_path):
    xyz, _, keep = cloud(n=20, seed=8)
    np.save(tmp_path / "a.npy", xyz.astype(np.float32))
    np.testing.assert_array_equal(read_cloud(tmp_path / "a.npy").xyz, xyz[keep])
    table = np.column_stack([xyz, np.arange(20)])
    np.save(tmp_path / "b.npy", table)
    loaded = read_cloud(tmp_path / "b.npy")
    np.testing.assert_array_equal(loaded.xyz, xyz[keep])
    np.testing.assert_array_equal(loaded.extra["col3"], np.arange(20)[keep])


def test_npy_organized_and_structured(tmp_path):
    grid = np.random.default_rng(9).uniform(-1, 1, (3, 5, 3))
    grid[1, 1] = np.nan
    np.save(tmp_path / "g.npy", grid)
    loaded = read_cloud(tmp_path / "g.npy")
    assert loaded.organized_shape == (3, 5) and loaded.xyz.shape == (14, 3)

    rec = np.zeros(4, dtype=[("x", "<f4"), ("y", ">f8"), ("z", "<f4"), ("ring", "<u2"), ("n", "<f4", (3,))])
    rec["x"] = [1, np.nan, 3, 4]
    rec["y"] = [5, 6, 7, 8]
    rec["ring"] = [1, 2, 3, 4]
    rec["n"] = np.arange(12).reshape(4, 3)
    np.save(tmp_path / "s.npy", rec)
    loaded = read_cloud(tmp_path / "s.npy")
    np.testing.assert_array_equal(loaded.xyz, [[1, 5, 0], [3, 7, 0], [4, 8, 0]])
    np.testing.assert_array_equal(loaded.extra["ring"], [1, 3, 4])
    np.testing.assert_array_equal(loaded.extra["n"], np.arange(12).reshape(4, 3)[[0, 2, 3]])


def test_write_npy_round_trip(tmp_path):
    xyz, extra, keep = cloud(n=25, seed=10)
    check_same(read_cloud(write_npy(tmp_path / "e.npy", xyz, extra)), xyz, extra, keep)
    check_same(read_cloud(write_npy(tmp_path / "p.npy", xyz)), xyz, {}, keep)
    path = write_npy(tmp_path / "noext", xyz)  # numpy would append .npy to a name; this does not
    assert os.path.exists(path) and not os.path.exists(path + ".npy")
    grid = xyz[:24].reshape(4, 6, 3)
    loaded = read_cloud(write_npy(tmp_path / "g.npy", grid, {"ring": extra["ring"][:24].reshape(4, 6)}))
    assert loaded.organized_shape == (4, 6)
    np.testing.assert_array_equal(loaded.extra["ring"], extra["ring"][:24][keep[:24]])


@pytest.mark.parametrize("array, needles", [
    (np.zeros((10, 2)), ["(10, 2)", "(N, 3+)"]),
    (np.zeros(9), ["(9,)"]),
    (np.array(["a", "b", "c"]).reshape(1, 3), ["not numeric"]),
    (np.zeros(3, dtype=[("x", "f4"), ("y", "f4")]), ["no 'z'"]),
    (np.array([[1, 2, 3]], dtype=object), ["not a readable .npy", "pickle"]),
])
def test_npy_errors(tmp_path, array, needles):
    path = str(tmp_path / "bad.npy")
    np.save(path, array, allow_pickle=True)
    assert_one_line_error(path, needles)


# ---------------------------------------------------------------------------------- any file

@pytest.mark.parametrize("name, needle", [
    ("cloud.las", "unknown point cloud extension '.las'"),
    ("cloud", "unknown point cloud extension none"),
    ("missing.pcd", "no such file"),
])
def test_unknown_extension_and_missing_file(tmp_path, name, needle):
    path = tmp_path / name
    if name != "missing.pcd":
        path.write_bytes(b"1 2 3\n")
    with pytest.raises(CloudFileError, match=needle):
        read_cloud(path)


def test_directory_is_refused(tmp_path):
    (tmp_path / "d.pcd").mkdir()
    with pytest.raises(CloudFileError, match="is a directory"):
        read_cloud(tmp_path / "d.pcd")


@pytest.mark.parametrize("ext", [".pcd", ".ply", ".xyz", ".txt", ".csv", ".npy"])
@pytest.mark.parametrize("kind", ["empty", "random", "truncated"])
def test_garbage_never_escapes_as_a_traceback(tmp_path, ext, kind):
    xyz, extra, _ = cloud(n=40)
    good = tmp_path / f"good{ext}"
    if ext == ".pcd":
        write_pcd(good, xyz, extra)
    elif ext == ".npy":
        write_npy(good, xyz, extra)
    elif ext == ".ply":
        good.write_bytes(ply_bytes("binary_little_endian", xyz, {}))
    else:
        good.write_text("\n".join(" ".join(str(v) for v in p) for p in xyz))
    content = {"empty": b"", "random": np.random.default_rng(11).bytes(3000),
               "truncated": good.read_bytes()[:len(good.read_bytes()) // 2 + 3]}[kind]
    path = write(tmp_path / f"bad{ext}", content)
    try:
        loaded = read_cloud(path)
    except CloudFileError as exc:
        assert path in str(exc) and "\n" not in str(exc)
        assert isinstance(exc, StairDetectorError)
    else:  # a text file cut at a line end is a valid (smaller) cloud
        assert kind == "truncated" and ext in (".xyz", ".txt", ".csv") and 0 < len(loaded) < 40


def test_write_errors(tmp_path):
    with pytest.raises(CloudFileError, match="cannot write"):
        write_pcd(tmp_path / "no" / "such" / "dir.pcd", np.zeros((2, 3)))
    with pytest.raises(CloudFileError, match=r"\(N, 3\)"):
        write_pcd(tmp_path / "a.pcd", np.zeros((2, 4)))
    with pytest.raises(CloudFileError, match="'ring'"):
        write_pcd(tmp_path / "a.pcd", np.zeros((2, 3)), {"ring": np.zeros(3)})
    with pytest.raises(CloudFileError, match="not allowed"):
        write_pcd(tmp_path / "a.pcd", np.zeros((2, 3)), {"two words": np.zeros(2)})
    with pytest.raises(CloudFileError, match="cannot write"):
        write_npy(tmp_path / "no" / "dir.npy", np.zeros((2, 3)))


def test_unpack_rgba():
    bits = np.array([0xFF102030, 0x00FFFFFF], dtype=np.uint32)
    np.testing.assert_array_equal(unpack_rgba(bits), [[0x10, 0x20, 0x30, 0xFF], [255, 255, 255, 0]])
    np.testing.assert_array_equal(unpack_rgba(bits.view(np.float32)), unpack_rgba(bits))


# ----------------------------------------------------------------------------------- real data

REAL = [
    ("stair-perception/0000_cloud.pcd", "pcd binary", 217088, (424, 512), {"rgba": np.uint32}),
    ("stair_perception/1347691665.301914845.pcd", "pcd ascii", 67134, (240, 320), {"rgb": np.float32}),
    ("plane_seg/tilted-steps.pcd", "pcd binary", 181648, None, {}),
    ("terrain-understanding/grid_stairs.npy", "npy", 13754, None, {}),
    ("terrain-understanding/curb_w_grass.npy", "npy", 18353, None, {}),
]


@pytest.mark.parametrize("name, fmt, points, organized, extra", REAL, ids=[r[0] for r in REAL])
def test_real_clouds_load(realdata, name, fmt, points, organized, extra):
    loaded = read_cloud(realdata / name)
    assert loaded.format == fmt
    assert loaded.xyz.shape == (points, 3) and loaded.xyz.dtype == np.float64
    assert np.isfinite(loaded.xyz).all()
    assert loaded.organized_shape == organized
    assert {k: v.dtype for k, v in loaded.extra.items()} == {k: np.dtype(v) for k, v in extra.items()}
    for values in loaded.extra.values():
        assert len(values) == points
    # The clouds are indoor or close-range scenes: metres, not millimetres.
    assert np.abs(loaded.xyz).max() < 50


def test_real_pcds_agree_with_open3d(realdata):
    import open3d as o3d

    for name in ("stair-perception/0000_cloud.pcd", "plane_seg/tilted-steps.pcd"):
        ours = read_cloud(realdata / name).xyz
        theirs = np.asarray(o3d.io.read_point_cloud(str(realdata / name)).points)
        np.testing.assert_array_equal(ours, theirs)

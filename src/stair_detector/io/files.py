"""Point cloud files -> numpy: PCD (ascii, binary, binary_compressed), PLY (ascii, binary), XYZ/TXT/CSV
and NPY; and PCD / NPY writers for the simulator.

Every reader returns a `LoadedCloud` whose xyz is (N, 3) float64 with the rows whose x, y or z is
not finite dropped, and whose `extra` arrays (intensity, rgb, ring...) are cut to the same rows.
Anything wrong with a file (missing, unknown extension, truncated, garbage) raises `CloudFileError`
naming the file and the problem.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

import numpy as np

from stair_detector.errors import StairDetectorError


class CloudFileError(StairDetectorError):
    """A point cloud file is missing, of an unknown kind, truncated or malformed."""


@dataclass
class LoadedCloud:
    xyz: np.ndarray  # (N, 3) float64, finite rows only
    extra: dict = field(default_factory=dict)  # name -> (N,) or (N, count) array, same rows as xyz
    organized_shape: Optional[tuple] = None  # (height, width) of the file's grid, before dropping
    path: str = ""
    format: str = ""  # e.g. "pcd binary_compressed", "ply binary_little_endian", "npy"

    def __len__(self) -> int:
        return len(self.xyz)


READERS = {}  # extension -> reader, filled below
_MAX_HEADER_LINES = 200


def read_cloud(path: Any) -> LoadedCloud:
    """Read a cloud by its extension: .pcd, .ply, .xyz, .txt, .csv, .npy."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    reader = READERS.get(ext)
    if reader is None:
        shown = f"'{ext}'" if ext else "none"
        raise CloudFileError(f"{path}: unknown point cloud extension {shown}; "
                             f"expected one of {', '.join(sorted(READERS))}")
    if os.path.isdir(path):
        raise CloudFileError(f"{path}: is a directory, not a point cloud file")
    if not os.path.exists(path):
        raise CloudFileError(f"{path}: no such file")
    try:
        return reader(path)
    except CloudFileError:
        raise
    except OSError as exc:
        raise CloudFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, TypeError, IndexError, KeyError, UnicodeDecodeError, EOFError) as exc:
        # The format parsers check what they expect; this is the net for what they did not foresee.
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CloudFileError(f"{path}: not a valid {ext[1:].upper()} file ({detail})") from None


def _finish_fields(path: str, columns: Mapping[str, np.ndarray], n: int, organized_shape, fmt: str) -> LoadedCloud:
    xyz = np.empty((n, 3), dtype=np.float64)
    for i, axis in enumerate("xyz"):
        xyz[:, i] = np.asarray(columns[axis]).reshape(n)
    extra = {k: np.asarray(v) for k, v in columns.items() if k not in ("x", "y", "z")}  # (n,) or (n, count)
    return _finish(path, xyz, extra, organized_shape, fmt)


def _finish(path: str, xyz: np.ndarray, extra: dict, organized_shape, fmt: str) -> LoadedCloud:
    """Drop the rows whose x, y or z is not finite, from xyz and every extra array alike."""
    finite = np.isfinite(xyz[:, 0])
    finite &= np.isfinite(xyz[:, 1])
    finite &= np.isfinite(xyz[:, 2])
    if not finite.all():
        keep = np.flatnonzero(finite)
        xyz = xyz.take(keep, axis=0)
        extra = {k: v.take(keep, axis=0) for k, v in extra.items()}
    else:
        extra = {k: np.ascontiguousarray(v) for k, v in extra.items()}
    return LoadedCloud(xyz=xyz, extra=extra, organized_shape=organized_shape, path=path, format=fmt)


def _require_xyz(path: str, names, what: str) -> None:
    for axis in "xyz":
        if axis not in names:
            raise CloudFileError(f"{path}: {what} has no '{axis}' (has: {', '.join(names) or 'nothing'})")


def _native(a: np.ndarray) -> np.ndarray:
    return a if a.dtype.isnative else a.astype(a.dtype.newbyteorder("="))


# ------------------------------------------------------------------------------------------ LZF

def lzf_decompress(src: bytes, expected_size: int) -> bytes:
    """Decompress an LZF stream (liblzf, as PCL's binary_compressed uses) of `expected_size` bytes.

    One Python step per literal run or back-reference (never per byte), with slice copies; a
    512x424 Kinect cloud takes a fraction of a second. Raises ValueError on a corrupt stream.
    """
    src = memoryview(src)
    n_in = len(src)
    out = bytearray()
    i = 0
    while i < n_in:
        ctrl = src[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            end = i + ctrl + 1
            if end > n_in:
                raise ValueError("LZF literal run past the end of the data")
            out += src[i:end]
            i = end
            if len(out) > expected_size:
                raise ValueError(f"LZF data decompresses to more than the {expected_size} bytes announced")
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n_in:
                raise ValueError("LZF back-reference cut short")
            length += src[i]
            i += 1
        if i >= n_in:
            raise ValueError("LZF back-reference cut short")
        start = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
        i += 1
        length += 2
        if start < 0:
            raise ValueError("LZF back-reference before the start of the data")
        distance = len(out) - start
        if distance >= length:
            out += out[start:start + length]
        else:  # overlapping copy repeats the last `distance` bytes
            pattern = out[start:]
            out += (pattern * (length // distance + 1))[:length]
        if len(out) > expected_size:
            raise ValueError(f"LZF data decompresses to more than the {expected_size} bytes announced")
    if len(out) != expected_size:
        raise ValueError(f"LZF data decompresses to {len(out)} bytes, {expected_size} announced")
    return bytes(out)


# ------------------------------------------------------------------------------------------ PCD

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _pcd_header(path: str, raw: bytes):
    header: dict = {}
    pos = 0
    for _ in range(_MAX_HEADER_LINES):
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise CloudFileError(f"{path}: PCD header ends without a DATA line")
        line = raw[pos:nl].decode("latin-1").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        key = key.upper()
        if key not in _PCD_KEYS:
            if not header:
                raise CloudFileError(f"{path}: not a PCD file (starts with {line[:40]!r})")
            raise CloudFileError(f"{path}: unknown PCD header line {line[:60]!r}")
        header[key] = rest.split()
        if key == "DATA":
            return header, pos
    raise CloudFileError(f"{path}: no DATA line in the first {_MAX_HEADER_LINES} PCD header lines")


def _pcd_int(path: str, header: dict, key: str, default=None) -> int:
    values = header.get(key)
    if values is None:
        if default is None:
            raise CloudFileError(f"{path}: PCD header has no {key} line")
        return default
    try:
        value = int(values[0])
    except (ValueError, IndexError):
        raise CloudFileError(f"{path}: PCD {key} {' '.join(values)!r} is not an integer") from None
    if value < 0:
        raise CloudFileError(f"{path}: PCD {key} {value} is negative")
    return value


def _read_pcd(path: str) -> LoadedCloud:
    with open(path, "rb") as fh:
        raw = fh.read()
    header, body_start = _pcd_header(path, raw)
    names = header.get("FIELDS")
    if not names:
        raise CloudFileError(f"{path}: PCD header has no FIELDS line")
    sizes, types = header.get("SIZE", []), header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * len(names))
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != len(names):
            raise CloudFileError(f"{path}: PCD {key} has {len(values)} entries for {len(names)} FIELDS")
    width = _pcd_int(path, header, "WIDTH")
    height = _pcd_int(path, header, "HEIGHT", default=1)
    points = _pcd_int(path, header, "POINTS", default=width * height)
    data_kind = (header["DATA"] or [""])[0].lower()
    if data_kind not in ("ascii", "binary", "binary_compressed"):
        raise CloudFileError(f"{path}: PCD DATA {data_kind!r} is not ascii, binary or binary_compressed")
    _require_xyz(path, names, "PCD FIELDS")

    formats = []
    for name, size, typ, count in zip(names, sizes, types, counts):
        code = _PCD_TYPES.get((typ.upper(), int(size) if size.isdigit() else -1))
        if code is None:
            raise CloudFileError(f"{path}: PCD field '{name}' has TYPE {typ} SIZE {size}, which is not supported")
        if not count.isdigit() or int(count) < 1:
            raise CloudFileError(f"{path}: PCD field '{name}' has COUNT {count!r}")
        formats.append((np.dtype("<" + code), int(count)))
    # Duplicate names are PCL's "_" padding; other duplicates would silently lose data.
    seen = set()
    for name in names:
        if name in seen and name != "_":
            raise CloudFileError(f"{path}: PCD field '{name}' appears twice")
        seen.add(name)
    for axis in "xyz":
        if formats[names.index(axis)][1] != 1:
            raise CloudFileError(f"{path}: PCD field '{axis}' has COUNT {formats[names.index(axis)][1]}; expected 1")

    organized = (height, width) if height > 1 and height * width == points else None
    body = raw[body_start:]
    columns: dict = {}
    if data_kind == "ascii":
        columns = _pcd_ascii(path, body, names, formats, points)
    elif data_kind == "binary":
        itemsize = sum(dt.itemsize * c for dt, c in formats)
        need = points * itemsize
        if len(body) < need:
            raise CloudFileError(f"{path}: truncated PCD binary data: {len(body)} bytes, POINTS {points} x "
                                 f"{itemsize} bytes needs {need}")
        offsets = np.cumsum([0] + [dt.itemsize * c for dt, c in formats])[:-1]
        keep = [i for i, name in enumerate(names) if name != "_"]
        dtype = np.dtype({"names": [names[i] for i in keep],
                          "formats": [formats[i][0] if formats[i][1] == 1 else formats[i] for i in keep],
                          "offsets": [int(offsets[i]) for i in keep], "itemsize": itemsize})
        arr = np.frombuffer(body, dtype=dtype, count=points)
        columns = {name: _native(arr[name]) for name in dtype.names}
    else:
        columns = _pcd_compressed(path, body, names, formats, points)
    return _finish_fields(path, columns, points, organized, f"pcd {data_kind}")


def _pcd_ascii(path: str, body: bytes, names, formats, points: int) -> dict:
    ncols = sum(c for _, c in formats)
    tokens = body.decode("latin-1").split()
    if len(tokens) < points * ncols:
        raise CloudFileError(f"{path}: truncated PCD ascii data: {len(tokens)} values, POINTS {points} x "
                             f"{ncols} columns needs {points * ncols}")
    tokens = tokens[:points * ncols]
    try:
        # One float64 parse of every token (3x faster than a string array): exact for every PCD
        # type except 8-byte integers, which are parsed again as integers below.
        table = np.array(tokens, dtype=np.float64).reshape(points, ncols)
    except ValueError:
        index, bad = next((k, t) for k, t in enumerate(tokens) if not _is_number(t))
        name = _column_name(names, formats, index % ncols)
        raise CloudFileError(f"{path}: PCD ascii point {index // ncols}, field '{name}': {bad[:30]!r} "
                             f"is not a number") from None
    columns = {}
    col = 0
    for name, (dt, count) in zip(names, formats):
        block = table[:, col:col + count]
        if name != "_":
            if dt.kind in "iu" and dt.itemsize == 8:
                text = [tokens[r * ncols + col + k] for r in range(points) for k in range(count)]
                values = np.array([_parse_int(t) for t in text], dtype=dt).reshape(points, count)
            elif dt.kind in "iu":
                with np.errstate(invalid="ignore"):
                    values = np.nan_to_num(block, nan=0.0).astype(dt)
            else:
                values = block.astype(dt)
            columns[name] = _native(values.reshape(points) if count == 1 else values)
        col += count
    return columns


def _parse_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:  # written as 1.0 or 1e3
        return int(float(text))


def _column_name(names, formats, column: int) -> str:
    for name, (_, count) in zip(names, formats):
        if column < count:
            return name
        column -= count
    return "?"


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _pcd_compressed(path: str, body: bytes, names, formats, points: int) -> dict:
    if len(body) < 8:
        raise CloudFileError(f"{path}: truncated PCD binary_compressed data: {len(body)} bytes, no size header")
    compressed, uncompressed = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
    if len(body) < 8 + compressed:
        raise CloudFileError(f"{path}: truncated PCD binary_compressed data: {len(body) - 8} bytes, "
                             f"{compressed} announced")
    itemsize = sum(dt.itemsize * c for dt, c in formats)
    if uncompressed < points * itemsize:
        raise CloudFileError(f"{path}: PCD binary_compressed holds {uncompressed} bytes, POINTS {points} x "
                             f"{itemsize} bytes needs {points * itemsize}")
    try:
        data = lzf_decompress(body[8:8 + compressed], uncompressed) if uncompressed else b""
    except ValueError as exc:
        raise CloudFileError(f"{path}: corrupt PCD binary_compressed data ({exc})") from None
    # Field-major: all points' values of the first field, then the second field's...
    columns = {}
    offset = 0
    for name, (dt, count) in zip(names, formats):
        nbytes = dt.itemsize * count * points
        if name != "_":
            values = np.frombuffer(data, dtype=dt, count=count * points, offset=offset)
            columns[name] = _native(values if count == 1 else values.reshape(points, count))
        offset += nbytes
    return columns


# ------------------------------------------------------------------------------------------ PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: str) -> LoadedCloud:
    with open(path, "rb") as fh:
        raw = fh.read()
    if not raw.startswith(b"ply"):
        raise CloudFileError(f"{path}: not a PLY file (does not start with 'ply')")
    end = re.search(rb"end_header[ \t]*\r?\n", raw)
    if end is None:
        raise CloudFileError(f"{path}: PLY header has no end_header line")
    lines = raw[:end.start()].decode("latin-1").splitlines()[1:]
    body = raw[end.end():]
    fmt = None
    elements = []  # [name, count, [(prop name, type code or None for a list)]]
    for line in lines:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format" and len(parts) >= 2:
            fmt = parts[1]
        elif parts[0] == "element" and len(parts) == 3 and parts[2].isdigit():
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property" and elements and len(parts) == 3 and parts[1] in _PLY_TYPES:
            elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
        elif parts[0] == "property" and elements and len(parts) == 5 and parts[1] == "list":
            elements[-1][2].append((parts[4], None))
        else:
            raise CloudFileError(f"{path}: PLY header line {line[:60]!r} is not understood")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudFileError(f"{path}: PLY format {fmt!r} is not ascii, binary_little_endian or binary_big_endian")
    index = next((i for i, e in enumerate(elements) if e[0] == "vertex"), None)
    if index is None:
        raise CloudFileError(f"{path}: PLY file has no vertex element")
    _, n, props = elements[index]
    names = [p[0] for p in props]
    _require_xyz(path, names, "PLY vertex element")
    if any(code is None for _, code in props):
        raise CloudFileError(f"{path}: PLY vertex element has a list property, which is not supported")
    if len(set(names)) != len(names):
        raise CloudFileError(f"{path}: PLY vertex element repeats a property name")

    if fmt == "ascii":
        text_lines = body.decode("latin-1").splitlines()
        skip = sum(e[1] for e in elements[:index])
        rows = text_lines[skip:skip + n]
        if len(rows) < n:
            raise CloudFileError(f"{path}: truncated PLY ascii data: {len(rows)} vertex lines, {n} announced")
        tokens = " ".join(rows).split()
        if len(tokens) != n * len(props):
            raise CloudFileError(f"{path}: PLY ascii vertex lines hold {len(tokens)} values, "
                                 f"{n} x {len(props)} properties expected")
        table = np.array(tokens).reshape(n, len(props)) if n else np.empty((0, len(props)), dtype=str)
        columns = {}
        for j, (name, code) in enumerate(props):
            try:
                values = table[:, j].astype(np.float64)
            except ValueError:
                raise CloudFileError(f"{path}: PLY ascii property '{name}' has a value that is not a number") \
                    from None
            columns[name] = values.astype(code)
        return _finish_fields(path, columns, n, None, "ply ascii")

    order = "<" if fmt == "binary_little_endian" else ">"
    skip_bytes = 0
    for name, count, eprops in elements[:index]:
        if any(code is None for _, code in eprops):
            raise CloudFileError(f"{path}: PLY element '{name}' before the vertices has a list property, "
                                 f"which is not supported in binary files")
        skip_bytes += count * sum(np.dtype(code).itemsize for _, code in eprops)
    dtype = np.dtype([(name, order + code) for name, code in props])
    need = skip_bytes + n * dtype.itemsize
    if len(body) < need:
        raise CloudFileError(f"{path}: truncated PLY binary data: {len(body)} bytes, {n} vertices need {need}")
    arr = np.frombuffer(body, dtype=dtype, count=n, offset=skip_bytes)
    columns = {name: _native(arr[name]) for name in names}
    return _finish_fields(path, columns, n, None, f"ply {fmt}")


# -------------------------------------------------------------------------------------- XYZ/TXT

def _read_text(path: str) -> LoadedCloud:
    with open(path, "rb") as fh:
        raw = fh.read()
    if b"\0" in raw[:4096]:
        raise CloudFileError(f"{path}: binary data in a text point file")
    text = raw.decode("utf-8", errors="replace")
    rows = []  # (line number, tokens)
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].replace(",", " ").replace(";", " ").strip()
        if line:
            rows.append((number, line.split()))
    header_names = None
    if rows and not all(_is_number(t) for t in rows[0][1]):
        header_names = rows[0][1]  # a "x y z intensity" or "x,y,z" column header
        rows = rows[1:]
    if not rows:
        raise CloudFileError(f"{path}: no points in the text file (only comments, a header or nothing)")
    ncols = len(header_names) if header_names else len(rows[0][1])
    if ncols < 3:
        raise CloudFileError(f"{path}: text points need at least 3 columns (x y z), found {ncols}")
    for number, tokens in rows:
        if len(tokens) != ncols:
            raise CloudFileError(f"{path}: line {number} has {len(tokens)} columns, expected {ncols}")
    try:
        table = np.array([t for _, t in rows], dtype=np.float64).reshape(len(rows), ncols)
    except ValueError:
        number, bad = next((num, t) for num, toks in rows for t in toks if not _is_number(t))
        raise CloudFileError(f"{path}: line {number}: {bad[:30]!r} is not a number") from None
    names = header_names or ["x", "y", "z"] + [f"col{j}" for j in range(3, ncols)]
    if header_names:
        lowered = [h.lower() for h in header_names]
        if lowered[:3] != ["x", "y", "z"]:
            raise CloudFileError(f"{path}: the column header must start with x y z, got {' '.join(header_names[:3])}")
        names = ["x", "y", "z"] + header_names[3:]
    extra = {name: table[:, j] for j, name in enumerate(names) if j >= 3}
    return _finish(path, table[:, :3].copy(), extra, None, "text")


# ------------------------------------------------------------------------------------------ NPY

def _read_npy(path: str) -> LoadedCloud:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, OSError) as exc:
        raise CloudFileError(f"{path}: not a readable .npy array ({str(exc).splitlines()[0] if str(exc) else exc})") \
            from None
    if not isinstance(arr, np.ndarray):
        raise CloudFileError(f"{path}: expected one array, found {type(arr).__name__}")
    if arr.dtype.names:
        _require_xyz(path, arr.dtype.names, "structured array")
        organized = tuple(arr.shape) if arr.ndim == 2 else None
        if arr.ndim not in (1, 2):
            raise CloudFileError(f"{path}: structured array of shape {arr.shape}; expected (N,) or (H, W)")
        n = arr.size
        columns = {}
        for name in arr.dtype.names:
            sub = arr.dtype.fields[name][0]
            if sub.base.kind not in "iufb":
                raise CloudFileError(f"{path}: field '{name}' has dtype {sub}, not numbers")
            columns[name] = _native(np.asarray(arr[name])).reshape((n,) + sub.shape)
        return _finish_fields(path, columns, n, organized, "npy structured")
    if arr.dtype.kind not in "iuf":
        raise CloudFileError(f"{path}: array dtype {arr.dtype} is not numeric")
    if arr.ndim not in (2, 3) or arr.shape[-1] < 3:
        raise CloudFileError(f"{path}: array of shape {arr.shape}; expected (N, 3+) or (H, W, 3+)")
    organized = tuple(arr.shape[:2]) if arr.ndim == 3 else None
    flat = arr.reshape(-1, arr.shape[-1])
    extra = {f"col{j}": _native(flat[:, j]) for j in range(3, flat.shape[1])}
    return _finish(path, np.asarray(flat[:, :3], dtype=np.float64), extra, organized, "npy")


READERS.update({".pcd": _read_pcd, ".ply": _read_ply, ".xyz": _read_text, ".txt": _read_text,
                ".csv": _read_text, ".npy": _read_npy})


# ---------------------------------------------------------------------------------------- colour

def unpack_rgba(packed: np.ndarray) -> np.ndarray:
    """PCL's packed rgb/rgba (float32 or uint32 bits, a<<24 | r<<16 | g<<8 | b) -> (N, 4) uint8 r,g,b,a."""
    packed = np.ascontiguousarray(packed)
    if packed.dtype.itemsize != 4:
        raise CloudFileError(f"packed colour must be 4-byte values, got {packed.dtype}")
    bits = packed.view(np.uint32).reshape(-1)
    return np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255, bits >> 24], axis=1).astype(np.uint8)


# --------------------------------------------------------------------------------------- writers

_PCD_CODES = {v: k for k, v in _PCD_TYPES.items()}


def _prepare(path: str, xyz: Any, extra: Optional[Mapping[str, Any]]):
    pts = np.asarray(xyz)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3 or pts.dtype.kind not in "iuf":
        raise CloudFileError(f"{path}: points must be numbers of shape (N, 3) or (H, W, 3), got "
                             f"{pts.shape} {pts.dtype}")
    lead = pts.shape[:-1]
    n = int(np.prod(lead))
    columns = [("x", pts[..., 0].reshape(n).astype(np.float32)), ("y", pts[..., 1].reshape(n).astype(np.float32)),
               ("z", pts[..., 2].reshape(n).astype(np.float32))]
    for name, values in (extra or {}).items():
        a = np.asarray(values)
        if name in ("x", "y", "z", "_") or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(name)):
            raise CloudFileError(f"{path}: extra field name {name!r} is not allowed")
        if a.shape[:len(lead)] != lead or a.ndim > len(lead) + 1:
            raise CloudFileError(f"{path}: extra field '{name}' has shape {a.shape}; expected {lead} or "
                                 f"{lead + ('count',)}")
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        elif a.dtype == np.float16:
            a = a.astype(np.float32)
        elif a.dtype.kind in "iu" and a.dtype.itemsize == 8:
            # numpy's default int is 64-bit, which PCL before 1.12 cannot read: narrow when it fits.
            narrow = np.dtype(np.int32 if a.dtype.kind == "i" else np.uint32)
            info = np.iinfo(narrow)
            if a.size == 0 or (a.min() >= info.min and a.max() <= info.max):
                a = a.astype(narrow)
        if a.dtype.kind not in "iuf":
            raise CloudFileError(f"{path}: extra field '{name}' has dtype {a.dtype}, not numbers")
        columns.append((str(name), a.reshape((n,) + a.shape[len(lead):]).astype(a.dtype.newbyteorder("<"))))
    height, width = (lead[0], lead[1]) if len(lead) == 2 else (1, n)
    return columns, n, height, width


def write_pcd(path: Any, xyz: Any, extra: Optional[Mapping[str, Any]] = None, binary: bool = True) -> str:
    """Write a PCD v0.7 file (binary or ascii): x y z float32 plus each extra array with its dtype.

    (H, W, 3) points give an organized file of HEIGHT H. Returns the path.
    """
    path = os.fspath(path)
    columns, n, height, width = _prepare(path, xyz, extra)
    fields, sizes, types, counts, formats = [], [], [], [], []
    for name, a in columns:
        typ, size = _PCD_CODES[a.dtype.str[1:]]
        count = a.shape[1] if a.ndim == 2 else 1
        fields.append(name)
        sizes.append(str(size))
        types.append(typ)
        counts.append(str(count))
        formats.append(a.dtype if count == 1 else (a.dtype, (count,)))
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
              f"FIELDS {' '.join(fields)}\nSIZE {' '.join(sizes)}\nTYPE {' '.join(types)}\n"
              f"COUNT {' '.join(counts)}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {n}\nDATA {'binary' if binary else 'ascii'}\n")
    try:
        with open(path, "wb") as fh:
            fh.write(header.encode("ascii"))
            if binary:
                rec = np.empty(n, dtype=np.dtype(list(zip(fields, formats))))
                for name, a in columns:
                    rec[name] = a
                fh.write(rec.tobytes())
            else:
                table, fmts = [], []
                for _, a in columns:
                    cols = a.reshape(n, a.shape[1] if a.ndim == 2 else 1)
                    fmt = "%.9g" if a.dtype == np.float32 else "%.17g" if a.dtype.kind == "f" else "%d"
                    for j in range(cols.shape[1]):
                        table.append(cols[:, j].astype(np.float64 if a.dtype.kind == "f" else np.int64))
                        fmts.append(fmt)
                buf = io.StringIO()
                if n:
                    rows = np.empty((n, len(table)), dtype=object)
                    for j, col in enumerate(table):
                        rows[:, j] = col
                    np.savetxt(buf, rows, fmt=fmts, delimiter=" ")
                fh.write(buf.getvalue().encode("ascii"))
    except OSError as exc:
        raise CloudFileError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


def finite_or_none(value: Any) -> Any:
    """JSON-safe: non-finite floats become null (strict parsers refuse NaN and Infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def write_json(path: Any, data: Any, indent: int = 2, allow_nan: bool = False) -> None:
    """Write JSON atomically (a .tmp beside it, then renamed), so a reader never sees half a file.

    OSError goes to the caller, which knows what the file is for.
    """
    path = str(path)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=indent, allow_nan=allow_nan)
        fh.write("\n")
    os.replace(tmp, path)


def write_npy(path: Any, xyz: Any, extra: Optional[Mapping[str, Any]] = None) -> str:
    """Write points as .npy: an (N, 3) float array, or with `extra` a structured array x, y, z, ....

    (H, W, 3) points keep their grid shape. Returns the path.
    """
    path = os.fspath(path)
    pts = np.asarray(xyz)
    if not extra:
        if pts.ndim not in (2, 3) or pts.shape[-1] != 3 or pts.dtype.kind not in "iuf":
            raise CloudFileError(f"{path}: points must be numbers of shape (N, 3) or (H, W, 3), got "
                                 f"{pts.shape} {pts.dtype}")
        arr = pts if pts.dtype.kind == "f" else pts.astype(np.float64)
    else:
        columns, n, height, width = _prepare(path, xyz, extra)
        columns[:3] = [(axis, pts[..., i].reshape(n).astype(pts.dtype if pts.dtype.kind == "f" else np.float64))
                       for i, axis in enumerate("xyz")]
        arr = np.empty(n, dtype=[(name, a.dtype, a.shape[1:]) for name, a in columns])
        for name, a in columns:
            arr[name] = a
        if pts.ndim == 3:
            arr = arr.reshape(height, width)
    try:
        with open(path, "wb") as fh:  # a file object, so numpy does not append ".npy" to the name
            np.save(fh, arr, allow_pickle=False)
    except OSError as exc:
        raise CloudFileError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


__all__ = ["CloudFileError", "LoadedCloud", "read_cloud", "write_pcd", "write_npy", "unpack_rgba",
           "lzf_decompress", "READERS"]

"""ROS 1 bags in and out with the pure-Python `rosbags` library: no ROS installation needed.

Reading: `BagReader(path)` lists the topics, `pick_cloud_topic` chooses the cloud topic by type and
`BagReader.messages` iterates one or more topics in a time window, every N-th message. A bag
that is cut off or damaged is read as far as it goes: the messages before the damage are yielded,
then `BagError` names the bag and what is wrong. An indexed bag is read through rosbags' reader; a
bag whose index is missing or broken (a recording that was killed, a copy that was cut short) is
scanned record by record, like `rosbag reindex` does.

Writing: `ResultBagWriter` writes the detector's outputs (floor and stair clouds, the JSON result)
as a bag that Debian's `rosbag info` and `rosbag play` read.
"""
from __future__ import annotations

import bz2
import os
import struct
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence

import numpy as np

from stair_detector.errors import StairDetectorError

POINTCLOUD2 = "sensor_msgs/PointCloud2"
LASERSCAN = "sensor_msgs/LaserScan"
STRING = "std_msgs/String"
TF_MSGTYPE = "tf2_msgs/msg/TFMessage"  # as the type store names it
TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"

# What the ROS node publishes (`pod`, `stube` relative to the root namespace, `~staircases` of
# the node `stair_detector`), so that a result bag plays back like the live node.
FLOOR_TOPIC = "/pod"
STAIRS_TOPIC = "/stube"
RESULT_TOPIC = "/stair_detector/staircases"

_MAGIC = b"#ROSBAG V2.0\n"
_OP_MSGDATA, _OP_BAGHEADER, _OP_IDXDATA, _OP_CHUNK, _OP_CHUNK_INFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7
# A record header larger than this is garbage (real ones are a few hundred bytes, a connection
# with a long message definition a few tens of kB).
_MAX_HEADER_BYTES = 1 << 24


class BagError(StairDetectorError):
    """A bag is missing, not a ROS 1 bag, damaged, or holds no usable topic.

    `summary` is set by the bag analysis when results of the frames before the damage were kept.
    """

    def __init__(self, message: str, summary=None):
        super().__init__(message)
        self.summary = summary


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # ROS 1 spelling, e.g. sensor_msgs/PointCloud2
    count: int

    def describe(self) -> str:
        return f"{self.name} ({self.msgtype}, {self.count} msgs)"


@dataclass
class BagMessage:
    topic: str
    msgtype: str  # ROS 1 spelling
    index: int  # 0-based position of the message on its topic in the whole bag
    time_ns: int  # bag (receipt) time
    raw: bytes = field(repr=False)  # ROS 1 serialized message
    msgdef: str = field(default="", repr=False)

    def deserialize(self):
        """The message as a rosbags dataclass (fields as in ROS: header, data, ...)."""
        return deserialize(self.raw, self.msgtype, self.msgdef)


def ros2_type(msgtype: str) -> str:
    from rosbags.typesys.msg import normalize_msgtype
    return normalize_msgtype(msgtype)


def ros1_type(msgtype: str) -> str:
    if "/msg/" in msgtype:
        from rosbags.typesys.msg import denormalize_msgtype
        return denormalize_msgtype(msgtype)
    return msgtype


@lru_cache(maxsize=1)
def typestore():
    """The ROS 1 (Noetic definitions) type store plus tf2_msgs/TFMessage, which rosbags' store
    lacks; message types are identical in Debian's ROS 1."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MSGTYPE not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MSGTYPE))
    return store


def ros_time(stamp_ns: int):
    """The rosbags builtin_interfaces/Time of a stamp in nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return typestore().types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def transform_stamped(stamp, parent: str, child: str, matrix: np.ndarray, seq: int = 0):
    """A rosbags geometry_msgs/TransformStamped parent <- child of a 4x4 transform, stamped with
    the builtin_interfaces/Time `stamp`."""
    from stair_detector.assembler import matrix_to_quat
    T = typestore().types
    m = np.asarray(matrix, dtype=float)
    q = [float(v) for v in matrix_to_quat(m[:3, :3])]
    transform = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
        rotation=T["geometry_msgs/msg/Quaternion"](*q))
    return T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=parent), child_frame_id=child,
        transform=transform)


def deserialize(raw: bytes, msgtype: str, msgdef: str = ""):
    """ROS 1 bytes -> rosbags message; types unknown to the store are registered from `msgdef`."""
    store = typestore()
    name = ros2_type(msgtype)
    if name not in store.types:
        if not msgdef:
            raise BagError(f"message type {msgtype} is unknown and the bag carries no definition for it")
        from rosbags.typesys import get_types_from_msg
        try:  # only the missing ones: the store's own (Header, ...) stay as they are
            store.register({k: v for k, v in get_types_from_msg(msgdef, name).items() if k not in store.types})
        except Exception as exc:  # noqa: BLE001 - a definition rosbags cannot parse
            raise BagError(f"message type {msgtype}: its definition in the bag cannot be used ({exc})") from None
    try:
        return store.deserialize_ros1(raw, name)
    except Exception as exc:  # rosbags raises struct/index/value errors on bad bytes
        raise BagError(f"{msgtype} message cannot be deserialized ({type(exc).__name__}: {exc})") from None


def serialize(msg, msgtype: str) -> bytes:
    return bytes(typestore().serialize_ros1(msg, ros2_type(msgtype)))


# --------------------------------------------------------------------------------------------
# Record scanner for bags without a usable index.

@dataclass
class _Conn:
    id: int
    topic: str
    msgtype: str
    msgdef: str


def _parse_header(buf: bytes, need_op: bool = True) -> dict:
    fields = {}
    pos, end = 0, len(buf)
    while pos < end:
        if pos + 4 > end:
            raise ValueError("header field size cut short")
        (size,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if pos + size > end:
            raise ValueError("header field longer than the header")
        name, sep, value = buf[pos:pos + size].partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        fields[name.decode("latin-1")] = value
        pos += size
    if need_op and ("op" not in fields or len(fields["op"]) != 1):
        raise ValueError("record without an op code")
    return fields


def _u32(fields: dict, name: str) -> int:
    return struct.unpack("<I", fields[name])[0]


def _time_ns(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    return sec * 1_000_000_000 + nsec


class _Damage(Exception):
    pass


class _Scan:
    """Walks the records of a bag file in file order and stops at the first damaged one.

    `run()` yields (connection, time_ns, data) for every message record; connections are
    collected in `conns`; when it stops early, `damage` says why and where.
    """

    def __init__(self, path: Path):
        self.path = path
        self.size = path.stat().st_size
        self.conns: dict[int, _Conn] = {}
        self.damage: Optional[str] = None

    def _records(self, buf: bytes, base: int, where: str, partial: bool) -> Iterator[tuple]:
        """Records inside a (decompressed) chunk; `partial`: the chunk was cut short."""
        pos, end = 0, len(buf)
        while pos < end:
            at = f"{where} +{pos}"
            if pos + 4 > end:
                raise _Damage(f"record header cut short at {at}")
            (hlen,) = struct.unpack_from("<I", buf, pos)
            if hlen > _MAX_HEADER_BYTES or pos + 4 + hlen + 4 > end:
                raise _Damage(f"{'record cut short' if partial else 'bad record length'} at {at}")
            try:
                fields = _parse_header(buf[pos + 4:pos + 4 + hlen])
            except ValueError as exc:
                raise _Damage(f"bad record header at {at} ({exc})") from None
            pos += 4 + hlen
            (dlen,) = struct.unpack_from("<I", buf, pos)
            pos += 4
            if pos + dlen > end:
                raise _Damage(f"{'record cut short' if partial else 'bad record length'} at {at}")
            yield fields, buf[pos:pos + dlen]
            pos += dlen

    def _handle(self, fields: dict, data: bytes, at: str) -> Optional[tuple]:
        op = fields["op"][0]
        try:
            if op == _OP_CONNECTION:
                cid = _u32(fields, "conn")
                if cid not in self.conns:
                    info = _parse_header(data, need_op=False)
                    topic = fields["topic"].decode()
                    msgtype = info.get("type", b"").decode()
                    self.conns[cid] = _Conn(cid, topic, msgtype, info.get("message_definition", b"").decode())
            elif op == _OP_MSGDATA:
                cid = _u32(fields, "conn")
                if cid not in self.conns:
                    raise _Damage(f"message of unknown connection {cid} at {at}")
                return self.conns[cid], _time_ns(fields["time"]), data
        except (KeyError, struct.error, ValueError, UnicodeDecodeError) as exc:
            raise _Damage(f"bad {('connection' if op == _OP_CONNECTION else 'message')} record at {at} ({exc})")
        return None

    def run(self) -> Iterator[tuple]:
        self.damage = None
        try:
            with open(self.path, "rb") as fh:
                if fh.read(len(_MAGIC)) != _MAGIC:
                    raise _Damage("not a ROS 1 bag (no '#ROSBAG V2.0' magic)")
                while True:
                    at_pos = fh.tell()
                    at = f"byte {at_pos}"
                    head = fh.read(4)
                    if not head:
                        return  # clean end of file
                    if len(head) < 4:
                        raise _Damage(f"file cut short at byte {at_pos} of {self.size}")
                    (hlen,) = struct.unpack("<I", head)
                    if hlen > _MAX_HEADER_BYTES:
                        raise _Damage(f"bad record length at {at}")
                    hbuf = fh.read(hlen)
                    if len(hbuf) < hlen:
                        raise _Damage(f"file cut short at byte {at_pos} of {self.size} (record header)")
                    try:
                        fields = _parse_header(hbuf)
                    except ValueError as exc:
                        raise _Damage(f"bad record header at {at} ({exc})") from None
                    dhead = fh.read(4)
                    if len(dhead) < 4:
                        raise _Damage(f"file cut short at byte {at_pos} of {self.size} (record data)")
                    (dlen,) = struct.unpack("<I", dhead)
                    op = fields["op"][0]
                    if op == _OP_CHUNK:
                        data = fh.read(dlen)
                        yield from self._chunk(fields, data, dlen, at_pos)
                    elif op in (_OP_CONNECTION, _OP_MSGDATA):
                        data = fh.read(dlen)
                        if len(data) < dlen:
                            raise _Damage(f"file cut short at byte {at_pos} of {self.size} (record data)")
                        item = self._handle(fields, data, at)
                        if item is not None:
                            yield item
                    else:  # bag header, index and chunk-info records: only the index is in them
                        if fh.seek(dlen, os.SEEK_CUR) > self.size:
                            raise _Damage(f"file cut short at byte {at_pos} of {self.size}")
        except _Damage as exc:
            self.damage = str(exc)
        except OSError as exc:
            self.damage = f"read error ({exc.strerror or exc})"

    def _chunk(self, fields: dict, data: bytes, dlen: int, at_pos: int) -> Iterator[tuple]:
        compression = fields.get("compression", b"none").decode(errors="replace")
        cut = len(data) < dlen
        try:
            if compression == "none":
                raw = data
            elif compression == "bz2":
                raw = bz2.BZ2Decompressor().decompress(data)
            elif compression == "lz4":
                import lz4.frame
                raw = lz4.frame.LZ4FrameDecompressor().decompress(data)
            else:
                raise _Damage(f"chunk at byte {at_pos} uses unknown compression {compression!r}")
        except _Damage:
            raise
        except Exception as exc:  # noqa: BLE001 - any decompressor failure means damaged data
            raise _Damage(f"chunk at byte {at_pos} does not decompress ({exc})") from None
        try:
            for rec_fields, rec_data in self._records(raw, at_pos, f"chunk at byte {at_pos}", cut):
                item = self._handle(rec_fields, rec_data, f"chunk at byte {at_pos}")
                if item is not None:
                    yield item
        except _Damage:
            if not cut:
                raise
        if cut:
            raise _Damage(f"file cut short: it ends at byte {self.size}, inside the chunk that starts at "
                          f"byte {at_pos} ({len(data)} of its {dlen} bytes present)")


# --------------------------------------------------------------------------------------------

class BagReader:
    """One ROS 1 bag opened for reading. Use as a context manager.

    `damage` is None for a sound bag; otherwise the bag is read by scanning and `messages()`
    raises `BagError` after the last good message.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.name = str(path)
        if not self.path.exists():
            raise BagError(f"{self.name}: no such file")
        if self.path.is_dir():
            raise BagError(f"{self.name}: is a directory, not a ROS 1 bag file (ROS 2 bags are not read)")
        try:
            with open(self.path, "rb") as fh:
                magic = fh.read(len(_MAGIC))
        except OSError as exc:
            raise BagError(f"{self.name}: cannot be read ({exc.strerror or exc})") from None
        if not magic:
            raise BagError(f"{self.name}: empty file, not a ROS 1 bag")
        if magic != _MAGIC:
            if magic.startswith(b"#ROSBAG V"):
                version = magic[len(b"#ROSBAG V"):].split(b"\n")[0].decode(errors="replace")
                raise BagError(f"{self.name}: bag format version {version} is not supported (only 2.0)")
            raise BagError(f"{self.name}: not a ROS 1 bag (no '#ROSBAG V2.0' magic)")
        self.damage: Optional[str] = None
        self._reader = None
        self._counts: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._msgdefs: dict[str, str] = {}
        self.start_ns = 0
        self.end_ns = 0
        from rosbags.rosbag1 import Reader
        reader = Reader(self.path)
        try:
            reader.open()
        except Exception as exc:  # noqa: BLE001 - no or bad index: fall back to scanning
            self.damage = _reader_problem(exc)
            self._open_by_scanning()
        else:
            self._reader = reader
            for name, info in reader.topics.items():
                self._counts[name] = int(info.msgcount)
                self._types[name] = ros1_type(info.msgtype or "")
                self._msgdefs[name] = info.msgdef.data if info.msgdef else ""
            if reader.message_count:
                self.start_ns, self.end_ns = reader.start_time, reader.end_time - 1  # rosbags: 1 ns past the last

    def _open_by_scanning(self) -> None:
        scan = _Scan(self.path)
        first = last = None
        counts: dict[str, int] = {}
        for conn, time_ns, _ in scan.run():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            first = time_ns if first is None else min(first, time_ns)
            last = time_ns if last is None else max(last, time_ns)
        for conn in scan.conns.values():
            self._counts.setdefault(conn.topic, counts.get(conn.topic, 0))
            self._types[conn.topic] = conn.msgtype
            self._msgdefs[conn.topic] = conn.msgdef
        if scan.damage:  # the scan says precisely where; the reader only that the index is gone
            self.damage = scan.damage
        if first is not None:
            self.start_ns, self.end_ns = first, last

    # ---------------------------------------------------------------- metadata
    @property
    def topics(self) -> list[TopicInfo]:
        return [TopicInfo(n, self._types[n], self._counts.get(n, 0)) for n in sorted(self._types)]

    def topic(self, name: str) -> TopicInfo:
        if name not in self._types:
            raise BagError(f"{self.name}: no topic {name}; topics: {_describe(self.topics)}")
        return TopicInfo(name, self._types[name], self._counts.get(name, 0))

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    def _window_ns(self, start_s, end_s) -> tuple[Optional[int], Optional[int]]:
        for label, value in (("start", start_s), ("end", end_s)):
            if value is not None and value < 0:
                raise BagError(f"{self.name}: --{label} {value} s is negative; give seconds from the bag's start")
        if start_s is not None and end_s is not None and end_s < start_s:
            raise BagError(f"{self.name}: end {end_s} s is before start {start_s} s")
        lo = None if start_s is None else self.start_ns + int(round(start_s * 1e9))
        hi = None if end_s is None else self.start_ns + int(round(end_s * 1e9))
        return lo, hi

    def count(self, topics: Sequence[str], start_s=None, end_s=None, every: int = 1) -> int:
        """How many messages `messages()` would yield (without the damaged tail)."""
        lo, hi = self._window_ns(start_s, end_s)
        if self._reader is not None and lo is None and hi is None:
            n = sum(self._counts.get(t, 0) for t in topics)
        elif self._reader is not None:
            conns = [c for c in self._reader.connections if c.topic in set(topics)]
            n = 0
            for conn in conns:
                n += sum(1 for e in self._reader.indexes.get(conn.id, ())
                         if (lo is None or e.time >= lo) and (hi is None or e.time <= hi))
        else:
            n = 0
            try:
                for _, time_ns, _ in self._raw(topics):
                    n += (lo is None or time_ns >= lo) and (hi is None or time_ns <= hi)
            except BagError:
                pass  # the damage is reported by messages()
        return -(-n // max(1, every))

    # ---------------------------------------------------------------- messages
    def _raw(self, topics: Sequence[str], lo: Optional[int] = None, hi: Optional[int] = None) -> Iterator[tuple]:
        """(topic, time_ns, raw) in bag order; raises BagError at damage. An indexed bag skips the
        messages outside [lo, hi] by its index (without reading them); a scanned one yields all."""
        wanted = set(topics)
        if self._reader is not None:
            conns = [c for c in self._reader.connections if c.topic in wanted]
            if not conns:
                return
            count = 0
            try:
                for conn, time_ns, raw in self._reader.messages(connections=conns, start=lo,
                                                                 stop=None if hi is None else hi + 1):
                    count += 1
                    yield conn.topic, time_ns, raw
            except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds on bad bytes
                text = (str(exc).strip() or type(exc).__name__).rstrip(".")
                raise BagError(f"{self.name}: damaged data after {count} messages of {', '.join(sorted(wanted))} "
                               f"({text})") from None
            return
        scan = _Scan(self.path)
        count = 0
        for conn, time_ns, raw in scan.run():
            if conn.topic in wanted:
                count += 1
                yield conn.topic, time_ns, raw
        raise BagError(f"{self.name}: {scan.damage or self.damage}; "
                       f"{count} messages of {', '.join(sorted(wanted))} read before it")

    def messages(self, topics, start_s: Optional[float] = None, end_s: Optional[float] = None,
                 every: int = 1) -> Iterator[BagMessage]:
        """Messages of `topics` (a name or names) with bag time in [start_s, end_s] seconds from
        the bag's first message, every `every`-th one of the window; BagError after the last good
        message of a damaged bag."""
        if isinstance(topics, str):
            topics = [topics]
        for name in topics:
            self.topic(name)
        if every < 1:
            raise BagError(f"every must be at least 1, got {every}")
        lo, hi = self._window_ns(start_s, end_s)
        index = {t: -1 for t in topics}
        if self._reader is not None and lo is not None:
            # messages before the window are skipped by the index: count them for the indices
            for conn in self._reader.connections:
                if conn.topic in index:
                    index[conn.topic] += sum(1 for e in self._reader.indexes.get(conn.id, ()) if e.time < lo)
        in_window = 0
        for topic, time_ns, raw in self._raw(topics, lo, hi):
            index[topic] += 1
            if (lo is not None and time_ns < lo) or (hi is not None and time_ns > hi):
                continue
            in_window += 1
            if (in_window - 1) % every:
                continue
            yield BagMessage(topic, self._types[topic], index[topic], time_ns, raw, self._msgdefs.get(topic, ""))

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001
                pass
            self._reader = None

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _reader_problem(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    lowered = text.lower()
    if "not indexed" in lowered:
        return "bag is not indexed (the recording was probably cut off; `rosbag reindex` repairs it)"
    if "index looks damaged" in lowered or "header could not be read" in lowered:
        return "bag index is missing or damaged (file cut short?)"
    return text.rstrip(".")


def _describe(topics: Iterable[TopicInfo]) -> str:
    items = [t.describe() for t in topics]
    return ", ".join(items) if items else "none"


def list_topics(path) -> list[TopicInfo]:
    with BagReader(path) as bag:
        return bag.topics


def pick_cloud_topic(bag: BagReader, topic: Optional[str] = None) -> TopicInfo:
    """The topic to analyse: `topic` if named (PointCloud2 or LaserScan), else the only
    PointCloud2 topic, else the only LaserScan topic (assembled by the tilting-laser assembler)."""
    if topic:
        info = bag.topic(topic if topic.startswith("/") or topic in bag._types else "/" + topic)
        if info.msgtype not in (POINTCLOUD2, LASERSCAN):
            raise BagError(f"{bag.name}: topic {info.name} is {info.msgtype}, not {POINTCLOUD2} or {LASERSCAN}")
        return info
    clouds = [t for t in bag.topics if t.msgtype == POINTCLOUD2]
    if len(clouds) == 1:
        return clouds[0]
    if len(clouds) > 1:
        raise BagError(f"{bag.name}: {len(clouds)} {POINTCLOUD2} topics, name one with --topic: {_describe(clouds)}")
    scans = [t for t in bag.topics if t.msgtype == LASERSCAN]
    if len(scans) == 1:
        return scans[0]
    if len(scans) > 1:
        raise BagError(f"{bag.name}: no {POINTCLOUD2} topic and {len(scans)} {LASERSCAN} topics, "
                       f"name one with --topic: {_describe(scans)}")
    raise BagError(f"{bag.name}: no {POINTCLOUD2} or {LASERSCAN} topic; topics: {_describe(bag.topics)}")


def iter_messages(path, topics, start_s=None, end_s=None, every: int = 1) -> Iterator[BagMessage]:
    """Open, iterate, close: see `BagReader.messages`."""
    with BagReader(path) as bag:
        yield from bag.messages(topics, start_s=start_s, end_s=end_s, every=every)


# --------------------------------------------------------------------------------------------

class BagWriter:
    """A new ROS 1 bag (rosbags' writer) with connections added on first use.

    Written to `<path>.partial` and renamed on `close()`, so a crash never leaves a half bag at
    `path`; an existing `path` is replaced.
    """

    def __init__(self, path, chunk_bytes: Optional[int] = None):
        from rosbags.rosbag1 import Writer
        self.path = Path(path)
        self._tmp = self.path.with_name(self.path.name + ".partial")
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            if self._tmp.exists():
                self._tmp.unlink()
            self._writer = Writer(self._tmp)
            if chunk_bytes:  # rosbags' default is 1 MiB per chunk
                self._writer.chunk_threshold = int(chunk_bytes)
            self._writer.open()
        except OSError as exc:
            raise BagError(f"{self.path}: cannot be written ({exc.strerror or exc})") from None
        self._conns: dict[str, object] = {}
        self.count = 0

    def write(self, topic: str, msgtype: str, time_ns: int, raw: bytes, latching: bool = False) -> None:
        """`latching` marks the topic's connection latched (/tf_static), on its first message."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, ros2_type(msgtype), typestore=typestore(),
                                               callerid="/stair_detector", latching=1 if latching else None)
            self._conns[topic] = conn
        self._writer.write(conn, int(time_ns), raw)
        self.count += 1

    def write_msg(self, topic: str, msgtype: str, time_ns: int, msg, latching: bool = False) -> None:
        self.write(topic, msgtype, time_ns, serialize(msg, msgtype), latching)

    def close(self) -> None:
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            writer.close()
            os.replace(self._tmp, self.path)
        except OSError as exc:
            raise BagError(f"{self.path}: cannot be written ({exc.strerror or exc})") from None

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()  # also on an exception: the frames written so far stay readable


def string_msg(text: str):
    return typestore().types["std_msgs/msg/String"](data=text)


class ResultBagWriter:
    """The detector's outputs per frame: floor cloud (`/pod`), stair cloud (`/stube`), JSON result
    (`/stair_detector/staircases`, std_msgs/String), stamped like the input cloud."""

    def __init__(self, path, floor_topic: str = FLOOR_TOPIC, stairs_topic: str = STAIRS_TOPIC,
                 result_topic: str = RESULT_TOPIC):
        self._bag = BagWriter(path)
        self.path = self._bag.path
        self.topics = (floor_topic, stairs_topic, result_topic)

    def write(self, time_ns: int, frame_id: str, stamp_ns: int, floor_xyz, stairs_xyz, result_json: str,
              stairs_step=None) -> None:
        """`floor_xyz`/`stairs_xyz`: (N, 3) arrays or None (no cloud written for this frame);
        `stairs_step`: the 1-based step of each stair point, written as an int32 `step` field like
        the node's `stube`."""
        from stair_detector.io.pointcloud2 import to_rosbags
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        floor_topic, stairs_topic, result_topic = self.topics
        if stairs_xyz is not None:
            n = len(stairs_xyz)
            step = np.zeros(n, np.int32) if stairs_step is None or len(stairs_step) != n else stairs_step
            stairs_extra = {"step": np.asarray(step, dtype=np.int32)}
        for topic, xyz, extra in ((floor_topic, floor_xyz, None),
                                  (stairs_topic, stairs_xyz, stairs_extra if stairs_xyz is not None else None)):
            if xyz is not None:
                msg = to_rosbags(np.asarray(xyz, dtype=float).reshape(-1, 3), extra, frame_id, sec, nsec)
                self._bag.write_msg(topic, POINTCLOUD2, time_ns, msg)
        self._bag.write_msg(result_topic, STRING, time_ns, string_msg(result_json))

    def close(self) -> None:
        self._bag.close()

    def __enter__(self) -> "ResultBagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

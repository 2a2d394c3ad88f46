"""Offline tilting-laser assembly: a bag's LaserScan topic + its /tf and /tf_static -> 3D sweeps.

`iter_assembled_clouds(bag, "/scan")` reads every tf message of the bag first (they are small),
builds one `PoseInterpolator` per tf edge, then walks the scans in bag order: each batch of scans
gets its laser -> fixed frame transform at the scans' stamps (composed along the tf tree, through
the frames' common ancestor), and `SweepAssembler` cuts the stream into sweeps. The fixed frame
defaults to the root of the scan frame's tf tree. Scans without a transform at their stamp (tf
starts later, or a gap) and scans whose ranges do not fit their angles are skipped with a logged
warning; the counts are in each cloud's `skipped` dict.

Readers: a path (opened with `stair_detector.io.bags.BagReader`, which also reads unindexed and
damaged bags), a BagReader, or an open rosbags reader (AnyReader or rosbag1.Reader).
"""
from __future__ import annotations

import logging
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Tuple

import numpy as np

from stair_detector.assembler import (AssemblerError, PoseInterpolator, SweepAssembler, invert_transform,
                                      make_transform)
from stair_detector.errors import StairDetectorError
from stair_detector.io.bags import TF_MSGTYPE, TF_STATIC_TOPIC, TF_TOPIC

_LOG = logging.getLogger(__name__)

LASERSCAN_TYPES = ("sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan")
TF_TYPES = (TF_MSGTYPE, "tf2_msgs/TFMessage", "tf/msg/tfMessage", "tf/tfMessage")
TF_TOPICS = (TF_TOPIC, TF_STATIC_TOPIC)
BATCH_SCANS = 256  # scans projected together: large enough for numpy, small enough for memory


class ScanSourceError(StairDetectorError):
    """A bag's scans cannot be assembled: topic missing or not LaserScan, no tf path to the fixed frame."""


@dataclass
class AssembledCloud:
    """One assembled sweep of a tilting laser, in `frame_id` (the fixed frame)."""
    stamp_s: float  # stamp of the sweep's last scan
    points: np.ndarray  # (N, 3) float64
    frame_id: str
    scans: int
    start_s: float  # stamp of the first scan
    reason: str  # why the sweep ended: "reversal", "max_scans", "flush" (end of the bag)
    time_ns: int = 0  # bag (receipt) time of the last scan
    scan_index: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0, np.int32))
    skipped: dict = field(default_factory=dict)  # scans skipped so far: {"no_transform": n, "rejected": n}

    def __iter__(self):
        """`stamp_s, points, frame_id = cloud`."""
        return iter((self.stamp_s, self.points, self.frame_id))


def _strip(frame: str) -> str:
    return str(frame).lstrip("/")


def _stamp_s(stamp) -> float:
    return float(stamp.sec) + float(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))) * 1e-9


class TfTree:
    """Every tf edge of a recording, each as a PoseInterpolator (parent <- child transforms)."""

    def __init__(self):
        self._samples: Dict[Tuple[str, str], list] = {}
        self._static: Dict[Tuple[str, str], bool] = {}
        self.parent: Dict[str, str] = {}
        self._edges: Dict[Tuple[str, str], PoseInterpolator] = {}

    def add(self, parent: str, child: str, stamp_s: float, transform: np.ndarray, static: bool) -> None:
        parent, child = _strip(parent), _strip(child)
        key = (parent, child)
        # tf allows one parent per frame; a re-parented frame keeps its newest parent, as tf2 does
        if self.parent.get(child) not in (None, parent):
            _LOG.warning("tf frame %r changed parent from %r to %r; using %r", child, self.parent[child], parent,
                         parent)
            self._samples.pop((self.parent[child], child), None)
        self.parent[child] = parent
        self._samples.setdefault(key, []).append((stamp_s, transform))
        self._static[key] = self._static.get(key, False) or static
        self._edges.pop(key, None)

    def add_message(self, msg, static: bool) -> None:
        for ts in msg.transforms:
            tr, rot = ts.transform.translation, ts.transform.rotation
            tf = make_transform((tr.x, tr.y, tr.z), (rot.x, rot.y, rot.z, rot.w))
            self.add(ts.header.frame_id, ts.child_frame_id, _stamp_s(ts.header.stamp), tf, static)

    def edge(self, parent: str, child: str) -> PoseInterpolator:
        key = (parent, child)
        if key not in self._edges:
            samples = self._samples[key]
            self._edges[key] = PoseInterpolator([s for s, _ in samples], np.stack([t for _, t in samples]),
                                                static=self._static[key])
        return self._edges[key]

    def frames(self) -> List[str]:
        return sorted(set(self.parent) | set(self.parent.values()))

    def ancestors(self, frame: str) -> List[str]:
        """frame, its parent, ..., the root."""
        chain, seen = [frame], {frame}
        while chain[-1] in self.parent:
            nxt = self.parent[chain[-1]]
            if nxt in seen:
                raise ScanSourceError(f"tf has a loop through frame '{nxt}'")
            chain.append(nxt)
            seen.add(nxt)
        return chain

    def root(self, frame: str) -> str:
        return self.ancestors(_strip(frame))[-1]

    def _up(self, chain: List[str], stamps: np.ndarray) -> tuple:
        """top <- chain[0] for a chain of ancestors chain[0] .. top, at every stamp."""
        out = np.broadcast_to(np.eye(4), (len(stamps), 4, 4)).copy()
        valid = np.ones(len(stamps), bool)
        for child, parent in zip(chain[:-1], chain[1:]):
            tfs, ok = self.edge(parent, child).at_many(stamps)
            out = tfs @ out
            valid &= ok
        return out, valid

    def lookup_many(self, target: str, source: str, stamps_s) -> tuple:
        """(target <- source transforms (M, 4, 4), valid (M,)) at the stamps, like tf2's lookup."""
        target, source = _strip(target), _strip(source)
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        up_src, up_tgt = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_src if f in up_tgt), None)
        if common is None:
            known = ", ".join(self.frames()) or "none"
            raise ScanSourceError(f"no tf path from '{source}' to '{target}' (frames in the bag's tf: {known})")
        src_t, src_ok = self._up(up_src[:up_src.index(common) + 1], stamps)
        tgt_t, tgt_ok = self._up(up_tgt[:up_tgt.index(common) + 1], stamps)
        return invert_transform(tgt_t) @ src_t, src_ok & tgt_ok


def _rosbags_deserializer(reader) -> Callable:
    if hasattr(reader, "deserialize"):  # AnyReader
        return reader.deserialize
    # A bare rosbag1.Reader: build the types from the bag's own definitions, as AnyReader does.
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    for conn in reader.connections:
        msgdef = getattr(conn, "msgdef", None)
        data = getattr(msgdef, "data", msgdef)
        if isinstance(data, str) and data:
            types.update(get_types_from_msg(data, conn.msgtype))
    store.register(types)
    return store.deserialize_ros1


class _Source:
    """The little this module needs of a bag: topic types, the tf messages, a topic's messages."""

    def __init__(self, reader):
        self.reader = reader
        # stair_detector.io.bags.BagReader: reads damaged and unindexed bags too
        self.is_bagreader = hasattr(reader, "topic") and hasattr(reader, "start_ns")
        if not self.is_bagreader:
            self._deserialize = _rosbags_deserializer(reader)

    def topics(self) -> Dict[str, str]:
        if self.is_bagreader:
            return {t.name: t.msgtype for t in self.reader.topics}
        return {c.topic: c.msgtype for c in self.reader.connections}

    def messages(self, topics, start_s=None, end_s=None) -> Iterator[tuple]:
        """(topic, bag time ns, message) in bag order; start_s/end_s from the bag's first message."""
        if self.is_bagreader:
            for m in self.reader.messages(list(topics), start_s=start_s, end_s=end_s):
                yield m.topic, m.time_ns, m.deserialize()
            return
        conns = [c for c in self.reader.connections if c.topic in set(topics)]
        if not conns:
            return
        t0 = int(getattr(self.reader, "start_time", 0) or 0)
        lo = None if start_s is None else t0 + int(round(start_s * 1e9))
        hi = None if end_s is None else t0 + int(round(end_s * 1e9)) + 1  # stop is exclusive
        for conn, time_ns, raw in self.reader.messages(connections=conns, start=lo, stop=hi):
            yield conn.topic, time_ns, self._deserialize(raw, conn.msgtype)


def read_tf(source) -> TfTree:
    """Every /tf and /tf_static transform of a bag: a _Source, a BagReader or an open rosbags reader."""
    if not isinstance(source, _Source):
        source = _Source(source)
    tree = TfTree()
    types = source.topics()
    topics = [t for t in TF_TOPICS if types.get(t) in TF_TYPES]
    for topic, _, msg in source.messages(topics):
        tree.add_message(msg, static=topic == TF_STATIC_TOPIC)
    return tree


def _open(bag_path_or_reader, stack: ExitStack) -> _Source:
    if isinstance(bag_path_or_reader, (str, Path)):
        from stair_detector.io.bags import BagReader

        return _Source(stack.enter_context(BagReader(bag_path_or_reader)))
    return _Source(bag_path_or_reader)


def iter_assembled_clouds(bag_path_or_reader, scan_topic: str, fixed_frame: Optional[str] = None,
                          max_scans: Optional[int] = None, *, start_s: Optional[float] = None,
                          end_s: Optional[float] = None, cut_on_reversal: bool = True,
                          include_partial: bool = True) -> Iterator[AssembledCloud]:
    """Assembled sweeps of the bag's LaserScan topic, in the fixed frame, in bag order.

    bag_path_or_reader: a path, a `stair_detector.io.bags.BagReader`, or an open rosbags reader.
    fixed_frame: default the root of the scan frame's tf tree. max_scans: a sweep is cut at this
    many scans even without a tilt reversal (default: only reversals cut). start_s/end_s: only
    scans with bag time in that window, seconds from the bag's first message (tf is read whole,
    so the first scans of the window have their transforms). The sweep in progress at the end is
    yielded too (reason "flush") unless include_partial=False.
    """
    with ExitStack() as stack:
        source = _open(bag_path_or_reader, stack)
        types = source.topics()
        if scan_topic not in types:
            raise ScanSourceError(f"bag has no topic '{scan_topic}' (topics: {', '.join(sorted(types)) or 'none'})")
        if types[scan_topic] not in LASERSCAN_TYPES:
            raise ScanSourceError(f"topic '{scan_topic}' is {types[scan_topic]}, not sensor_msgs/LaserScan")
        tree = read_tf(source)
        assembler = SweepAssembler(max_scans=int(max_scans) if max_scans else 10**9, buffer_s=0.0,
                                   cut_on_reversal=cut_on_reversal, max_buffer_scans=1)
        fixed = _strip(fixed_frame) if fixed_frame else None
        skipped = {"no_transform": 0, "rejected": 0}
        bag_time: Dict[float, int] = {}  # scan stamp -> bag time, for the clouds' time_ns
        batch: list = []

        def cloud(sweep) -> AssembledCloud:
            time_ns = bag_time.get(sweep.stamp_s, int(round(sweep.stamp_s * 1e9)))
            for stamp in [k for k in bag_time if k <= sweep.stamp_s]:
                del bag_time[stamp]
            return AssembledCloud(stamp_s=sweep.stamp_s, points=sweep.points, frame_id=fixed, scans=sweep.scans,
                                  start_s=sweep.start_s, reason=sweep.reason, time_ns=time_ns,
                                  scan_index=sweep.scan_index, skipped=dict(skipped))

        def assemble_run(run) -> list:
            nonlocal fixed
            frame, _, angle_min, angle_inc, range_min, range_max, angle_max = run[0][0]
            if fixed is None:
                if frame not in tree.frames():
                    raise ScanSourceError(f"scan frame '{frame}' of {scan_topic} is not in the bag's tf "
                                          f"(frames: {', '.join(tree.frames()) or 'none'})")
                fixed = tree.root(frame)
            stamps = np.array([m[1] for m in run])
            ranges = np.stack([m[2] for m in run])
            if frame == fixed:
                tfs, ok = np.broadcast_to(np.eye(4), (len(run), 4, 4)).copy(), np.ones(len(run), bool)
            else:
                tfs, ok = tree.lookup_many(fixed, frame, stamps)
            missing = int((~ok).sum())
            if missing:
                if skipped["no_transform"] == 0:
                    _LOG.warning("%s: scan at %.3f s has no transform '%s' -> '%s' at its stamp; such scans are "
                                 "skipped", scan_topic, float(stamps[~ok][0]), frame, fixed)
                skipped["no_transform"] += missing
            if not ok.any():
                return []
            try:
                res = assembler.add_scans(stamps[ok], ranges[ok], angle_min, angle_inc, range_min, range_max,
                                          tfs[ok], angle_max=angle_max)
            except AssemblerError as exc:
                if skipped["rejected"] == 0:
                    _LOG.warning("%s: %s", scan_topic, exc)
                skipped["rejected"] += int(ok.sum())
                return []
            if res.reset:
                _LOG.warning("%s: %s", scan_topic, res.warning)
            return res.sweeps

        def run_batch() -> list:
            out, start = [], 0
            # scans of one geometry go to add_scans together; a laser rarely changes it
            for i in range(1, len(batch) + 1):
                if i == len(batch) or batch[i][0] != batch[start][0]:
                    out.extend(assemble_run(batch[start:i]))
                    start = i
            batch.clear()
            return out

        for _, time_ns, msg in source.messages([scan_topic], start_s=start_s, end_s=end_s):
            ranges = np.asarray(msg.ranges, dtype=np.float32)
            key = (_strip(msg.header.frame_id), len(ranges), float(msg.angle_min), float(msg.angle_increment),
                   float(msg.range_min), float(msg.range_max), float(msg.angle_max))
            stamp = _stamp_s(msg.header.stamp)
            bag_time[stamp] = int(time_ns)
            batch.append((key, stamp, ranges))
            if len(batch) >= BATCH_SCANS:
                for sweep in run_batch():
                    yield cloud(sweep)
        for sweep in run_batch():
            yield cloud(sweep)
        last = assembler.flush()
        if last is not None and include_partial:
            yield cloud(last)
        if skipped["no_transform"] or skipped["rejected"]:
            _LOG.warning("%s: skipped %d scan(s) without a transform and %d rejected scan(s)", scan_topic,
                         skipped["no_transform"], skipped["rejected"])

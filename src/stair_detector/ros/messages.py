"""DetectionResult -> ROS messages: pure functions of (result, header), testable without a master.

Every message carries the header it is given (the input cloud's stamp and frame_id); all
coordinates stay in that frame. Markers use one namespace per kind of shape ("outline",
"nosings", "railings", "label") and the staircase's index as id, so a marker is replaced in place
from one cloud to the next.
"""
from __future__ import annotations

import json
import math
from typing import Iterable, List, Optional, Set, Tuple

import numpy as np
from geometry_msgs.msg import Point, PoseStamped, Quaternion
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA, Header, String
from visualization_msgs.msg import Marker, MarkerArray

from stair_detector.assembler import matrix_to_quat
from stair_detector.geometry import unit_or_none
from stair_detector.io.files import finite_or_none
from stair_detector.io.pointcloud2 import to_rospy
from stair_detector.result import DetectionResult, Staircase

__all__ = ["stamp_s", "result_dict", "result_json", "staircases_msg", "floor_cloud", "stair_cloud",
           "travel_direction", "pose_axes", "first_step_pose", "markers",
           "delete_all_markers", "marker_update", "MarkerKeys"]

MarkerKeys = Set[Tuple[str, int]]

LINE_WIDTH_M = 0.02
TEXT_HEIGHT_M = 0.10
LABEL_ABOVE_M = 0.5  # the label floats this far above the middle of the flight


def stamp_s(header: Header) -> float:
    """The header's stamp in float seconds."""
    return float(header.stamp.secs) + float(header.stamp.nsecs) * 1e-9


def result_dict(result: DetectionResult, header: Header, source: Optional[str]) -> dict:
    """The detection contract (`DetectionResult.to_dict`) with the cloud's frame_id and stamp."""
    return finite_or_none(result.to_dict(source=source, frame_id=header.frame_id, stamp=stamp_s(header)))


def result_json(result: DetectionResult, header: Header, source: Optional[str]) -> str:
    return json.dumps(result_dict(result, header, source), allow_nan=False)


def staircases_msg(result: DetectionResult, header: Header, source: Optional[str]) -> String:
    """std_msgs/String holding the JSON result (same schema as `stair-detector detect`)."""
    return String(data=result_json(result, header, source))


def floor_cloud(result: DetectionResult, header: Header) -> PointCloud2:
    """The floor points (x, y, z); an empty cloud when no floor was found."""
    pts = np.empty((0, 3)) if result.floor is None else np.asarray(result.floor.points, dtype=float).reshape(-1, 3)
    return to_rospy(pts, None, header)


def stair_cloud(result: DetectionResult, header: Header) -> PointCloud2:
    """The stair points of every staircase, with an int32 `step` field (1-based step index)."""
    pts, steps = [np.empty((0, 3))], [np.empty(0, np.int32)]
    for stair in result.staircases:
        p = np.asarray(stair.points, dtype=float).reshape(-1, 3)
        s = np.asarray(stair.step_index).reshape(-1)
        if len(s) != len(p):  # a malformed result must not break the cloud: unknown steps are 0
            s = np.zeros(len(p), np.int32)
        pts.append(p)
        steps.append(s.astype(np.int32, copy=False))
    return to_rospy(np.concatenate(pts), {"step": np.concatenate(steps).astype(np.int32)}, header)


def _nosing_centre(stair: Staircase) -> np.ndarray:
    return (np.asarray(stair.first_nosing_left, float) + np.asarray(stair.first_nosing_right, float)) / 2.0


def travel_direction(stair: Staircase) -> Optional[np.ndarray]:
    """Unit vector the robot would travel to take the flight: away from the sensor, up or down.

    climb_direction points up the flight; a flight going down from the robot is taken the other
    way. Without a usable climb_direction, the horizontal-ish direction from the sensor (the frame's
    origin) to the first nosing is used.
    """
    climb = unit_or_none(stair.climb_direction)
    if climb is not None:
        return climb if stair.direction != "down" else -climb
    return unit_or_none(_nosing_centre(stair))


def pose_axes(x_hint, up) -> np.ndarray:
    """Rotation matrix whose columns are x (x_hint made perpendicular to up), y = z cross x, z = up."""
    z = unit_or_none(up)
    if z is None:
        z = np.array([0.0, 0.0, 1.0])
    x = unit_or_none(x_hint)
    if x is not None:
        x = unit_or_none(x - np.dot(x, z) * z)
    if x is None:  # x_hint missing or parallel to up: any horizontal axis will do
        x = unit_or_none(np.cross([0.0, 1.0, 0.0], z)) if abs(z[1]) < 0.9 else unit_or_none(np.cross(z, [1.0, 0.0, 0.0]))
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def first_step_pose(result: DetectionResult, header: Header) -> Optional[PoseStamped]:
    """Centre of the first nosing of the most confident staircase; x = travel direction, z = up.

    None when no staircase was seen.
    """
    if not result.staircases:
        return None
    stair = result.staircases[0]
    centre = _nosing_centre(stair)
    if not np.all(np.isfinite(centre)):
        return None
    qx, qy, qz, qw = (float(c) for c in matrix_to_quat(pose_axes(travel_direction(stair), result.up)))
    msg = PoseStamped(header=header)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in centre)
    msg.pose.orientation = Quaternion(x=qx, y=qy, z=qz, w=qw)
    return msg


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _marker(header: Header, ns: str, mid: int, mtype: int, color: Tuple[float, float, float, float]) -> Marker:
    m = Marker(header=header, ns=ns, id=int(mid), type=mtype, action=Marker.ADD)
    m.pose.orientation.w = 1.0  # identity: points are given in the cloud frame
    m.color = ColorRGBA(*color)
    m.scale.x = LINE_WIDTH_M
    m.scale.y = LINE_WIDTH_M
    m.scale.z = LINE_WIDTH_M
    m.frame_locked = False
    return m


def _finite_points(points: Iterable) -> List[np.ndarray]:
    out = []
    for p in points:
        a = np.asarray(p, dtype=float).reshape(-1)
        if a.shape == (3,) and np.all(np.isfinite(a)):
            out.append(a)
    return out


def _nosings(stair: Staircase) -> List[Tuple[np.ndarray, np.ndarray]]:
    pairs = list(stair.nosings) or [(stair.first_nosing_left, stair.first_nosing_right)]
    out = []
    for left, right in pairs:
        pts = _finite_points([left, right])
        if len(pts) == 2:
            out.append((pts[0], pts[1]))
    return out


def label_text(stair: Staircase) -> str:
    def f(v, fmt):
        return "?" if v is None or not math.isfinite(float(v)) else format(float(v), fmt)

    return (f"stairs {stair.direction}: {stair.steps} steps\n"
            f"width {f(stair.width_m, '.2f')} m, slope {f(stair.slope_deg, '.1f')} deg\n"
            f"rise {f(stair.rise_m, '.3f')} m, run {f(stair.run_m, '.3f')} m")


def markers(result: DetectionResult, header: Header) -> MarkerArray:
    """Outline (LINE_STRIP), nosings (LINE_LIST), railings (LINE_LIST) and a label per staircase."""
    out = MarkerArray()
    up = unit_or_none(result.up)
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    for i, stair in enumerate(result.staircases):
        nosings = _nosings(stair)
        if not nosings:
            continue
        going_up = stair.direction != "down"
        outline = _marker(header, "outline", i, Marker.LINE_STRIP,
                          (0.1, 0.9, 0.2, 1.0) if going_up else (1.0, 0.55, 0.0, 1.0))
        # Along the left ends of the nosings, back along the right ends: the flight's envelope.
        ring = [left for left, _ in nosings] + [right for _, right in reversed(nosings)] + [nosings[0][0]]
        outline.points = [_point(p) for p in ring]
        out.markers.append(outline)

        lines = _marker(header, "nosings", i, Marker.LINE_LIST, (1.0, 0.9, 0.1, 1.0))
        lines.points = [_point(p) for pair in nosings for p in pair]
        out.markers.append(lines)

        rails = []
        for railing in stair.railings:
            ends = _finite_points([railing.start, railing.end])
            if len(ends) == 2:
                rails.extend(ends)
        if rails:
            rail = _marker(header, "railings", i, Marker.LINE_LIST, (0.2, 0.5, 1.0, 1.0))
            rail.scale.x = rail.scale.y = rail.scale.z = 2 * LINE_WIDTH_M
            rail.points = [_point(p) for p in rails]
            out.markers.append(rail)

        label = _marker(header, "label", i, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0))
        middle = np.mean([p for pair in nosings for p in pair], axis=0) + LABEL_ABOVE_M * up
        label.pose.position = _point(middle)
        label.scale.x = label.scale.y = 0.0
        label.scale.z = TEXT_HEIGHT_M
        label.text = label_text(stair)
        out.markers.append(label)
    return out


def delete_all_markers(header: Header) -> MarkerArray:
    """One DELETEALL marker (action 3): rviz drops every marker of this display."""
    m = Marker(header=header, action=Marker.DELETEALL)
    m.pose.orientation.w = 1.0
    return MarkerArray(markers=[m])


def marker_update(previous: MarkerKeys, result: DetectionResult,
                  header: Header) -> Tuple[Optional[MarkerArray], MarkerKeys]:
    """What to publish on ~markers after `result`, given the (ns, id) keys published last time.

    Staircases seen: their markers, preceded by DELETEALL when a marker shown before would
    otherwise linger (fewer flights or a railing lost). None seen: DELETEALL once, then nothing
    (None) until a staircase comes back. Returns (message or None, keys now shown).
    """
    if not result.staircases:
        if previous:
            return delete_all_markers(header), set()
        return None, set()
    array = markers(result, header)
    keys = {(m.ns, m.id) for m in array.markers}
    if not keys:  # staircases without a usable nosing line: nothing to draw, as if gone
        return (delete_all_markers(header), set()) if previous else (None, set())
    if previous - keys:
        array.markers.insert(0, delete_all_markers(header).markers[0])
    return array, keys

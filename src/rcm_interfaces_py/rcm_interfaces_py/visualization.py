"""Standard visualisation messages of an episode, for RViz and Foxglove (frame `map`, ROS axes):
the agent's pose (geometry_msgs/PoseStamped), a path walked or to walk (nav_msgs/Path), and the
navigation graph with room labels and the goal (visualization_msgs/MarkerArray).

Conventions: positions are the viewpoints' xyz in metres as the connectivity files give them (the
map frame); a heading (clockwise from +y, docs/conventions.md) becomes the yaw yaw = pi/2 - heading
(counter-clockwise from +x, REP 103). Plain inputs in, messages out; no rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

FRAME = "map"
VIEWPOINT_SCALE = 0.25  # metres: sphere diameter of a viewpoint
EDGE_WIDTH = 0.04
LABEL_HEIGHT = 0.35


def yaw_of(heading: float) -> float:
    return math.pi / 2 - heading


def _quaternion(heading: float) -> Quaternion:
    half = yaw_of(heading) / 2
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _point(xyz: Sequence[float]) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _header(stamp: Time) -> Header:
    return Header(stamp=stamp, frame_id=FRAME)


def pose_stamped(stamp: Time, xyz: Sequence[float], heading: float) -> PoseStamped:
    return PoseStamped(header=_header(stamp), pose=Pose(position=_point(xyz), orientation=_quaternion(heading)))


def path_message(stamp: Time, points: Sequence[tuple[Sequence[float], float]]) -> Path:
    """(xyz, heading) per pose, in order; an empty path clears a display."""
    return Path(header=_header(stamp), poses=[pose_stamped(stamp, xyz, h) for xyz, h in points])


def graph_markers(stamp: Time, scan: str, positions: Sequence[Sequence[float]], edges: Sequence[tuple[int, int]],
                  rooms: Sequence[tuple[str, list[int]]] = (), goal: int | None = None) -> MarkerArray:
    """The scan's graph: a DELETEALL first (a new house replaces the last), viewpoints as one sphere
    list, edges as one line list, the goal, and one text per room (label, its viewpoint indices) at
    the mean of its viewpoints."""
    header = _header(stamp)
    out = [Marker(header=header, ns=scan, id=0, action=Marker.DELETEALL)]
    grey = ColorRGBA(r=0.6, g=0.6, b=0.7, a=0.9)
    dot = Marker(header=header, ns=scan, id=1, type=Marker.SPHERE_LIST, action=Marker.ADD, color=grey,
                 points=[_point(p) for p in positions])
    dot.scale.x = dot.scale.y = dot.scale.z = VIEWPOINT_SCALE
    dot.pose.orientation.w = 1.0
    lines = Marker(header=header, ns=scan, id=2, type=Marker.LINE_LIST, action=Marker.ADD,
                   color=ColorRGBA(r=0.4, g=0.4, b=0.5, a=0.8),
                   points=[_point(positions[k]) for i, j in edges for k in (i, j)])
    lines.scale.x = EDGE_WIDTH
    lines.pose.orientation.w = 1.0
    out += [dot, lines]
    if goal is not None:
        mark = Marker(header=header, ns=scan, id=3, type=Marker.SPHERE, action=Marker.ADD,
                      color=ColorRGBA(r=0.1, g=0.8, b=0.2, a=0.9))
        mark.pose.position = _point(positions[goal])
        mark.pose.orientation.w = 1.0
        mark.scale.x = mark.scale.y = mark.scale.z = 2 * VIEWPOINT_SCALE
        out.append(mark)
    for k, (label, members) in enumerate(rooms):
        if not members:
            continue
        centre = [sum(positions[i][axis] for i in members) / len(members) for axis in range(3)]
        text = Marker(header=header, ns=scan, id=100 + k, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD,
                      text=label, color=ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0))
        text.pose.position = _point([centre[0], centre[1], centre[2] + 0.5])
        text.pose.orientation.w = 1.0
        text.scale.z = LABEL_HEIGHT
        out.append(text)
    return MarkerArray(markers=out)

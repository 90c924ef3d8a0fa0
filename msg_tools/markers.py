"""RViz markers of a trial (visualization_msgs/MarkerArray on contract.TOPIC_MARKERS, with
contract.markers_qos): what they draw, their colours and sizes."""
from __future__ import annotations

import math

import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from msg_tools.contract import FRAME

#: the drawn radius of a target that robots pass over (the paper's disk of radius 0.015 m)
MARKER_TARGET_RADIUS_M = 0.015
MARKER_WALL_POINTS = 96
#: RGBA of a robot that has not yet found the target, one that has, the target, the wall
COLOUR_SEARCHING = (0.95, 0.45, 0.1, 1.0)
COLOUR_FOUND = (0.1, 0.75, 0.25, 1.0)
COLOUR_TARGET = (0.95, 0.8, 0.1, 1.0)
COLOUR_RANGE = (0.95, 0.8, 0.1, 0.25)
COLOUR_WALL = (0.6, 0.6, 0.6, 1.0)


def _marker(kind: int, ns: str, ident: int, stamp, colour, scale):
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = FRAME
    m.ns, m.id, m.type, m.action = ns, ident, kind, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    m.color.r, m.color.g, m.color.b, m.color.a = (float(v) for v in colour)
    return m


def markers_msg(cfg, target, poses: np.ndarray, centres: np.ndarray, found: np.ndarray, stamp,
                new_trial: bool = False):
    """visualization_msgs/MarkerArray of one moment of a trial, in FRAME: the arena wall (ns
    "arena"), the target and its detection range (ns "target", ids 0 and 1), and per robot i a disk
    at its body centre (ns "robots", id i) and its heading (ns "headings", id i), coloured
    COLOUR_FOUND once it has found the target, else COLOUR_SEARCHING. With new_trial, a DELETEALL
    comes first: a display drops the previous trial's markers (another trial may have fewer
    robots) before it draws these."""
    from geometry_msgs.msg import Point

    out = MarkerArray()
    if new_trial:
        clear = Marker()
        clear.header.stamp = stamp
        clear.header.frame_id = FRAME
        clear.action = Marker.DELETEALL
        out.markers.append(clear)
    wall = _marker(Marker.LINE_STRIP, "arena", 0, stamp, COLOUR_WALL, (0.004, 0, 0))
    angles = np.linspace(0.0, 2 * math.pi, MARKER_WALL_POINTS + 1)
    wall.points = [Point(x=float(cfg.arena_radius_m * math.cos(a)),
                         y=float(cfg.arena_radius_m * math.sin(a))) for a in angles]
    out.markers.append(wall)
    # the target as robots meet it: its obstacle ring, or the paper's 1.5 cm disk they pass over
    body = cfg.target_obstacle_radius_m if cfg.target_is_obstacle else MARKER_TARGET_RADIUS_M
    for ident, radius, colour, height in ((0, body, COLOUR_TARGET, 0.006),
                                          (1, cfg.detection_range_m, COLOUR_RANGE, 0.002)):
        disk = _marker(Marker.CYLINDER, "target", ident, stamp, colour,
                       (2 * radius, 2 * radius, height))
        disk.pose.position.x, disk.pose.position.y = float(target[0]), float(target[1])
        disk.pose.position.z = height / 2
        out.markers.append(disk)
    d = 2 * cfg.body_radius_m
    for i, ((_, _, yaw), (cx, cy)) in enumerate(zip(poses, centres)):
        colour = COLOUR_FOUND if found[i] else COLOUR_SEARCHING
        body = _marker(Marker.CYLINDER, "robots", i, stamp, colour, (d, d, 0.01))
        body.pose.position.x, body.pose.position.y = float(cx), float(cy)
        body.pose.position.z = 0.005
        out.markers.append(body)
        head = _marker(Marker.ARROW, "headings", i, stamp, (0.1, 0.1, 0.1, 1.0),
                       (0.003, 0.006, 0.006))
        tip = 1.4 * cfg.body_radius_m
        head.points = [Point(x=float(cx), y=float(cy), z=0.011),
                       Point(x=float(cx + tip * math.cos(yaw)), y=float(cy + tip * math.sin(yaw)),
                             z=0.011)]
        out.markers.append(head)
    return out

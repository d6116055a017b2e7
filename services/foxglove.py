"""Foxglove's message schemas (JSON encoding) and mimic's course, poses and beliefs in them, for recordings that
Foxglove's 3D, Plot and Raw Messages panels show without extensions.

    scene_update(course, stamp_ns)         # foxglove.SceneUpdate: walls, overhead and low obstacles, goal, start
    frame_transform(pose)                  # foxglove.FrameTransform world -> <robot> (the 3D panel follows it)
    pose_in_frame(pose), robot_body(pose, gait)   # foxglove.PoseInFrame; the body as a cube, coloured by height
    point_cloud(belief)                    # foxglove.PointCloud of the belief's particles
    views(message)                         # [(channel name, message)]: the views above of one bus message
    topic("hex1", "tf")                    # mimic/hex1/foxglove/tf; CHANNELS names each channel's schema
    robot_channels("hex1")                 # topic -> schema name of every channel of one robot
    channel_schemas()                      # schema name -> JSON Schema of every channel (bus and Foxglove)

The schemas are Foxglove's official ones (``@foxglove/schemas``) field by field, without their descriptions, and
every message fills every field (empty primitive lists included), so Foxglove recognises each by its schema name
and any validator of the official schema accepts it (tests/unit/test_foxglove_schemas.py checks both).
Coordinates are the course's (metres, ground frame ``world``, z up); heights of walls and obstacles are drawn
heights, not part of the course.
"""

from __future__ import annotations

import base64
import math
import struct
from typing import Any

import numpy as np

from shared import keys, messages
from shared.course import Course, triangulate
from shared.gait import GaitParams

#: the port of the live Foxglove server (the bridge): the Foxglove app's default connection, ws://localhost:8765
SERVER_PORT = 8765
#: the fixed frame every recording and the live view draw in
WORLD_FRAME = "world"
WALL_HEIGHT = 0.4
#: overhead obstacles are drawn as a slab the high gait hits and the low gait walks under
OVERHEAD_SLAB = (0.25, 0.32)
LOW_OBSTACLE_HEIGHT = 0.2
#: drawn body height and the height of its centre per gait height
BODY_THICKNESS = 0.08
BODY_CENTRE_Z = {"high": 0.22, "low": 0.12}
COLOURS = {
    "wall": (0.55, 0.57, 0.6, 1.0),
    "overhead": (0.95, 0.6, 0.1, 0.6),
    "low": (0.8, 0.2, 0.2, 0.9),
    "goal": (0.2, 0.8, 0.3, 0.5),
    "start": (0.3, 0.5, 1.0, 1.0),
    "occluded": (0.5, 0.5, 0.5, 0.25),
    "gait_high": (0.2, 0.45, 0.95, 1.0),
    "gait_low": (0.85, 0.25, 0.75, 1.0),
}
#: bytes per point of the particle cloud: x, y, z as float32
_POINT_STRIDE = 12
_FLOAT32 = 7  # foxglove.NumericType.FLOAT32 (NUMERIC_TYPES)


# ---------------------------------------------------------------------------------------------- schemas

_NUMBER = {"type": "number"}


def _object(title: str | None, properties: dict[str, Any]) -> dict[str, Any]:
    schema = {"type": "object", "properties": properties, "required": sorted(properties)}
    return schema if title is None else {"title": title, **schema}


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_VECTOR3 = _object("foxglove.Vector3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_POINT3 = _object("foxglove.Point3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_QUATERNION = _object("foxglove.Quaternion", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER})
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})
_COLOR = _object("foxglove.Color", {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER})
_BOOLEAN, _STRING = {"type": "boolean"}, {"type": "string"}
_INDICES = {"type": "array", "items": {"type": "integer", "minimum": 0}}
_ARROW = _object("foxglove.ArrowPrimitive", {"pose": _POSE, "shaft_length": _NUMBER, "shaft_diameter": _NUMBER,
                                            "head_length": _NUMBER, "head_diameter": _NUMBER, "color": _COLOR})
_CUBE = _object("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_SPHERE = _object("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_CYLINDER = _object("foxglove.CylinderPrimitive", {"pose": _POSE, "size": _VECTOR3, "bottom_scale": _NUMBER,
                                                  "top_scale": _NUMBER, "color": _COLOR})
_LINE = _object("foxglove.LinePrimitive", {
    "type": {"title": "foxglove.LineType", "oneOf": [{"title": "LINE_STRIP", "const": 0},
                                                     {"title": "LINE_LOOP", "const": 1},
                                                     {"title": "LINE_LIST", "const": 2}]},
    "pose": _POSE, "thickness": _NUMBER, "scale_invariant": _BOOLEAN,
    "points": {"type": "array", "items": _POINT3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR}, "indices": _INDICES,
})
_TRIANGLES = _object("foxglove.TriangleListPrimitive", {
    "pose": _POSE, "points": {"type": "array", "items": _POINT3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR}, "indices": _INDICES,
})
_TEXT = _object("foxglove.TextPrimitive", {
    "pose": _POSE, "billboard": _BOOLEAN, "font_size": _NUMBER, "scale_invariant": _BOOLEAN, "color": _COLOR,
    "text": _STRING,
})
_MODEL = _object("foxglove.ModelPrimitive", {
    "pose": _POSE, "scale": _VECTOR3, "color": _COLOR, "override_color": _BOOLEAN, "url": _STRING,
    "media_type": _STRING, "data": {"type": "string", "contentEncoding": "base64"},
})
#: the primitive lists of a foxglove.SceneEntity, in the official schema's order
PRIMITIVES = {"arrows": _ARROW, "cubes": _CUBE, "spheres": _SPHERE, "cylinders": _CYLINDER, "lines": _LINE,
              "triangles": _TRIANGLES, "texts": _TEXT, "models": _MODEL}
_ENTITY = _object("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": _STRING, "id": _STRING, "lifetime": _DURATION, "frame_locked": _BOOLEAN,
    "metadata": {"type": "array", "items": _object("foxglove.KeyValuePair", {"key": _STRING, "value": _STRING})},
    **{name: {"type": "array", "items": primitive} for name, primitive in PRIMITIVES.items()},
})
_DELETION = _object("foxglove.SceneEntityDeletion", {
    "timestamp": _TIME,
    "type": {"title": "foxglove.SceneEntityDeletionType",
             "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]},
    "id": _STRING,
})
#: foxglove.NumericType, the type of a packed field
NUMERIC_TYPES = ("UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64")
_FIELD = _object("foxglove.PackedElementField", {
    "name": _STRING, "offset": {"type": "integer", "minimum": 0},
    "type": {"title": "foxglove.NumericType",
             "oneOf": [{"title": name, "const": code} for code, name in enumerate(NUMERIC_TYPES)]}})

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.SceneUpdate": _object("foxglove.SceneUpdate", {"deletions": {"type": "array", "items": _DELETION},
                                                             "entities": {"type": "array", "items": _ENTITY}}),
    "foxglove.FrameTransform": _object("foxglove.FrameTransform", {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
        "translation": _VECTOR3, "rotation": _QUATERNION}),
    "foxglove.PoseInFrame": _object("foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": {"type": "string"},
                                                             "pose": _POSE}),
    "foxglove.PointCloud": _object("foxglove.PointCloud", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
        "point_stride": {"type": "integer", "minimum": 0}, "fields": {"type": "array", "items": _FIELD},
        "data": {"type": "string", "contentEncoding": "base64"}}),
}


#: the Foxglove channels beside a robot's bus keys (``topic(robot, name)``): name -> schema
CHANNELS = {"course": "foxglove.SceneUpdate", "tf": "foxglove.FrameTransform", "pose": "foxglove.PoseInFrame",
            "body": "foxglove.SceneUpdate", "particles": "foxglove.PointCloud"}
#: the bus messages a recording or the live server carries, by schema name
BUS_SCHEMAS = ("Pose", "ModeCommand", "Event", "Belief")


def topic(robot: str, name: str) -> str:
    """Topic of one of the Foxglove channels of ``robot`` (``CHANNELS``), beside the robot's bus keys."""
    return f"{keys.ROOT}/{robot}/foxglove/{name}"


def robot_channels(robot: str) -> dict[str, str]:
    """Every channel of ``robot`` a recording or the live server may carry: topic -> schema name (its bus keys and
    its Foxglove channels)."""
    bus = {keys.pose_key(robot): messages.Pose, keys.cmd_key(robot): messages.ModeCommand,
           keys.events_key(robot): messages.Event, keys.belief_key(robot): messages.Belief}
    return ({key: bus_schema_name(message_type) for key, message_type in bus.items()}
            | {topic(robot, name): schema for name, schema in CHANNELS.items()})


def bus_schema_name(message_type: type) -> str:
    """The schema name of a bus message's channel: ``Pose/v3``."""
    return f"{message_type.__name__}/v{messages.VERSIONS[message_type.__name__]}"


def channel_schemas() -> dict[str, dict[str, Any]]:
    """Every channel schema a recording or the live server uses, by name: the bus messages' and Foxglove's."""
    return {bus_schema_name(messages.SCHEMAS[name]): messages.json_schema(messages.SCHEMAS[name])
            for name in BUS_SCHEMAS} | SCHEMAS


def views(message) -> list[tuple[str, dict[str, Any]]]:
    """The Foxglove views of one bus message, as (channel name, message): a measured pose's frame, pose and body,
    a belief's particles (when it carries some); none for the others."""
    if isinstance(message, messages.Pose) and message.measured:
        return [("tf", frame_transform(message)), ("pose", pose_in_frame(message)), ("body", robot_body(message))]
    if isinstance(message, messages.Belief) and message.particles:
        return [("particles", point_cloud(message))]
    return []


# ---------------------------------------------------------------------------------------------- messages


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _vector(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _yaw(theta: float) -> dict[str, float]:
    """Quaternion of a rotation by ``theta`` about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}


def _pose(x: float, y: float, z: float, theta: float = 0.0) -> dict[str, Any]:
    return {"position": _vector(x, y, z), "orientation": _yaw(theta)}


def _colour(name: str) -> dict[str, float]:
    r, g, b, a = COLOURS[name]
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(entity_id: str, stamp_ns: int, frame: str = WORLD_FRAME, *, frame_locked: bool = False,
            metadata: dict[str, str] | None = None, **primitives) -> dict[str, Any]:
    """A foxglove.SceneEntity holding ``primitives`` (lists by their ``PRIMITIVES`` name; the others empty)."""
    if primitives.keys() - PRIMITIVES.keys():
        raise ValueError(f"no primitive list {sorted(primitives.keys() - PRIMITIVES.keys())} in a SceneEntity")
    return {"timestamp": _time(stamp_ns), "frame_id": frame, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": frame_locked,
            "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
            **{name: list(primitives.get(name, ())) for name in PRIMITIVES}}


def _loop(points, z: float, colour: str, thickness: float = 0.02) -> dict[str, Any]:
    return {"type": 1, "pose": _pose(0, 0, 0), "thickness": thickness, "scale_invariant": False,
            "points": [_vector(x, y, z) for x, y in np.asarray(points, dtype=float)], "color": _colour(colour),
            "colors": [], "indices": []}


def _prism(polygon, bottom: float, top: float, colour: str) -> dict[str, Any]:
    """A polygon extruded from ``bottom`` to ``top`` as one triangle list (top, bottom and sides)."""
    polygon = np.asarray(polygon, dtype=float)
    corners = []
    for triangle in triangulate(polygon):
        corners += [(x, y, top) for x, y in triangle] + [(x, y, bottom) for x, y in triangle[::-1]]
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0)):
        corners += [(x0, y0, bottom), (x1, y1, bottom), (x1, y1, top), (x0, y0, bottom), (x1, y1, top),
                    (x0, y0, top)]
    return {"pose": _pose(0, 0, 0), "points": [_vector(*corner) for corner in corners], "color": _colour(colour),
            "colors": [], "indices": []}


def _wall_cubes(course: Course) -> list[dict[str, Any]]:
    """One cube per wall segment: as long as the segment, as thick as the wall."""
    cubes = []
    for wall in course.walls:
        for (x0, y0), (x1, y1) in wall.segments:
            length = math.hypot(x1 - x0, y1 - y0) + wall.thickness
            cubes.append({"pose": _pose((x0 + x1) / 2, (y0 + y1) / 2, WALL_HEIGHT / 2, math.atan2(y1 - y0, x1 - x0)),
                          "size": _vector(length, wall.thickness, WALL_HEIGHT), "color": _colour("wall")})
    return cubes


def scene_update(course: Course, stamp_ns: int) -> dict[str, Any]:
    """The course as one foxglove.SceneUpdate: an entity each for walls, overhead and low obstacles, goal, start
    region and the regions the motion capture cannot see."""
    low_top = LOW_OBSTACLE_HEIGHT
    return {"deletions": [], "entities": [
        _entity("walls", stamp_ns, cubes=_wall_cubes(course)),
        _entity("overhead", stamp_ns, triangles=[_prism(p, *OVERHEAD_SLAB, "overhead") for p in course.overhead]),
        _entity("low", stamp_ns, triangles=[_prism(p, 0.0, low_top, "low") for p in course.low]),
        _entity("goal", stamp_ns, triangles=[_prism(course.goal, 0.0, 0.005, "goal")],
                lines=[_loop(course.goal, 0.006, "goal")]),
        _entity("start", stamp_ns, lines=[_loop(course.start.polygon, 0.006, "start")]),
        _entity("occluded", stamp_ns, triangles=[_prism(p, 0.0, 0.003, "occluded") for p in course.occluded]),
    ]}


def robot_frame(robot: str) -> str:
    """The frame that moves with ``robot``'s body."""
    return robot


def frame_transform(pose: messages.Pose) -> dict[str, Any]:
    """world -> the robot's frame at a measured pose (the 3D panel's follow target)."""
    return {"timestamp": _time(int(pose.stamp * 1e9)), "parent_frame_id": WORLD_FRAME,
            "child_frame_id": robot_frame(pose.robot), "translation": _vector(pose.x, pose.y, 0.0),
            "rotation": _yaw(pose.theta)}


def pose_in_frame(pose: messages.Pose) -> dict[str, Any]:
    return {"timestamp": _time(int(pose.stamp * 1e9)), "frame_id": WORLD_FRAME,
            "pose": _pose(pose.x, pose.y, BODY_CENTRE_Z[pose.height], pose.theta)}


def robot_body(pose: messages.Pose, gait: GaitParams = GaitParams()) -> dict[str, Any]:
    """The body as a cube in the robot's frame, at and coloured by its gait height."""
    cube = {"pose": _pose(0.0, 0.0, BODY_CENTRE_Z[pose.height]),
            "size": _vector(gait.robot_length, gait.robot_width, BODY_THICKNESS),
            "color": _colour(f"gait_{pose.height}")}
    return {"deletions": [], "entities": [
        _entity("body", int(pose.stamp * 1e9), robot_frame(pose.robot), frame_locked=True, cubes=[cube],
                metadata={"height": pose.height, "mode": str(pose.mode), "seq": str(pose.seq)})]}


def point_cloud(belief: messages.Belief) -> dict[str, Any]:
    """The belief's particles as a foxglove.PointCloud in the world frame, on the ground."""
    data = b"".join(struct.pack("<fff", x, y, 0.01) for x, y, _ in belief.particles)
    return {"timestamp": _time(int(belief.stamp * 1e9)), "frame_id": WORLD_FRAME, "pose": _pose(0, 0, 0),
            "point_stride": _POINT_STRIDE,
            "fields": [{"name": axis, "offset": 4 * i, "type": _FLOAT32} for i, axis in enumerate("xyz")],
            "data": base64.b64encode(data).decode()}

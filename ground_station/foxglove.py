"""Foxglove well-known messages as plain JSON-ready dicts, with their JSON Schemas.

This module computes two things:

* **Messages.**  Builders return plain ``dict``/``list`` trees whose field names
  and value ranges are exactly those of Foxglove's published message
  definitions (``foxglove.SceneUpdate``, ``foxglove.FrameTransforms``,
  ``foxglove.FrameTransform``, ``foxglove.Log``), ready to be serialised with
  :func:`encode` (compact JSON) and written to an MCAP channel whose
  ``message_encoding`` is ``"json"``.  Times are given in seconds (the
  simulation clock) and converted to Foxglove's ``{"sec", "nsec"}`` form.
  Geometry helpers cover what the ground station draws: robots (spheres),
  explored areas (a flat cylinder "disc" or a ``LINE_LOOP`` circle), headings
  (arrows), trails and formation edges (line strips / line lists), labels
  (text) and colours.

* **Schemas.**  :data:`SCHEMAS` maps each schema name to a self-contained JSON
  Schema (draft 2020-12, no ``$ref``) written here from the facts of Foxglove's
  definitions: every field Foxglove marks required is required here, numeric
  kinds match (``float64`` -> ``number``, ``uint32``/``fixed32`` ->
  non-negative ``integer``), enums are the same integer constants, a
  timestamp is ``{sec >= 0, 0 <= nsec <= 999999999}`` and a duration
  ``{sec, 0 <= nsec <= 999999999}``.  Like Foxglove's own schemas they do not
  forbid additional properties.  :func:`schema_bytes` gives the bytes to
  register with ``McapLog.channel(..., schema_encoding="jsonschema")`` and
  :func:`channel_args` the whole keyword set for such a channel.

Conventions: the z axis is up, headings (yaw) are radians counter-clockwise
from +x, quaternions are ``(x, y, z, w)``.
"""

from __future__ import annotations

import copy
import enum
import json
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = [
    "SCHEMAS",
    "SCENE_UPDATE",
    "FRAME_TRANSFORMS",
    "FRAME_TRANSFORM",
    "LOG",
    "LogLevel",
    "LineType",
    "DeletionType",
    "schema",
    "schema_bytes",
    "channel_args",
    "encode",
    "timestamp",
    "timestamp_ns",
    "duration",
    "color",
    "vector3",
    "point3",
    "quaternion",
    "quat_from_yaw",
    "pose",
    "key_value",
    "sphere",
    "cube",
    "cylinder",
    "disc",
    "arrow",
    "line",
    "line_strip",
    "line_loop",
    "line_list",
    "circle",
    "text",
    "deletion",
    "scene_entity",
    "scene_update",
    "frame_transform",
    "frame_transforms",
    "log",
]

SCENE_UPDATE = "foxglove.SceneUpdate"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
FRAME_TRANSFORM = "foxglove.FrameTransform"
LOG = "foxglove.Log"

_NSEC_PER_SEC = 1_000_000_000
_NSEC_MAX = _NSEC_PER_SEC - 1

Vec3 = Sequence[float]
Quat = Sequence[float]


class LogLevel(enum.IntEnum):
    """``foxglove.LogLevel``."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class LineType(enum.IntEnum):
    """``foxglove.LineType`` (the ``type`` of a ``LinePrimitive``)."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class DeletionType(enum.IntEnum):
    """``foxglove.SceneEntityDeletionType``."""

    MATCHING_ID = 0
    ALL = 1


# --------------------------------------------------------------------------
# JSON Schemas (built as fresh nested dicts so that every schema is
# self-contained: Foxglove's schema parser does not resolve $ref).
# --------------------------------------------------------------------------


def _obj(
    title: str | None,
    props: dict[str, Any],
    required: Iterable[str] | None = None,
    description: str | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if title:
        out["title"] = title
    if description:
        out["description"] = description
    out["type"] = "object"
    out["properties"] = props
    out["required"] = list(props if required is None else required)
    return out


def _num(description: str | None = None) -> dict[str, Any]:
    return {"type": "number", **({"description": description} if description else {})}


def _uint(description: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "integer", "minimum": 0}
    if description:
        out["description"] = description
    return out


def _str(description: str | None = None) -> dict[str, Any]:
    return {"type": "string", **({"description": description} if description else {})}


def _bool(description: str | None = None) -> dict[str, Any]:
    return {"type": "boolean", **({"description": description} if description else {})}


def _arr(items: dict[str, Any], description: str | None = None) -> dict[str, Any]:
    return {
        "type": "array",
        "items": items,
        **({"description": description} if description else {}),
    }


def _enum(title: str, members: type[enum.IntEnum], description: str) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": m.name, "const": int(m)} for m in members],
    }


def _s_time(description: str) -> dict[str, Any]:
    # Foxglove's "time": unsigned seconds + nanoseconds (sec/nsec not required).
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": _NSEC_MAX},
        },
        "description": description,
    }


def _s_duration(description: str) -> dict[str, Any]:
    # Foxglove's "duration": signed seconds + non-negative nanoseconds.
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": _NSEC_MAX},
        },
        "description": description,
    }


def _s_vector3(description: str = "Vector in 3D space") -> dict[str, Any]:
    return _obj(
        "foxglove.Vector3", {"x": _num(), "y": _num(), "z": _num()}, description=description
    )


def _s_point3() -> dict[str, Any]:
    return _obj(
        "foxglove.Point3",
        {"x": _num(), "y": _num(), "z": _num()},
        description="A point representing a position in 3D space",
    )


def _s_quaternion(
    description: str = "Quaternion denoting orientation in 3D space",
) -> dict[str, Any]:
    return _obj(
        "foxglove.Quaternion",
        {"x": _num(), "y": _num(), "z": _num(), "w": _num()},
        description=description,
    )


def _s_color(description: str = "A color in RGBA format, components in [0, 1]") -> dict[str, Any]:
    return _obj(
        "foxglove.Color",
        {"r": _num(), "g": _num(), "b": _num(), "a": _num()},
        description=description,
    )


def _s_pose(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Pose",
        {"position": _s_vector3("Position"), "orientation": _s_quaternion()},
        description=description,
    )


def _s_key_value() -> dict[str, Any]:
    return _obj("foxglove.KeyValuePair", {"key": _str(), "value": _str()})


def _s_arrow() -> dict[str, Any]:
    return _obj(
        "foxglove.ArrowPrimitive",
        {
            "pose": _s_pose("Position of the tail and orientation; identity points along +x"),
            "shaft_length": _num(),
            "shaft_diameter": _num(),
            "head_length": _num(),
            "head_diameter": _num(),
            "color": _s_color(),
        },
    )


def _s_cube() -> dict[str, Any]:
    return _obj(
        "foxglove.CubePrimitive",
        {
            "pose": _s_pose("Centre and orientation"),
            "size": _s_vector3("Size along each axis"),
            "color": _s_color(),
        },
    )


def _s_sphere() -> dict[str, Any]:
    return _obj(
        "foxglove.SpherePrimitive",
        {
            "pose": _s_pose("Centre and orientation"),
            "size": _s_vector3("Diameter along each axis"),
            "color": _s_color(),
        },
    )


def _s_cylinder() -> dict[str, Any]:
    return _obj(
        "foxglove.CylinderPrimitive",
        {
            "pose": _s_pose("Centre and orientation; flat faces perpendicular to z"),
            "size": _s_vector3("Size of the bounding box"),
            "bottom_scale": _num("0-1, bottom face diameter relative to the bounding box"),
            "top_scale": _num("0-1, top face diameter relative to the bounding box"),
            "color": _s_color(),
        },
    )


def _s_line() -> dict[str, Any]:
    return _obj(
        "foxglove.LinePrimitive",
        {
            "type": _enum("foxglove.LineType", LineType, "Drawing primitive to use for lines"),
            "pose": _s_pose("Origin of the points"),
            "thickness": _num(),
            "scale_invariant": _bool("thickness in screen pixels (true) or world units (false)"),
            "points": _arr(_s_point3()),
            "color": _s_color("Solid colour; ignored if colors is non-empty"),
            "colors": _arr(_s_color(), "Per-point colours (empty or same length as points)"),
            "indices": _arr(_uint(), "Indices into points/colors; empty means no indexing"),
        },
    )


def _s_triangles() -> dict[str, Any]:
    return _obj(
        "foxglove.TriangleListPrimitive",
        {
            "pose": _s_pose("Origin of the vertices"),
            "points": _arr(_s_point3()),
            "color": _s_color(),
            "colors": _arr(_s_color()),
            "indices": _arr(_uint()),
        },
    )


def _s_text() -> dict[str, Any]:
    return _obj(
        "foxglove.TextPrimitive",
        {
            "pose": _s_pose("Centre of the text box and orientation"),
            "billboard": _bool("Always face the camera"),
            "font_size": _num(),
            "scale_invariant": _bool("font_size in screen pixels (true) or world units (false)"),
            "color": _s_color(),
            "text": _str(),
        },
    )


def _s_model() -> dict[str, Any]:
    return _obj(
        "foxglove.ModelPrimitive",
        {
            "pose": _s_pose("Origin of the model"),
            "scale": _s_vector3("Scale factor along each axis"),
            "color": _s_color(),
            "override_color": _bool(),
            "url": _str(),
            "media_type": _str(),
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    )


def _s_scene_entity() -> dict[str, Any]:
    return _obj(
        "foxglove.SceneEntity",
        {
            "timestamp": _s_time("Timestamp of the entity"),
            "frame_id": _str("Frame of reference"),
            "id": _str("Replaces any prior entity on the same topic with the same id"),
            "lifetime": _s_duration("Auto-removal delay after timestamp; zero means forever"),
            "frame_locked": _bool(),
            "metadata": _arr(_s_key_value()),
            "arrows": _arr(_s_arrow()),
            "cubes": _arr(_s_cube()),
            "spheres": _arr(_s_sphere()),
            "cylinders": _arr(_s_cylinder()),
            "lines": _arr(_s_line()),
            "triangles": _arr(_s_triangles()),
            "texts": _arr(_s_text()),
            "models": _arr(_s_model()),
        },
        description="A visual element of a 3D scene made of primitives sharing one frame",
    )


def _s_deletion() -> dict[str, Any]:
    return _obj(
        "foxglove.SceneEntityDeletion",
        {
            "timestamp": _s_time("Only matching entities earlier than this are deleted"),
            "type": _enum(
                "foxglove.SceneEntityDeletionType",
                DeletionType,
                "Type of deletion action to perform",
            ),
            "id": _str("Identifier which must match if type is MATCHING_ID"),
        },
    )


def _s_scene_update() -> dict[str, Any]:
    return _obj(
        SCENE_UPDATE,
        {
            "deletions": _arr(_s_deletion()),
            "entities": _arr(_s_scene_entity()),
        },
        description="An update to the entities displayed in a 3D scene",
    )


def _s_frame_transform() -> dict[str, Any]:
    return _obj(
        FRAME_TRANSFORM,
        {
            "timestamp": _s_time("Timestamp of transform"),
            "parent_frame_id": _str(),
            "child_frame_id": _str(),
            "translation": _s_vector3("Position of the child frame's origin in the parent frame"),
            "rotation": _s_quaternion("Orientation of the child frame in the parent frame"),
        },
        description="Pose of a child frame within a parent frame",
    )


def _s_frame_transforms() -> dict[str, Any]:
    return _obj(
        FRAME_TRANSFORMS,
        {"transforms": _arr(_s_frame_transform())},
        description="An array of FrameTransform messages",
    )


def _s_log() -> dict[str, Any]:
    return _obj(
        LOG,
        {
            "timestamp": _s_time("Timestamp of log message"),
            "level": _enum("foxglove.LogLevel", LogLevel, "Log level"),
            "message": _str(),
            "name": _str("Process or node name"),
            "file": _str(),
            "line": _uint("Line number in the file"),
        },
        description="A log message",
    )


SCHEMAS: dict[str, dict[str, Any]] = {
    SCENE_UPDATE: _s_scene_update(),
    FRAME_TRANSFORMS: _s_frame_transforms(),
    FRAME_TRANSFORM: _s_frame_transform(),
    LOG: _s_log(),
}

_SCHEMA_BYTES: dict[str, bytes] = {
    name: json.dumps(schema, separators=(",", ":"), sort_keys=False).encode("utf-8")
    for name, schema in SCHEMAS.items()
}


def schema_bytes(name: str) -> bytes:
    """JSON Schema bytes for ``name`` (a key of :data:`SCHEMAS`); KeyError if unknown."""
    return _SCHEMA_BYTES[name]


def schema(name: str) -> dict[str, Any]:
    """A deep copy of the JSON Schema for ``name`` (safe to mutate)."""
    return copy.deepcopy(SCHEMAS[name])


def channel_args(name: str) -> dict[str, Any]:
    """Keyword arguments for ``McapLog.channel(topic, **channel_args(name))``."""
    return {
        "message_encoding": "json",
        "schema_name": name,
        "schema_encoding": "jsonschema",
        "schema_data": schema_bytes(name),
    }


def _json_default(obj: Any) -> Any:
    # numpy scalars / arrays and similar duck types.
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def encode(obj: Any) -> bytes:
    """Compact UTF-8 JSON bytes of ``obj``.

    NaN and infinities raise ``ValueError`` (they are not JSON and Foxglove
    would reject the message); numpy scalars and arrays are converted.
    """
    return json.dumps(
        obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False, default=_json_default
    ).encode("utf-8")


# --------------------------------------------------------------------------
# Scalars and small structures
# --------------------------------------------------------------------------


def timestamp_ns(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` from integer nanoseconds (>= 0)."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"timestamp must be >= 0, got {t_ns} ns")
    sec, nsec = divmod(t_ns, _NSEC_PER_SEC)
    return {"sec": sec, "nsec": nsec}


def timestamp(t_seconds: float) -> dict[str, int]:
    """Foxglove ``time`` ``{"sec", "nsec"}`` from seconds (>= 0), rounded to the ns."""
    t = float(t_seconds)
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"timestamp must be finite and >= 0, got {t_seconds!r}")
    sec = math.floor(t)
    nsec = round((t - sec) * _NSEC_PER_SEC)
    if nsec >= _NSEC_PER_SEC:  # rounding carried into the next second
        sec, nsec = sec + 1, nsec - _NSEC_PER_SEC
    return {"sec": int(sec), "nsec": int(nsec)}


def duration(d_seconds: float) -> dict[str, int]:
    """Foxglove ``duration``: ``sec`` may be negative, ``0 <= nsec < 1e9``."""
    d = float(d_seconds)
    if not math.isfinite(d):
        raise ValueError(f"duration must be finite, got {d_seconds!r}")
    total = round(d * _NSEC_PER_SEC)
    sec, nsec = divmod(total, _NSEC_PER_SEC)
    return {"sec": int(sec), "nsec": int(nsec)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    """``foxglove.Color``; components in [0, 1]."""
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def _as_color(c: Mapping[str, float] | Sequence[float]) -> dict[str, float]:
    if isinstance(c, Mapping):
        return color(c["r"], c["g"], c["b"], c.get("a", 1.0))
    return color(*c)


def _xyz(v: Sequence[float] | Mapping[str, float]) -> tuple[float, float, float]:
    if isinstance(v, Mapping):
        return float(v["x"]), float(v["y"]), float(v.get("z", 0.0))
    if len(v) == 2:
        return float(v[0]), float(v[1]), 0.0
    x, y, z = v
    return float(x), float(y), float(z)


def vector3(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    """``foxglove.Vector3``."""
    return {"x": float(x), "y": float(y), "z": float(z)}


def point3(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    """``foxglove.Point3``."""
    return {"x": float(x), "y": float(y), "z": float(z)}


def quaternion(x: float = 0.0, y: float = 0.0, z: float = 0.0, w: float = 1.0) -> dict[str, float]:
    """``foxglove.Quaternion``; the default is the identity."""
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def quat_from_yaw(yaw: float) -> dict[str, float]:
    """Unit quaternion for a rotation of ``yaw`` radians about +z."""
    h = 0.5 * float(yaw)
    return quaternion(0.0, 0.0, math.sin(h), math.cos(h))


def _as_quat(q: Mapping[str, float] | Sequence[float] | None) -> dict[str, float]:
    if q is None:
        return quaternion()
    if isinstance(q, Mapping):
        return quaternion(q["x"], q["y"], q["z"], q["w"])
    return quaternion(*q)


def pose(
    position: Vec3 = (0.0, 0.0, 0.0), orientation: Quat | Mapping[str, float] | None = None
) -> dict[str, Any]:
    """``foxglove.Pose``; ``position`` may be 2-D (z = 0), orientation ``(x, y, z, w)``."""
    return {"position": vector3(*_xyz(position)), "orientation": _as_quat(orientation)}


def key_value(key: str, value: Any) -> dict[str, str]:
    """``foxglove.KeyValuePair`` (value converted with ``str``)."""
    return {"key": str(key), "value": str(value)}


# --------------------------------------------------------------------------
# Primitives
# --------------------------------------------------------------------------


def sphere(
    center: Vec3, diameter: float | Vec3, col: Mapping[str, float] | Sequence[float]
) -> dict[str, Any]:
    """``foxglove.SpherePrimitive``: a ball (scalar diameter) or ellipsoid (per-axis)."""
    size = (diameter, diameter, diameter) if isinstance(diameter, numbers.Real) else diameter
    return {"pose": pose(center), "size": vector3(*_xyz(size)), "color": _as_color(col)}


def cube(
    center: Vec3, size: Vec3, col: Mapping[str, float] | Sequence[float], *, yaw: float = 0.0
) -> dict[str, Any]:
    """``foxglove.CubePrimitive`` centred at ``center``, rotated by ``yaw`` about z."""
    return {
        "pose": pose(center, quat_from_yaw(yaw)),
        "size": vector3(*_xyz(size)),
        "color": _as_color(col),
    }


def cylinder(
    center: Vec3,
    size: Vec3,
    col: Mapping[str, float] | Sequence[float],
    *,
    bottom_scale: float = 1.0,
    top_scale: float = 1.0,
    orientation: Quat | None = None,
) -> dict[str, Any]:
    """``foxglove.CylinderPrimitive`` with bounding box ``size`` (x, y diameters, z height)."""
    return {
        "pose": pose(center, orientation),
        "size": vector3(*_xyz(size)),
        "bottom_scale": float(bottom_scale),
        "top_scale": float(top_scale),
        "color": _as_color(col),
    }


def disc(
    center: Vec3,
    radius: float,
    col: Mapping[str, float] | Sequence[float],
    *,
    thickness: float = 0.01,
) -> dict[str, Any]:
    """A flat cylinder of ``radius`` lying in the xy plane (e.g. an explored area)."""
    d = 2.0 * float(radius)
    return cylinder(center, (d, d, thickness), col)


def arrow(
    tail: Vec3,
    yaw: float,
    length: float,
    col: Mapping[str, float] | Sequence[float],
    *,
    shaft_diameter: float | None = None,
    head_length: float | None = None,
    head_diameter: float | None = None,
) -> dict[str, Any]:
    """``foxglove.ArrowPrimitive`` of total ``length`` from ``tail`` pointing along heading ``yaw``.

    Head and shaft proportions default to a head of 30 % of the length, a shaft
    of 10 % and a head twice as wide as the shaft.
    """
    length = float(length)
    hl = 0.3 * length if head_length is None else float(head_length)
    sd = 0.1 * length if shaft_diameter is None else float(shaft_diameter)
    hd = 2.0 * sd if head_diameter is None else float(head_diameter)
    return {
        "pose": pose(tail, quat_from_yaw(yaw)),
        "shaft_length": max(length - hl, 0.0),
        "shaft_diameter": sd,
        "head_length": hl,
        "head_diameter": hd,
        "color": _as_color(col),
    }


def line(
    kind: LineType | int,
    points: Iterable[Vec3],
    col: Mapping[str, float] | Sequence[float],
    *,
    thickness: float = 0.05,
    scale_invariant: bool = False,
    colors: Iterable[Mapping[str, float] | Sequence[float]] = (),
    indices: Iterable[int] = (),
    origin: Vec3 = (0.0, 0.0, 0.0),
) -> dict[str, Any]:
    """``foxglove.LinePrimitive`` of any :class:`LineType`."""
    kind = LineType(kind)
    pts = [point3(*_xyz(p)) for p in points]
    cols = [_as_color(c) for c in colors]
    if cols and len(cols) != len(pts):
        raise ValueError(f"colors has {len(cols)} entries for {len(pts)} points")
    idx = [int(i) for i in indices]
    if any(i < 0 for i in idx):
        raise ValueError("indices must be >= 0")
    return {
        "type": int(kind),
        "pose": pose(origin),
        "thickness": float(thickness),
        "scale_invariant": bool(scale_invariant),
        "points": pts,
        "color": _as_color(col),
        "colors": cols,
        "indices": idx,
    }


def line_strip(
    points: Iterable[Vec3], col: Mapping[str, float] | Sequence[float], **kw: Any
) -> dict[str, Any]:
    """Connected segments through ``points`` (trails)."""
    return line(LineType.LINE_STRIP, points, col, **kw)


def line_loop(
    points: Iterable[Vec3], col: Mapping[str, float] | Sequence[float], **kw: Any
) -> dict[str, Any]:
    """Closed polygon through ``points``."""
    return line(LineType.LINE_LOOP, points, col, **kw)


def line_list(
    points: Iterable[Vec3], col: Mapping[str, float] | Sequence[float], **kw: Any
) -> dict[str, Any]:
    """Independent segments p0-p1, p2-p3, ... (formation edges)."""
    return line(LineType.LINE_LIST, points, col, **kw)


def circle(
    center: Vec3,
    radius: float,
    col: Mapping[str, float] | Sequence[float],
    *,
    segments: int = 48,
    **kw: Any,
) -> dict[str, Any]:
    """A ``LINE_LOOP`` circle of ``radius`` around ``center`` in the xy plane."""
    if segments < 3:
        raise ValueError("a circle needs at least 3 segments")
    cx, cy, cz = _xyz(center)
    r = float(radius)
    pts = [
        (
            cx + r * math.cos(2 * math.pi * k / segments),
            cy + r * math.sin(2 * math.pi * k / segments),
            cz,
        )
        for k in range(segments)
    ]
    return line_loop(pts, col, **kw)


def text(
    position: Vec3,
    label: str,
    col: Mapping[str, float] | Sequence[float] = (1.0, 1.0, 1.0, 1.0),
    *,
    font_size: float = 14.0,
    billboard: bool = True,
    scale_invariant: bool = True,
) -> dict[str, Any]:
    """``foxglove.TextPrimitive``; by default a camera-facing label of ``font_size`` pixels."""
    return {
        "pose": pose(position),
        "billboard": bool(billboard),
        "font_size": float(font_size),
        "scale_invariant": bool(scale_invariant),
        "color": _as_color(col),
        "text": str(label),
    }


# --------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------


def deletion(t: float, id: str | None = None) -> dict[str, Any]:
    """``foxglove.SceneEntityDeletion``: entity ``id`` if given, else ALL entities of the topic."""
    kind = DeletionType.ALL if id is None else DeletionType.MATCHING_ID
    return {"timestamp": timestamp(t), "type": int(kind), "id": "" if id is None else str(id)}


def scene_entity(
    id: str,
    frame_id: str,
    t: float,
    *,
    spheres: Iterable[dict] = (),
    cubes: Iterable[dict] = (),
    arrows: Iterable[dict] = (),
    lines: Iterable[dict] = (),
    texts: Iterable[dict] = (),
    cylinders: Iterable[dict] = (),
    triangles: Iterable[dict] = (),
    models: Iterable[dict] = (),
    lifetime: float | None = None,
    frame_locked: bool = False,
    metadata: Mapping[str, Any] | Iterable[tuple[str, Any]] = (),
) -> dict[str, Any]:
    """``foxglove.SceneEntity`` at sim time ``t`` seconds.

    ``lifetime`` is seconds after ``t`` at which Foxglove removes the entity
    (``None``/0: until replaced).  ``metadata`` is a mapping or (key, value) pairs.
    """
    items = metadata.items() if isinstance(metadata, Mapping) else metadata
    md = [key_value(k, v) for k, v in items]
    if len({kv["key"] for kv in md}) != len(md):
        raise ValueError("metadata keys must be unique")
    return {
        "timestamp": timestamp(t),
        "frame_id": str(frame_id),
        "id": str(id),
        "lifetime": duration(lifetime or 0.0),
        "frame_locked": bool(frame_locked),
        "metadata": md,
        "arrows": list(arrows),
        "cubes": list(cubes),
        "spheres": list(spheres),
        "cylinders": list(cylinders),
        "lines": list(lines),
        "triangles": list(triangles),
        "texts": list(texts),
        "models": list(models),
    }


def scene_update(entities: Iterable[dict] = (), deletions: Iterable[dict] = ()) -> dict[str, Any]:
    """``foxglove.SceneUpdate``; Foxglove applies deletions before entities."""
    return {"deletions": list(deletions), "entities": list(entities)}


def frame_transform(
    parent: str,
    child: str,
    t: float,
    translation: Vec3 = (0.0, 0.0, 0.0),
    rotation_quat: Quat | Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """``foxglove.FrameTransform``: pose of ``child`` in ``parent`` at sim time ``t``."""
    return {
        "timestamp": timestamp(t),
        "parent_frame_id": str(parent),
        "child_frame_id": str(child),
        "translation": vector3(*_xyz(translation)),
        "rotation": _as_quat(rotation_quat),
    }


def frame_transforms(transforms: Iterable[dict]) -> dict[str, Any]:
    """``foxglove.FrameTransforms`` from :func:`frame_transform` dicts."""
    return {"transforms": list(transforms)}


def log(
    t: float, level: LogLevel | int | str, message: str, name: str, file: str = "", line: int = 0
) -> dict[str, Any]:
    """``foxglove.Log``; ``level`` is a :class:`LogLevel`, its value or its name ("INFO")."""
    if isinstance(level, str):
        lvl = LogLevel[level.upper()]
    else:
        lvl = LogLevel(int(level))
    line = int(line)
    if line < 0:
        raise ValueError("line must be >= 0")
    return {
        "timestamp": timestamp(t),
        "level": int(lvl),
        "message": str(message),
        "name": str(name),
        "file": str(file),
        "line": line,
    }

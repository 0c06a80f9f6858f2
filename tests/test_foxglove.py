"""Tests for ground_station.foxglove: builder output conforms to the Foxglove schemas.

Every builder's output validates (jsonschema, draft 2020-12) against the
schema of its message type in ``SCHEMAS``; malformed messages are rejected;
time conversion and geometry helpers compute the right numbers; messages
logged through McapLog validate against the schema stored in the file.  No
PyPI package ships Foxglove's JSON schemas, so the schemas themselves are
checked field by field against Foxglove's published protobuf definitions
(``foxglove-schemas-protobuf``) when that package is installed.
"""

from __future__ import annotations

import copy
import json
import math

import jsonschema
import pytest
from mcap.reader import make_reader

from ground_station import foxglove as fg
from ground_station.mcap_log import McapLog

V = jsonschema.Draft202012Validator


def _validator(name):
    return V(fg.SCHEMAS[name])


def _valid(name, msg):
    _validator(name).validate(msg)
    # and it survives the JSON encoding actually written to the file
    _validator(name).validate(json.loads(fg.encode(msg)))


RED = fg.color(1, 0, 0, 1)


def _rich_entity(t=12.25):
    return fg.scene_entity(
        "robot/r1",
        "world",
        t,
        spheres=[fg.sphere((1.0, 2.0, 0.0), 0.4, RED), fg.sphere((0, 0), (1, 2, 3), (0, 1, 0))],
        cubes=[fg.cube((3, 4, 0.5), (1, 1, 1), (0.2, 0.2, 0.2, 0.5), yaw=0.3)],
        arrows=[fg.arrow((1, 2), math.pi / 2, 1.0, (0, 0, 1))],
        lines=[
            fg.line_strip([(0, 0), (1, 1), (2, 1.5)], (1, 1, 0), thickness=0.02),
            fg.line_list(
                [(0, 0), (1, 0), (1, 0), (1, 1)],
                (1, 1, 1, 0.3),
                colors=[(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)],
            ),
            fg.circle((5, 5), 2.0, (0, 1, 1, 0.6), segments=24, scale_invariant=True, thickness=2),
            fg.line(fg.LineType.LINE_STRIP, [(0, 0, 0), (1, 0, 0)], RED, indices=[1, 0]),
        ],
        texts=[fg.text((1, 2, 0.5), "r1 (seek)", font_size=12)],
        cylinders=[
            fg.disc((5, 5, 0), 2.0, (0, 1, 1, 0.2)),
            fg.cylinder((0, 0, 0.5), (1, 1, 1), RED, top_scale=0.0),
        ],
        lifetime=0.75,
        frame_locked=True,
        metadata={"mode": "seek", "battery": 0.8},
    )


# ----------------------------------------------------------------- schemas


def test_schemas_are_valid_draft_2020_12_and_bytes_match():
    assert set(fg.SCHEMAS) >= {fg.SCENE_UPDATE, fg.FRAME_TRANSFORMS, fg.FRAME_TRANSFORM, fg.LOG}
    for name, schema in fg.SCHEMAS.items():
        V.check_schema(schema)
        assert schema["title"] == name
        assert json.loads(fg.schema_bytes(name)) == schema
        assert "$ref" not in fg.schema_bytes(name).decode()  # self-contained for Foxglove
    with pytest.raises(KeyError):
        fg.schema_bytes("foxglove.Nope")
    args = fg.channel_args(fg.LOG)
    assert args == {
        "message_encoding": "json",
        "schema_name": "foxglove.Log",
        "schema_encoding": "jsonschema",
        "schema_data": fg.schema_bytes(fg.LOG),
    }
    s = fg.schema(fg.LOG)
    s["title"] = "changed"
    assert fg.SCHEMAS[fg.LOG]["title"] == "foxglove.Log"


# ---------------------------------------------------------------- builders


def test_scene_update_builders_validate():
    ent = _rich_entity()
    upd = fg.scene_update(
        [ent, fg.scene_entity("empty", "world", 0.0)],
        deletions=[fg.deletion(1.0), fg.deletion(2.5, id="robot/r2")],
    )
    _valid(fg.SCENE_UPDATE, upd)
    _valid(fg.SCENE_UPDATE, fg.scene_update())
    assert set(ent) == {
        "timestamp",
        "frame_id",
        "id",
        "lifetime",
        "frame_locked",
        "metadata",
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    }
    assert ent["lifetime"] == {"sec": 0, "nsec": 750_000_000}
    assert ent["metadata"] == [{"key": "mode", "value": "seek"}, {"key": "battery", "value": "0.8"}]
    assert upd["deletions"][0]["type"] == fg.DeletionType.ALL and upd["deletions"][0]["id"] == ""
    assert upd["deletions"][1]["type"] == fg.DeletionType.MATCHING_ID
    assert [ln["type"] for ln in ent["lines"]] == [0, 2, 1, 0]


def test_frame_transform_builders_validate():
    a = fg.frame_transform("world", "r1", 3.5, (1, 2, 0), fg.quat_from_yaw(0.5))
    b = fg.frame_transform("world", "r2", 3.5)
    _valid(fg.FRAME_TRANSFORM, a)
    _valid(fg.FRAME_TRANSFORMS, fg.frame_transforms([a, b]))
    assert b["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert a["translation"] == {"x": 1.0, "y": 2.0, "z": 0.0}


@pytest.mark.parametrize(
    "level,expect", [("INFO", 2), ("warning", 3), (fg.LogLevel.FATAL, 5), (1, 1), (0, 0)]
)
def test_log_builder_validates(level, expect):
    m = fg.log(7.0, level, "source found", "ground_station", file="gs.py", line=42)
    _valid(fg.LOG, m)
    assert m["level"] == expect and m["timestamp"] == {"sec": 7, "nsec": 0}


def test_log_builder_rejects_bad_levels():
    with pytest.raises(KeyError):
        fg.log(0, "LOUD", "m", "n")
    with pytest.raises(ValueError):
        fg.log(0, 6, "m", "n")
    with pytest.raises(ValueError):
        fg.log(0, 2, "m", "n", line=-1)


def test_numpy_inputs_become_json_numbers():
    import numpy as np

    ent = fg.scene_entity(
        "n",
        "world",
        np.float64(1.5),
        spheres=[fg.sphere(np.array([1.0, 2.0, 3.0], dtype=np.float32), np.float32(0.5), RED)],
        lines=[fg.line_strip(np.zeros((3, 2)), RED)],
    )
    _valid(fg.SCENE_UPDATE, fg.scene_update([ent]))
    assert type(ent["spheres"][0]["size"]["x"]) is float


# -------------------------------------------------------- malformed input


def _good_update():
    return fg.scene_update([_rich_entity()], [fg.deletion(1.0, "x")])


def _mutations():
    def drop(key_path):
        def f(m):
            *head, last = key_path
            obj = m
            for k in head:
                obj = obj[k]
            del obj[last]

        return f

    def setv(key_path, value):
        def f(m):
            *head, last = key_path
            obj = m
            for k in head:
                obj = obj[k]
            obj[last] = value

        return f

    e = ("entities", 0)
    return {
        "entity missing frame_id": drop(e + ("frame_id",)),
        "entity missing models": drop(e + ("models",)),
        "update missing deletions": drop(("deletions",)),
        "nsec too large": setv(e + ("timestamp", "nsec"), 1_000_000_000),
        "negative timestamp sec": setv(e + ("timestamp", "sec"), -1),
        "float nsec": setv(e + ("timestamp", "nsec"), 0.5),
        "negative lifetime nsec": setv(e + ("lifetime", "nsec"), -1),
        "color missing alpha": drop(e + ("spheres", 0, "color", "a")),
        "string size": setv(e + ("spheres", 0, "size", "x"), "big"),
        "line type 3": setv(e + ("lines", 0, "type"), 3),
        "negative index": setv(e + ("lines", 3, "indices", 0), -2),
        "pose missing orientation": drop(e + ("arrows", 0, "pose", "orientation")),
        "quaternion missing w": drop(e + ("cubes", 0, "pose", "orientation", "w")),
        "cylinder missing top_scale": drop(e + ("cylinders", 0, "top_scale")),
        "text not a string": setv(e + ("texts", 0, "text"), 5),
        "frame_locked not bool": setv(e + ("frame_locked",), 1),
        "metadata value not str": setv(e + ("metadata", 0, "value"), 3),
        "deletion type 2": setv(("deletions", 0, "type"), 2),
        "entities not an array": setv(("entities",), {}),
    }


@pytest.mark.parametrize("name", list(_mutations()))
def test_malformed_scene_update_is_rejected(name):
    msg = copy.deepcopy(_good_update())
    _validator(fg.SCENE_UPDATE).validate(msg)
    _mutations()[name](msg)
    assert not _validator(fg.SCENE_UPDATE).is_valid(msg), name


@pytest.mark.parametrize(
    "mutate",
    [
        lambda m: m.pop("file"),
        lambda m: m.update(level=6),
        lambda m: m.update(level="INFO"),
        lambda m: m.update(line=-3),
        lambda m: m.update(line=1.5),
        lambda m: m["timestamp"].update(nsec=2_000_000_000),
    ],
)
def test_malformed_log_is_rejected(mutate):
    m = fg.log(1.0, "INFO", "x", "n")
    mutate(m)
    assert not _validator(fg.LOG).is_valid(m)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda m: m["transforms"][0].pop("child_frame_id"),
        lambda m: m["transforms"][0]["rotation"].pop("w"),
        lambda m: m["transforms"][0]["translation"].update(x=None),
        lambda m: m.update(transforms={}),
        lambda m: m.pop("transforms"),
    ],
)
def test_malformed_frame_transforms_are_rejected(mutate):
    m = fg.frame_transforms([fg.frame_transform("world", "r1", 0.5, (1, 0, 0))])
    mutate(m)
    assert not _validator(fg.FRAME_TRANSFORMS).is_valid(m)


# --------------------------------------------------------- numbers/geometry


@pytest.mark.parametrize(
    "t,expect",
    [
        (0.0, (0, 0)),
        (1.5, (1, 500_000_000)),
        (12.000000001, (12, 1)),
        (0.9999999999, (1, 0)),
        (1e9 + 0.25, (1_000_000_000, 250_000_000)),
    ],
)
def test_timestamp_conversion(t, expect):
    assert fg.timestamp(t) == {"sec": expect[0], "nsec": expect[1]}


def test_time_helpers_edge_cases():
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            fg.timestamp(bad)
    assert fg.timestamp_ns(3_000_000_007) == {"sec": 3, "nsec": 7}
    with pytest.raises(ValueError):
        fg.timestamp_ns(-1)
    assert fg.duration(-0.25) == {"sec": -1, "nsec": 750_000_000}
    assert fg.duration(2.0) == {"sec": 2, "nsec": 0}
    with pytest.raises(ValueError):
        fg.encode({"x": float("nan")})


def _rotate(q, v):
    # v' = q v q*, for unit q = (x, y, z, w)
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    vx, vy, vz = v
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


@pytest.mark.parametrize("yaw", [0.0, 0.7, math.pi / 2, -2.5, math.pi])
def test_arrow_points_along_heading(yaw):
    a = fg.arrow((1, 2), yaw, 2.0, RED)
    q = a["pose"]["orientation"]
    assert math.isclose(sum(q[k] ** 2 for k in "xyzw"), 1.0)
    d = _rotate(q, (1.0, 0.0, 0.0))
    assert d[0] == pytest.approx(math.cos(yaw), abs=1e-12)
    assert d[1] == pytest.approx(math.sin(yaw), abs=1e-12)
    assert d[2] == pytest.approx(0.0, abs=1e-12)
    assert a["shaft_length"] + a["head_length"] == pytest.approx(2.0)
    assert a["head_diameter"] > a["shaft_diameter"] > 0


def test_circle_and_disc_geometry():
    c = fg.circle((1.0, -2.0, 0.1), 3.0, RED, segments=30)
    assert c["type"] == fg.LineType.LINE_LOOP and len(c["points"]) == 30
    for p in c["points"]:
        assert math.hypot(p["x"] - 1.0, p["y"] + 2.0) == pytest.approx(3.0)
        assert p["z"] == pytest.approx(0.1)
    d = fg.disc((1, 2), 3.0, RED, thickness=0.02)
    assert d["size"] == {"x": 6.0, "y": 6.0, "z": 0.02}
    assert d["bottom_scale"] == d["top_scale"] == 1.0
    with pytest.raises(ValueError):
        fg.circle((0, 0), 1.0, RED, segments=2)
    with pytest.raises(ValueError):
        fg.line_strip([(0, 0), (1, 1)], RED, colors=[RED])  # per-point colours must match points
    with pytest.raises(ValueError):
        fg.scene_entity("e", "w", 0, metadata=[("k", "1"), ("k", "2")])  # keys must be unique


# ------------------------------------------------------------- end to end


def test_logged_messages_validate_against_schema_in_file(tmp_path):
    path = tmp_path / "viz.mcap"
    with McapLog(path) as log:
        log.channel("/scene", **fg.channel_args(fg.SCENE_UPDATE))
        log.channel("/scene_trails", **fg.channel_args(fg.SCENE_UPDATE))
        log.channel("/tf", **fg.channel_args(fg.FRAME_TRANSFORMS))
        log.channel("/log", **fg.channel_args(fg.LOG))
        for k in range(20):
            t = 0.1 * k
            tns = round(t * 1e9)
            log.write_json("/scene", tns, fg.scene_update([_rich_entity(t)]))
            log.write_json(
                "/scene_trails",
                tns,
                fg.scene_update(
                    [
                        fg.scene_entity(
                            "trail", "world", t, lines=[fg.line_strip([(0, 0), (t, t)], RED)]
                        )
                    ]
                ),
            )
            log.write_json(
                "/tf", tns, fg.frame_transforms([fg.frame_transform("world", "r1", t, (t, 0, 0))])
            )
            log.write_json("/log", tns, fg.log(t, "INFO", f"step {k}", "gs"))
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        assert sorted(s.name for s in summary.schemas.values()) == [
            fg.FRAME_TRANSFORMS,
            fg.LOG,
            fg.SCENE_UPDATE,
        ]
        n = 0
        for schema, channel, msg in r.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            V(json.loads(schema.data)).validate(json.loads(msg.data))
            n += 1
    assert n == 80


# ------------------------------------- cross-check with Foxglove's own definitions

_PROTO_MODULES = {
    fg.SCENE_UPDATE: ("SceneUpdate_pb2", "SceneUpdate"),
    fg.FRAME_TRANSFORMS: ("FrameTransforms_pb2", "FrameTransforms"),
    fg.FRAME_TRANSFORM: ("FrameTransform_pb2", "FrameTransform"),
    fg.LOG: ("Log_pb2", "Log"),
}


def _is_repeated(field):
    if hasattr(field, "is_repeated"):
        return field.is_repeated
    return field.label == field.LABEL_REPEATED


def _compare(js, desc, where):
    """Assert that JSON schema ``js`` describes protobuf message ``desc`` the way Foxglove maps it."""
    from google.protobuf.descriptor import FieldDescriptor as fd

    assert js["type"] == "object", where
    assert js.get("title") == desc.full_name, where
    fields = {f.name: f for f in desc.fields}
    assert set(js["properties"]) == set(fields), where
    assert set(js["required"]) == set(fields), where  # Foxglove's JSON schemas require every field
    for name, f in fields.items():
        p = js["properties"][name]
        w = f"{where}.{name}"
        if _is_repeated(f):
            assert p["type"] == "array", w
            p = p["items"]
        t = f.type
        if t == fd.TYPE_MESSAGE:
            mname = f.message_type.full_name
            if mname in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                assert p["title"] == ("time" if mname.endswith("Timestamp") else "duration"), w
                assert set(p["properties"]) == {"sec", "nsec"}, w
                assert p["properties"]["nsec"] == {
                    "type": "integer",
                    "minimum": 0,
                    "maximum": 999_999_999,
                }, w
                assert p["properties"]["sec"].get("minimum") == (
                    0 if mname.endswith("Timestamp") else None
                ), w
            else:
                _compare(p, f.message_type, w)
        elif t == fd.TYPE_ENUM:
            assert [(o["title"], o["const"]) for o in p["oneOf"]] == [
                (v.name, v.number) for v in f.enum_type.values
            ], w
        elif t in (fd.TYPE_DOUBLE, fd.TYPE_FLOAT):
            assert p["type"] == "number", w
        elif t in (fd.TYPE_UINT32, fd.TYPE_FIXED32, fd.TYPE_UINT64, fd.TYPE_FIXED64):
            assert p["type"] == "integer" and p.get("minimum") == 0, w
        elif t in (fd.TYPE_INT32, fd.TYPE_INT64, fd.TYPE_SINT32, fd.TYPE_SINT64):
            assert p["type"] == "integer" and "minimum" not in p, w
        elif t == fd.TYPE_BOOL:
            assert p["type"] == "boolean", w
        elif t == fd.TYPE_STRING:
            assert p["type"] == "string", w
        elif t == fd.TYPE_BYTES:
            assert p["type"] == "string" and p.get("contentEncoding") == "base64", w
        else:  # pragma: no cover
            pytest.fail(f"{w}: unexpected protobuf type {t}")


@pytest.mark.parametrize("name", list(_PROTO_MODULES))
def test_schema_matches_foxglove_published_definition(name):
    import importlib

    mod_name, cls = _PROTO_MODULES[name]
    mod = importlib.import_module(f"foxglove_schemas_protobuf.{mod_name}")
    _compare(fg.SCHEMAS[name], getattr(mod, cls).DESCRIPTOR, name)

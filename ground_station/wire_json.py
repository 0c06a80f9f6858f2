"""The wire messages as Foxglove reads them: JSON, with a JSON Schema made from the wire contract.

Foxglove decodes JSON, Protobuf, FlatBuffers, ROS and OMG IDL, not MessagePack, so the log keeps
each accepted wire message as the JSON of its decoded :mod:`soundseek.core.wire` Struct
(``msgspec.json.encode``), on a ``json`` channel whose ``jsonschema`` schema is
``msgspec.json.schema`` of the same Struct (:func:`schema`), adapted in three ways:

* the schema is self-contained (no ``$ref``), every enum says its ``type``, a tuple of one item
  type is an ``array`` with ``items`` and a fixed length, and ``sender`` is the one type its key
  allows (``"world"`` on the world's keys, the agent's id on an agent's: ``wire.decode_on_key``);
* a field that Foxglove's schema reader cannot type (a union with null, a list of rows, a map) is
  validated under ``patternProperties`` (``^name$``) instead of ``properties``: Foxglove then
  skips it when it lists the fields, and shows it as it is in the Raw Messages panel, while a
  JSON Schema validator checks it exactly as before;
* a float that the contract allows to be +inf (the step variance ``P`` right after a reset, items
  of a final ``state``) is JSON's ``null`` (msgspec's encoding of ±inf); a required scalar one
  (``status.P``) is left out of the object instead, so that it stays a plottable number
  (Foxglove draws a gap).

:func:`encode` writes a message, :func:`to_struct` reads one back into its Struct (what
``soundseek plot``, ``inspect`` and the replay read), and ``wire.pack(to_struct(...))`` gives
back the MessagePack bytes. Messages whose bytes are not that encoding (a sender that wrote an
int where a float is declared, fields in another order) are kept verbatim on ``/wire/verbatim``
at ``--log full``; rejected messages, whose bytes decode to no Struct, on ``/wire/rejected`` at
every level (:data:`VERBATIM_SCHEMA`).
"""

from __future__ import annotations

import json
import math

import msgspec
import msgspec.inspect as mi

from soundseek.core import wire

#: schema name of wire kind ``k``: ``soundseek.wire.<Struct name>``
SCHEMA_PREFIX = "soundseek.wire."

_FOXGLOVE_SCALARS = {"boolean", "string", "number", "integer"}
_json_encode = msgspec.json.Encoder().encode


def _inline(node, defs):
    if isinstance(node, dict):
        if "$ref" in node:
            return _inline(defs[node["$ref"].rsplit("/", 1)[1]], defs)
        return {k: _inline(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def _typed(node):
    """``node`` with a ``type`` on every enum and homogeneous tuples as ``items`` arrays."""
    if isinstance(node, list):
        return [_typed(v) for v in node]
    if not isinstance(node, dict):
        return node
    node = {k: _typed(v) for k, v in node.items()}
    if "enum" in node and "type" not in node:
        kinds = {type(v) for v in node["enum"]}
        if kinds == {str}:
            node["type"] = "string"
        elif kinds == {int}:
            node["type"] = "integer"
    items = node.get("prefixItems")
    if items is not None and node.get("items") is False and all(i == items[0] for i in items):
        del node["prefixItems"]
        node["items"] = items[0]
    return node


def foxglove_types(prop: dict) -> bool:
    """Whether Foxglove's JSON Schema reader can type the property ``prop`` (it takes one
    ``type`` per field: a scalar, an object with ``properties``, or an array of scalars or of
    such objects; see ``parseJsonSchema`` of Foxglove's ``mcap-support``)."""
    t = prop.get("type")
    if not isinstance(t, str):
        return False
    if t in _FOXGLOVE_SCALARS:
        return True
    if t == "object":
        return isinstance(prop.get("properties"), dict) and all(
            isinstance(p, dict) and foxglove_types(p) for p in prop["properties"].values()
        )
    if t == "array":
        item = prop.get("items")
        return isinstance(item, dict) and item.get("type") != "array" and foxglove_types(item)
    return False


def _unbounded_floats(cls) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(required float fields that admit +inf, list-of-float fields whose items admit it)."""

    def inf_float(t) -> bool:
        if isinstance(t, mi.Metadata):
            t = t.type
        return isinstance(t, mi.FloatType) and t.le is None and t.lt is None

    scalars, lists = [], []
    for f in mi.type_info(cls).fields:
        t = f.type.type if isinstance(f.type, mi.Metadata) else f.type
        if inf_float(t):
            if not f.required:
                raise TypeError(f"{cls.__name__}.{f.name}: an optional field admitting +inf")
            scalars.append(f.name)
        elif isinstance(t, mi.ListType) and inf_float(t.item_type):
            lists.append(f.name)
    return tuple(scalars), tuple(lists)


def _build_schema(kind: str) -> dict:
    cls = wire.SCHEMAS[kind]
    raw = msgspec.json.schema(cls)
    body = _typed(_inline(raw["$defs"][cls.__name__], raw["$defs"]))
    props = body["properties"]
    props["sender"] = (
        {"type": "string", "enum": ["world"]}
        if kind in wire._WORLD_KINDS
        else {"type": "integer", "minimum": 0, "maximum": wire.MAX_AGENTS - 1}
    )
    scalars, lists = _unbounded_floats(cls)
    required = list(body["required"])
    for name in scalars:  # left out while +inf
        props[name] = dict(props[name], description="absent while +inf")
        required.remove(name)
    for name in lists:
        item = props[name]["items"]
        props[name]["items"] = {"type": ["number", "null"], "minimum": item.get("minimum", 0.0)}
        props[name]["description"] = "null: +inf"
    typed = {k: v for k, v in props.items() if foxglove_types(v)}
    other = {f"^{k}$": v for k, v in props.items() if k not in typed}
    out = {
        "title": SCHEMA_PREFIX + cls.__name__,
        "description": body.get("description", ""),
        "type": "object",
        "properties": typed,
        "required": required,
        "additionalProperties": False,
    }
    if other:
        out["patternProperties"] = other
    return out


#: kind -> its JSON Schema (a dict)
SCHEMAS = {kind: _build_schema(kind) for kind in wire.SCHEMAS}
_OMIT_INF = {kind: _unbounded_floats(cls)[0] for kind, cls in wire.SCHEMAS.items()}
_INF_LISTS = {kind: _unbounded_floats(cls)[1] for kind, cls in wire.SCHEMAS.items()}
_OMIT_BYTES = {kind: tuple(f',"{n}":null'.encode() for n in v) for kind, v in _OMIT_INF.items()}


def schema_name(kind: str) -> str:
    return SCHEMAS[kind]["title"]


def channel_args(kind: str) -> dict:
    """The :meth:`McapLog.channel` keywords of a channel of wire kind ``kind``."""
    return {
        "message_encoding": "json",
        "schema_name": schema_name(kind),
        "schema_encoding": "jsonschema",
        "schema_data": json.dumps(SCHEMAS[kind], separators=(",", ":")).encode(),
    }


def encode(msg: wire.Message) -> bytes:
    """The JSON of a decoded message (see the module doc)."""
    data = _json_encode(msg)
    omit = _OMIT_BYTES[msg.kind]
    if omit:
        for name, text in zip(_OMIT_INF[msg.kind], omit):
            if getattr(msg, name) == math.inf:
                data = data.replace(text, b"", 1)
    return data


def encoder(kind: str):
    """:func:`encode` for messages of ``kind`` only: msgspec's encoder itself where nothing is
    left out (the per-period kinds), else :func:`encode`."""
    return encode if _OMIT_BYTES[kind] else _json_encode


def to_struct(kind: str, data: bytes) -> wire.Message:
    """The Struct a message of :func:`encode` came from (ValueError if it is not one)."""
    doc = json.loads(data)
    if not isinstance(doc, dict):
        raise ValueError("not a JSON object")
    for name in _OMIT_INF[kind]:
        doc.setdefault(name, math.inf)
    for name in _INF_LISTS[kind]:
        if isinstance(doc.get(name), list):
            doc[name] = [math.inf if x is None else x for x in doc[name]]
    try:
        return msgspec.convert(doc, wire.SCHEMAS[kind])
    except msgspec.ValidationError as exc:
        raise ValueError(str(exc)) from None


def kind_of_schema(name: str) -> str | None:
    """The wire kind whose schema is named ``name`` (None: not a wire schema)."""
    return _KIND_OF.get(name)


_KIND_OF = {s["title"]: kind for kind, s in SCHEMAS.items()}

#: the channels of exact bytes
VERBATIM, REJECTED = "/wire/verbatim", "/wire/rejected"
#: rejected messages whose bytes the log keeps (then they are only counted and summed up on /log)
REJECTED_KEPT = 1000
REJECTED_BYTES = 64 * 1024  #: of each rejected message's bytes, at most this many are kept

#: a message on those channels: its topic, why it is there and its bytes
VERBATIM_SCHEMA = {
    "title": "soundseek.WireBytes",
    "description": "a wire message's exact bytes (MessagePack), base64",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "the ground station's latest sim time [s]"},
        "topic": {"type": "string"},
        "reason": {"type": "string"},
        "size": {"type": "integer", "minimum": 0},
        "payload": {"type": "string", "contentEncoding": "base64"},
        "kept": {"type": "integer", "minimum": 0, "description": "bytes of payload kept"},
    },
    "required": ["t", "topic", "reason", "size", "payload", "kept"],
    "additionalProperties": False,
}


def verbatim_channel_args() -> dict:
    return {
        "message_encoding": "json",
        "schema_name": VERBATIM_SCHEMA["title"],
        "schema_encoding": "jsonschema",
        "schema_data": json.dumps(VERBATIM_SCHEMA, separators=(",", ":")).encode(),
    }


# ---------------------------------------------------------------- the reference (docs/channels.md)
#: log topic (relative to the run prefix) of each logged wire kind, and what its name stands for
_TOPICS = {
    "sense": "/world/sense/<i>",
    "cmd": "/agent/<i>/cmd",
    "reading": "/formation/reading/<i>",
    "status": "/agent/<i>/status",
    "map": "/map/areas/<i>",
    "world_state": "/world/state",
    "world_end": "/world/end",
    "control": "/world/control",
    "final": "/agent/<i>/final",
    "lost": "/agent/<i>/lost",
    "log": "/world/log",
}


def _levels_keeping(kind: str) -> str:
    from ground_station import log_levels

    return ", ".join(f"`{lv}`" for lv in log_levels.LEVELS if kind not in log_levels.LEFT_OUT[lv])


def reference() -> str:
    """Every wire channel of the log in Markdown (``docs/channels.md``), from :data:`SCHEMAS`."""
    out = [
        "# The log's wire channels",
        "",
        "Generated from `ground_station/wire_json.py` by `python -m ground_station.wire_json > "
        "docs/channels.md` (a test checks it is current). The derived channels (`/scene`, "
        "`/tf`, `/log`, `/plot/*`, `/summary`) are in [log.md](log.md#channels); the fields' "
        "types and bounds in [wire.md](wire.md).",
        "",
        "Each channel is `json` with a `jsonschema` schema: the JSON of the message the ground "
        "station accepted, as msgspec encodes its Struct. *Plottable* fields are the ones "
        "Foxglove's schema reader types (Plot panel paths such as `/agent/0/status.K`, "
        "`/agent/0/cmd.u[0]`); the others (lists of rows, maps, numbers that may be null) are "
        "validated by the schema too and shown as they are in the Raw Messages panel. A "
        "`<i>` is an agent's id, 0 … N−1.",
        "",
        "| topic | schema | levels | content | plottable fields | other fields |",
        "|---|---|---|---|---|---|",
    ]
    for kind, topic in _TOPICS.items():
        s = SCHEMAS[kind]
        head = {"kind", "v", "sender", "seq", "t"}
        typed = [f"`{k}`" for k in s["properties"] if k not in head]
        other = [f"`{k[1:-1]}`" for k in s.get("patternProperties", {})]
        doc = " ".join(wire.SCHEMAS[kind].__doc__.split())
        out.append(
            f"| `{topic}` | `{s['title']}` | {_levels_keeping(kind)} | {doc} | "
            f"{', '.join(typed) or '—'} | {', '.join(other) or '—'} |"
        )
    out += [
        "",
        "Every message also has `kind`, `v` (the protocol version), `sender`, `seq` (its "
        "sender's count on its key, from 1) and `t` (sim time, s), all plottable. "
        "`/agent/<i>/status.P` is left out while it is +inf (right after a reset: a gap in a "
        "plot); a +inf in `/agent/<i>/final.state` is `null`.",
        "",
        "With audio sensing, `/world/sense/<i>` (at `full`) keeps its microphone frames "
        "(`audio`) only for the agents named by the ground station's `--keep-audio` (a plan's "
        "`keep_audio`); every other sense is logged as the message less its `audio` field. An "
        "explorer's `/agent/<i>/cmd` carries its front end's `doa` [rad] and `step` [m] from "
        "every frame, and `listening` (whether its estimator took them); the station plots "
        "each beside the true bearing on "
        "`/plot/doa<i>` ([log.md](log.md#channels), [audio.md](audio.md)).",
        "",
        "## Exact bytes",
        "",
        "| topic | schema | levels | content |",
        "|---|---|---|---|",
        f"| `{REJECTED}` | `{VERBATIM_SCHEMA['title']}` | all | a message the ground station "
        "refused: `topic`, `reason` (the wire contract's), `size`, `payload` (base64, its "
        f"first {REJECTED_BYTES // 1024} KiB: `kept` bytes), `t` (the latest sim time then); "
        f"the first {REJECTED_KEPT} of a run, the rest only counted |",
        f"| `{VERBATIM}` | `{VERBATIM_SCHEMA['title']}` | `full` | a valid message whose "
        "bytes are not msgspec's encoding of its Struct (an int where a float is declared, "
        "fields in another order): its exact bytes; every other message of a full log is "
        "`wire.pack` of its JSON read back (`wire_json.to_struct`), byte for byte (but for the "
        "senses of an audio run logged without their frames) |",
    ]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(reference(), end="")

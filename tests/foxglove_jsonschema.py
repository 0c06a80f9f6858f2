"""What Foxglove makes of a channel's JSON Schema, rewritten in Python for the tests.

Foxglove lists a ``json`` channel's fields (for the Plot panel's paths, the Raw Messages panel's
types) from its ``jsonschema`` schema with ``parseJsonSchema`` of its ``mcap-support`` package
(foxglove/studio, packages/mcap-support/src/parseJsonSchema.ts; Lichtblick's is the same). A
schema it cannot read makes the whole channel fail to load. Its rules, as that function has them:

* the root, and every nested object, is ``"type": "object"`` and its fields are ``properties``
  (``patternProperties``, ``required``, bounds and the like are not read);
* a field with ``oneOf`` is an enum whose alternatives all have a numeric ``const``;
* otherwise a field's ``type`` is one string: ``boolean``, ``string`` (``contentEncoding``
  absent or ``base64``: bytes), ``number``, ``integer``, ``object`` (nested), or ``array``
  whose ``items`` has one ``type`` of ``boolean``, ``string`` (no ``contentEncoding``),
  ``number``, ``integer`` or ``object`` (an array of arrays is refused);
* anything else (a list of types such as ``["number", "null"]``, ``null``, no type) is an error.

:func:`datatypes` returns ``{type name: [(field, type, is_array), ...]}`` or raises
:class:`Unsupported` with the message Foxglove would show.
"""

from __future__ import annotations


class Unsupported(ValueError):
    """The schema is one Foxglove refuses (the text is Foxglove's)."""


def _path(keys: list[str]) -> str:
    return ".".join(keys)


def datatypes(schema: dict, root: str) -> dict:
    out: dict = {}

    def add(node: dict, name: str, keys: list[str]) -> None:
        if node.get("type") != "object":
            raise Unsupported(
                f'Expected "type": "object" for schema {name}, got {node.get("type")!r}'
            )
        fields = []
        for field, fs in (node.get("properties") or {}).items():
            here = keys + [field]
            if isinstance(fs.get("oneOf"), list):
                if all(isinstance(a.get("const"), (int, float)) for a in fs["oneOf"]):
                    fields.append((field, "uint32", False))
                    continue
                raise Unsupported(
                    f"Unsupported type for {_path(here)}: oneOf alternatives must have number values"
                )
            t = fs.get("type")
            if t == "boolean":
                fields.append((field, "bool", False))
            elif t == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append((field, "string", False))
                elif enc == "base64":
                    fields.append((field, "uint8", True))
                else:
                    raise Unsupported(f"Unsupported contentEncoding {enc!r} in {_path(here)}")
            elif t in ("number", "integer"):
                fields.append((field, "float64", False))
            elif t == "object":
                add(fs, f"{name}.{field}", here)
                fields.append((field, f"{name}.{field}", False))
            elif t == "array":
                item = fs.get("items")
                it = item.get("type") if isinstance(item, dict) else None
                if it == "boolean":
                    fields.append((field, "bool", True))
                elif it == "string":
                    if item.get("contentEncoding") is not None:
                        raise Unsupported(
                            f"Unsupported contentEncoding for array item {_path(here)}"
                        )
                    fields.append((field, "string", True))
                elif it in ("number", "integer"):
                    fields.append((field, "float64", True))
                elif it == "object":
                    add(item, f"{name}.{field}", here)
                    fields.append((field, f"{name}.{field}", True))
                else:
                    raise Unsupported(f"Unsupported type {it!r} for array item {_path(here)}")
            else:
                raise Unsupported(f"Unsupported type {t!r} for {_path(here)}")
        out[name] = fields

    add(schema, root, [])
    return out

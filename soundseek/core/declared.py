"""Input files declared as msgspec Structs: decoding, and one error format for every bad input.

The scenario, faults and plan files are each declared once as bounded ``msgspec.Struct``
types (:mod:`soundseek.core.params`, :mod:`soundseek.core.faults`, :mod:`soundseek.runtime.orchestration.plan`);
msgspec validates while it decodes. A problem is then said in one line, the same way for every
kind of file::

    FILE: KEY.PATH must be ALLOWED, got VALUE

where the key path is written as in the file (``multi.n_targets``, ``link[0].loss``,
``hosts.base.restart``) and ALLOWED comes from the declaration's type and bounds (and its
``description``, when it says why). Each kind's cross-field rules (an agent id below
``n_agents``, a window inside the duration) raise :class:`InputError` with the same shape.
"""

from __future__ import annotations

import json
import math
import re
import sys
import types
import typing

import msgspec

#: the largest finite float: an upper bound that refuses inf (and NaN) and nothing else
FINITE = sys.float_info.max


class InputError(ValueError):
    """A bad input file or value: the message is one line, naming the file and the key."""


def toml_loads(text: str) -> dict:
    """Parse TOML (``tomllib``; ``tomli`` on Python 3.10) into plain data."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads(text)


def decode(data, kind, *, source: str, fmt: str = "toml"):
    """``data`` (a file's text or bytes, TOML or JSON) decoded into the Struct ``kind``; any
    problem is an :class:`InputError` naming ``source``."""
    module = msgspec.toml if fmt == "toml" else msgspec.json
    try:
        return module.decode(data, type=kind)
    except msgspec.ValidationError as exc:
        text = data.decode() if isinstance(data, bytes) else data
        raw = toml_loads(text) if fmt == "toml" else json.loads(text)
        raise InputError(explain(exc, kind, raw, source)) from None
    except msgspec.DecodeError as exc:
        raise InputError(f"cannot parse {source}: {exc}" if source else f"cannot parse: {exc}")


def convert(obj, kind, *, source: str = "", from_attributes: bool = False):
    """``obj`` (parsed data, or with ``from_attributes`` an object such as a dataclass) checked
    and converted into the Struct ``kind``; any problem is an :class:`InputError`."""
    try:
        return msgspec.convert(obj, kind, from_attributes=from_attributes)
    except msgspec.ValidationError as exc:
        raise InputError(explain(exc, kind, obj, source)) from None


def fail(source: str, path: str, message: str) -> InputError:
    """The error of a cross-field rule, in the shared format (raise what this returns)."""
    return InputError(_where(source, path) + message)


# ------------------------------------------------------------------ the one-line message
_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")


def explain(exc: msgspec.ValidationError, kind, doc, source: str = "") -> str:
    """msgspec's ``Expected `int` >= 1 - at `$.multi.n_agents``` as the project says it:
    ``FILE: multi.n_agents must be a positive integer, got 0``."""
    what, steps = _parse(exc)
    return _explain(what, steps, kind, doc, source)


def _parse(exc: msgspec.ValidationError) -> tuple:
    m = _AT.match(str(exc))
    steps = [s[0] or (... if s[1] == "..." else int(s[1])) for s in _STEP.findall(m["path"] or "")]
    return m["what"], steps


def _explain(what: str, steps: list, kind, doc, source: str) -> str:
    if ... in steps:  # msgspec does not say which key of a table of tables: find it
        i = steps.index(...)
        found, table = _value_at(doc, steps[:i])
        inner = _type_at(kind, steps[:i] + ["?"])
        for key, value in table.items() if found and isinstance(table, dict) else ():
            try:
                msgspec.convert(value, inner)
            except msgspec.ValidationError as exc:
                what2, steps2 = _parse(exc)
                return _explain(what2, steps[:i] + [str(key)] + steps2, kind, doc, source)
        steps = steps[:i]
    path = _path(steps)
    unknown = re.match(r"Object contains unknown field `(.*)`", what)
    if unknown:
        known = ", ".join(sorted(_field_names(_type_at(kind, steps))))
        return _where(source, path) + f"unknown key {unknown[1]!r} (known: {known})"
    missing = re.match(r"Object missing required field `(.*)`", what)
    if missing:
        return _where(source, path) + f"missing key {missing[1]!r}"
    found, value = _value_at(doc, steps)
    got = f", got {_show(value)}" if found else ""
    if not steps:
        return (f"{source} " if source else "the document ") + f"must be {allowed(kind)}{got}"
    return _where(source, "") + f"{path} must be {allowed(_type_at(kind, steps))}{got}"


def _where(source: str, path: str) -> str:
    head = f"{source}: " if source else ""
    return head + (f"{path}: " if path else "")


def _path(steps) -> str:
    out = ""
    for s in steps:
        out += f"[{s}]" if isinstance(s, int) else (f".{s}" if out else s)
    return out


def _show(value) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (dict, list, tuple)) and len(repr(value)) > 60:
        return type(value).__name__ if not isinstance(value, dict) else "a table"
    return repr(value)


def _value_at(doc, steps) -> tuple:
    """(found, value) at the key path ``steps`` of ``doc`` (dicts, lists or objects)."""
    for s in steps:
        try:
            if isinstance(s, int):
                doc = doc[s]
            elif isinstance(doc, dict):
                doc = doc[_raw_key(doc, s)]
            else:
                doc = getattr(doc, s)
        except (KeyError, IndexError, TypeError, AttributeError):
            return False, None
    return True, doc


def _raw_key(doc: dict, key: str) -> str:
    return key if key in doc else next((k for k in doc if str(k) == key), key)


# ------------------------------------------------------------------ types, read back
def _strip(t):
    """(the type without Annotated, its merged Meta attributes)."""
    meta: dict = {}
    while typing.get_origin(t) is typing.Annotated:
        t, *extra = typing.get_args(t)
        for e in extra:
            if isinstance(e, msgspec.Meta):
                meta.update(
                    {
                        k: getattr(e, k)
                        for k in ("ge", "gt", "le", "lt", "min_length", "max_length", "pattern")
                        if getattr(e, k) is not None
                    }
                )
                if e.description:
                    meta["description"] = e.description
    return t, meta


def _is_struct(t) -> bool:
    return isinstance(t, type) and issubclass(t, msgspec.Struct)


def _fields(t) -> dict:
    """A Struct's fields by their name in the file (renames applied)."""
    hints = typing.get_type_hints(t, include_extras=True)
    info = msgspec.structs.fields(t)
    return {f.encode_name: hints[f.name] for f in info}


def _field_names(t) -> list:
    t, _ = _strip(t)
    return list(_fields(t)) if _is_struct(t) else []


def _options(t) -> list:
    t, _ = _strip(t)
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(t) if a is not type(None)]
    return [t]


def _type_at(kind, steps):
    """The declared type at the key path ``steps`` (the first union member that has it)."""
    t = kind
    for s in steps:
        nxt = None
        for opt in _options(t):
            opt, _ = _strip(opt)
            origin, args = typing.get_origin(opt), typing.get_args(opt)
            if isinstance(s, str) and _is_struct(opt):
                nxt = _fields(opt).get(s)
            elif isinstance(s, str) and origin is dict:
                nxt = args[1]
            elif isinstance(s, int) and origin is list:
                nxt = args[0]
            elif isinstance(s, int) and origin is tuple:
                nxt = args[0] if args[-1] is Ellipsis else args[min(s, len(args) - 1)]
            if nxt is not None:
                break
        if nxt is None:
            return t
        t = nxt
    return t


def _num(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _number(base: str, m: dict) -> str:
    """``an integer in 1..1000``, ``a positive finite number``, ``a number in [0, 1]``…"""
    integer = base == "int"
    lo = ("ge", m["ge"]) if "ge" in m else ("gt", m["gt"]) if "gt" in m else None
    hi = ("le", m["le"]) if "le" in m else ("lt", m["lt"]) if "lt" in m else None
    if lo == ("ge", -FINITE):
        lo = None
    if hi is not None and hi[1] == FINITE:
        hi = None
        noun = "finite number"
    else:
        noun = "integer" if integer else "number"
    if lo is None and hi is None:
        return f"an {noun}" if noun[0] == "i" else f"a {noun}"
    if hi is None:
        if lo == ("gt", 0) or (integer and lo == ("ge", 1)):
            return f"a positive {noun}"
        if lo == ("ge", 0):
            return f"a non-negative {noun}"
        article = "an" if noun[0] == "i" else "a"
        return f"{article} {noun} {'>=' if lo[0] == 'ge' else '>'} {_num(lo[1])}"
    if lo is None:
        article = "an" if noun[0] == "i" else "a"
        return f"{article} {noun} {'<=' if hi[0] == 'le' else '<'} {_num(hi[1])}"
    if integer and lo[0] == "ge" and hi[0] == "le":
        return f"an integer in {lo[1]}..{hi[1]}"
    left, right = "[" if lo[0] == "ge" else "(", "]" if hi[0] == "le" else ")"
    return f"a {noun} in {left}{_num(lo[1])}, {_num(hi[1])}{right}"


def _length(m: dict) -> str:
    lo, hi = m.get("min_length"), m.get("max_length")
    if lo is not None and lo == hi:
        return f" (exactly {lo})"
    if lo == 1 and hi is None:
        return " (not empty)"
    if lo is not None and hi is None:
        return f" (at least {lo})"
    if hi is not None:
        return f" (at most {hi})"
    return ""


def allowed(t) -> str:
    """What the declared type ``t`` accepts, in words."""
    t, m = _strip(t)
    why = f" ({m['description']})" if "description" in m else ""
    opts = _options(t)
    if len(opts) > 1:
        return " or ".join(allowed(o) for o in opts) + why
    if opts[0] is not t:  # X | None: what X accepts (a file has no null; the key is left out)
        return allowed(opts[0]) + why
    origin, args = typing.get_origin(t), typing.get_args(t)
    if t is int or t is float:
        text = _number(t.__name__, m)
    elif t is bool:
        text = "true or false"
    elif t is str:
        text = "a non-empty string" if m.get("min_length") == 1 else "a string"
    elif origin is typing.Literal:
        text = "one of " + ", ".join(repr(a) for a in args)
    elif _is_struct(t):
        text = "a table"
    elif origin is dict:
        text = "a table" + _length(m)
    elif origin is list or (origin is tuple and args and args[-1] is Ellipsis):
        text = f"a list{_length(m)} of {_plural(args[0])}"
    elif origin is tuple and len(set(args)) == 1:
        text = f"a list of {len(args)} {_plural(args[0])}"
    elif origin is tuple:
        text = f"a list of {len(args)}: " + ", ".join(allowed(a) for a in args)
    else:
        text = getattr(t, "__name__", str(t))
    return text + why


def _plural(t) -> str:
    words = allowed(t)
    return re.sub(r"^an? (.*?\b(?:number|integer|string|table|list))\b", r"\1s", words, count=1)


def agent_ranges(text: str) -> tuple:
    """Agent ids written as ids and ranges, ``"0,2"`` or ``"0-1,3"`` (a plan's agents, a
    ``--keep-audio``), in order; ValueError with the reason for anything else."""
    out = []
    for part in text.replace(" ", "").split(","):
        lo, dash, hi = part.partition("-")
        if not lo.isdigit() or (dash and not hi.isdigit()):
            raise ValueError(f"bad agent range {part!r} (e.g. '0-3' or '0,2')")
        a, b = int(lo), int(hi) if dash else int(lo)
        if b < a:
            raise ValueError(f"empty agent range {part!r}")
        out.extend(range(a, b + 1))
    return tuple(out)

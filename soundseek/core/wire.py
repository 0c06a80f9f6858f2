"""The wire contract: every key expression and every message of a run, declared once.

Keys live under one prefix per run, ``soundseek/<run>/...``. A message is a MessagePack map with
the protocol version ``v``, the message ``kind``, the ``sender`` (``"world"``, ``"gs"`` or an agent
id), a per-sender sequence number ``seq`` and the sim time ``t`` [s]. Each kind is a
:class:`msgspec.Struct` below: its fields, types, row lengths, bounds and optional fields are the
validator, the codec and the documentation (``docs/wire.md`` is :func:`reference`). :func:`decode`
accepts a message only if

* the payload is bytes, at most :data:`MAX_PAYLOAD` of them (checked before unpacking), one map
  and nothing after it, each field once (a repeated field is refused, not "last one wins");
* it has exactly its kind's fields (required ones present, no unknown ones), each of its type: a
  number is an int or a float (an int is taken where a float is declared), never a bool or a
  string; numbers are finite unless a bound admits +inf; within their bounds; arrays rectangular,
  rows of the declared length, at most their length cap.

Decoded messages are Structs: ``msg.tick``, ``msg.mics`` (rows as tuples); an absent optional
field is :data:`msgspec.UNSET` (false). :func:`encode` writes one from its fields, :func:`pack`
from its Struct (the world's senses, their rows made by :func:`packed_rows`).
:func:`decode_on_key` also checks that a message belongs on its key (its kind, and the sender
an agent key or a world key names); :func:`decode_reply` does the same for query replies. What
needs the scenario or the receiver's state (agent ids against the team size, the sim time
against the receiver's clock, replays) is checked by :class:`soundseek.core.guard.Guard`.
"""

import functools
import math
import operator
import sys
from typing import Annotated, Any, Literal, NamedTuple, Optional, Union

import msgspec
import msgspec.inspect as mi
import numpy as np
from msgspec import UNSET, Meta, UnsetType

VERSION = 1
PREFIX = "soundseek"
MAX_PAYLOAD = 1 << 20  #: bytes; larger payloads are rejected unread
MAX_AGENTS = 1024
MAX_READINGS = 1000  #: readings per control period (period ≤ 1 s at 1 ms)
MAX_COORD = 1e6  #: |position| bound [m]
MAX_AREAS = 4096
MAX_SOURCES = 10000
MAX_STEP = 1e9  #: a measured step's bound [m] (``cmd.step``)
ROLES = ("explorer", "leader", "follower")  #: an agent's role in a status message
END_REASONS = ("duration", "time limit", "converged")  #: why the world ended the run


class WireError(ValueError):
    """A message that must not reach a node (the text says why)."""


# ---------------------------------------------------------------- keys
@functools.lru_cache(maxsize=256)
def prefix(run: str) -> str:
    if not run or any(c in run for c in "/*$?#") or run.strip() != run:
        raise ValueError(f"bad run name {run!r}: use letters, digits, '-' or '_'")
    return f"{PREFIX}/{run}"


def key_sense(run: str, agent: int) -> str:
    return f"{prefix(run)}/world/sense/{agent}"


def key_world_state(run: str) -> str:
    return f"{prefix(run)}/world/state"


def key_world_end(run: str) -> str:
    return f"{prefix(run)}/world/end"


def key_world_log(run: str) -> str:
    return f"{prefix(run)}/world/log"


def key_world_control(run: str) -> str:
    """Where the world announces the faults file's kills and restarts as it carries them out."""
    return f"{prefix(run)}/world/control"


def key_cmd(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/cmd"


def key_status(run: str, agent: int | str) -> str:
    """Agent ``agent``'s status messages (``"*"``: every agent's)."""
    return f"{prefix(run)}/agent/{agent}/status"


def key_final(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/final"


def key_lost(run: str, agent: int) -> str:
    """Where the supervisor of agent ``agent``'s host tells the station that its process ended
    before the run (``up`` on a host without the station; see :class:`AgentLost`)."""
    return f"{prefix(run)}/agent/{agent}/lost"


def key_reading(run: str, agent: int) -> str:
    return f"{prefix(run)}/formation/reading/{agent}"


def key_map(run: str, agent: int) -> str:
    """Map changes (and periodic whole replicas) published by ``agent``."""
    return f"{prefix(run)}/map/areas/{agent}"


def key_map_query(run: str, agent: int) -> str:
    """Where ``agent`` answers queries for its whole replica."""
    return f"{prefix(run)}/map/replica/{agent}"


def key_formation_state(run: str, agent: int) -> str:
    """Where a formation leader answers queries for the formation's estimate and mode."""
    return f"{prefix(run)}/formation/state/{agent}"


#: the roles of liveliness tokens, ``<prefix>/alive/<role>/<id>/<pid>``: a node that is there
#: (``world``, ``gs``, ``agent``), an agent that refused the run (``refused``), a world that gave
#: up (``abort``, its id ``world``)
TOKEN_ROLES = ("world", "gs", "agent", "refused", "abort")
_NUMBERED_ROLES = ("agent", "refused")  # their id is an agent's number


class Token(NamedTuple):
    """A liveliness token of a run: ``role``, ``ident`` (an agent's number for ``agent`` and
    ``refused``; a name otherwise) and the ``pid`` of the process that declared it."""

    run: str
    role: str
    ident: int | str
    pid: str


def key_alive(run: str, role: str, ident: str = "") -> str:
    """The liveliness keys of ``run`` under ``role`` (and ``ident``: an id, an ``id/pid``, or
    ``**``); every key of the run's tokens with neither."""
    base = f"{prefix(run)}/alive" + (f"/{role}" if role else "")
    return base + (f"/{ident}" if ident else "")


def key_token(run: str, role: str, ident, pid: int) -> str:
    """The key of the token process ``pid`` declares as ``role`` ``ident``."""
    return key_alive(run, role, f"{ident}/{pid}")


def key_tokens(run: str | None = None, role: str = "") -> str:
    """The wildcard of every token of ``run`` (of every run: None), or of its ``role``."""
    return f"{PREFIX}/{'*' if run is None else run}/alive" + (f"/{role}" if role else "") + "/**"


def parse_token(key: str, run: str | None = None) -> Token | None:
    """The token a liveliness key names (of ``run``, when given), None if it is not one."""
    parts = key.split("/")
    if len(parts) != 6 or parts[0] != PREFIX or parts[2] != "alive":
        return None
    name, role, ident, pid = parts[1], parts[3], parts[4], parts[5]
    if (run is not None and name != run) or role not in TOKEN_ROLES:
        return None
    if role in _NUMBERED_ROLES:
        if not ident.isdigit():
            return None
        return Token(name, role, int(ident), pid)
    return Token(name, role, ident, pid)


_AGENT_KEYS = ("cmd", "status", "final", "lost")  # agent/<id>/<kind>


@functools.lru_cache(maxsize=4096)
def kind_of_key(run: str, key: str) -> tuple | None:
    """(kind, agent id or None) for a data key of this run, None if it is not one."""
    p = prefix(run) + "/"
    if not key.startswith(p):
        return None
    parts = key[len(p) :].split("/")
    try:
        if parts[:2] == ["world", "sense"] and len(parts) == 3:
            return "sense", _agent_id(parts[2])
        if parts[0] == "world" and len(parts) == 2 and parts[1] in _WORLD_KEYS:
            return _WORLD_KEYS[parts[1]], None
        if parts[0] == "agent" and len(parts) == 3 and parts[2] in _AGENT_KEYS:
            return parts[2], _agent_id(parts[1])
        if parts[:2] == ["formation", "reading"] and len(parts) == 3:
            return "reading", _agent_id(parts[2])
        if parts[:2] == ["map", "areas"] and len(parts) == 3:
            return "map", _agent_id(parts[2])
    except WireError:
        return None
    return None


_WORLD_KEYS = {"state": "world_state", "end": "world_end", "log": "log", "control": "control"}


def _agent_id(text: str) -> int:
    if not text.isdigit() or len(text) > 4:
        raise WireError(f"bad agent id {text!r}")
    value = int(text)
    if value >= MAX_AGENTS:
        raise WireError(f"agent id {value} out of range")
    return value


# ---------------------------------------------------------------- field types
_MAX = sys.float_info.max
Coord = Annotated[float, Meta(ge=-MAX_COORD, le=MAX_COORD)]
Intensity = Annotated[float, Meta(ge=0.0, le=1e300, description="W/m²")]
Mode = Annotated[float, Meta(ge=0.0, le=1.0, description="listening 0, movement 1")]
Count = Annotated[int, Meta(ge=0, le=2**62)]
MapSeq = Annotated[int, Meta(ge=0, le=2**40)]
AgentId = Annotated[int, Meta(ge=0, le=MAX_AGENTS - 1)]
Finite = Annotated[float, Meta(ge=-_MAX, le=_MAX)]
Real = Annotated[float, Meta(ge=-_MAX)]  # (+inf: a variance right after a reset)
Name = Annotated[str, Meta(max_length=64)]
Vec2 = tuple[Coord, Coord]
Agents = Annotated[list[AgentId], Meta(max_length=MAX_AGENTS)]
Small = Annotated[
    dict[Name, None | bool | Annotated[int, Meta(ge=-(2**62), le=2**62)] | Finite],
    Meta(max_length=64),
]
Counts = Annotated[dict[Name, Count], Meta(max_length=64)]


def LastWins(t):
    """A map that is ``t`` once each repeated key has kept its last value (as in any msgpack
    map but the message itself): decoded loosely, then checked by the Struct's __post_init__."""
    return Annotated[dict[Name, Any], Meta(max_length=64, extra={"type": t})]


def Rows(item, ncols: int, maxlen: int = MAX_AGENTS):
    """A list of at most ``maxlen`` rows of ``ncols`` ``item`` (``ncols`` 0: of ``item``)."""
    return Annotated[list[item if ncols == 0 else tuple[(item,) * ncols]], Meta(max_length=maxlen)]


def Opt(t):
    """An optional field (absent: UNSET)."""
    return Union[t, UnsetType]


# ---------------------------------------------------------------- messages
class Message(msgspec.Struct, tag_field="kind", forbid_unknown_fields=True, gc=False):
    """The header every message carries; ``kind`` is the class's tag."""

    v: Literal[1]
    sender: AgentId | Literal["world", "gs"]
    seq: Count
    t: Annotated[float, Meta(ge=0.0, le=1e9, description="s")]


MAX_FRAME = 16384  #: samples per microphone in one audio frame


class Audio(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    """The six microphone frames of one control period (audio sensing): ``n`` samples per
    microphone at ``rate`` Hz, as float32 little-endian, microphone after microphone, in ``pcm``
    (the frame that ends at the sense's time ``t``)."""

    rate: Annotated[int, Meta(ge=4000, le=192000, description="Hz")]
    n: Annotated[int, Meta(ge=1, le=MAX_FRAME)]
    pcm: Annotated[bytes, Meta(max_length=6 * MAX_FRAME * 4)]

    def __post_init__(self) -> None:
        if len(self.pcm) != 6 * self.n * 4:
            raise ValueError(f"pcm holds {len(self.pcm)} bytes, not 6 x {self.n} float32")
        if not np.isfinite(np.frombuffer(self.pcm, dtype="<f4")).all():
            raise ValueError("pcm holds a sample that is not finite")


class Sense(Message, tag="sense"):
    """world → agent, each control period: its own sensing (position, velocity, the six mic
    intensities and the position at each physics step of the period; with audio sensing, one
    row of zeros and the period's last position, and the microphones' frames in ``audio``)."""

    tick: Count
    p: Vec2
    vel: Vec2
    mics: Rows(Intensity, 6, MAX_READINGS)
    track: Rows(Coord, 2, MAX_READINGS)
    live: Agents
    fp: Opt(Name) = UNSET
    rel: Opt(Rows(Coord, 5)) = UNSET
    #: the age, in control periods, of the command the world applied to this agent in the last
    #: period (its tick against the world's; absent: 0, the command answered the period's sense)
    lag: Opt(Count) = UNSET
    map_seq: Opt(
        Annotated[
            list[tuple[AgentId, Annotated[int, Meta(ge=0, lt=2**40)]]], Meta(max_length=MAX_AGENTS)
        ]
    ) = UNSET
    audio: Opt(Audio) = UNSET


class Cmd(Message, tag="cmd"):
    """agent → world, each control period: the acceleration command and the agent's mode (with
    audio sensing, an explorer's front end measurement from the period's frame: ``doa``,
    ``step``, and ``listening``, whether its estimator took it)."""

    tick: Count
    u: Vec2
    mode: Mode
    map_seq: MapSeq
    fmode: Opt(Optional[Mode]) = UNSET
    #: the audio front end's DoA estimate from the frame of this tick's sense (an explorer under
    #: audio sensing, every period with a frame)
    doa: Opt(Annotated[float, Meta(ge=-math.pi, le=math.pi, description="rad")]) = UNSET
    #: the step s it measured from the same frame's intensities (eq. 6; with ``doa``, when
    #: within the bound)
    step: Opt(Annotated[float, Meta(ge=0.0, le=MAX_STEP, description="m")]) = UNSET
    #: with ``doa``: whether the estimator took this measurement (the explorer listened this
    #: period, or began to); a moving explorer's estimate is only logged
    listening: Opt(bool) = UNSET


class Reading(Message, tag="reading"):
    """formation member → leaders, each period: its mean intensity and position per step."""

    tick: Count
    intens: Rows(Intensity, 0, MAX_READINGS)
    track: Rows(Coord, 2, MAX_READINGS)


class Status(Message, tag="status"):
    """agent → ground station, every 100 ms and at each mode switch: its estimator's state."""

    tick: Count
    mode: Mode
    mu_s: Annotated[float, Meta(ge=-1e9, le=1e9)]
    P: Annotated[float, Meta(ge=0.0)]
    K: Annotated[float, Meta(ge=0.0, le=_MAX)]
    mu_theta: Annotated[float, Meta(ge=-4.0, le=4.0)]
    switches: Count
    role: Literal[ROLES]
    detections: Count
    p: Vec2
    map: Opt(Name) = UNSET


class Map(Message, tag="map"):
    """explorer → explorers: a map change (one area or growth) or the whole replica (full)."""

    tick: Count
    map_seq: MapSeq
    full: bool
    areas: Rows(Coord, 5, MAX_AREAS)
    growths: Rows(Coord, 6, MAX_AREAS)


class WorldState(Message, tag="world_state"):
    """world → ground station, periodically: every body and mode, the sources, silent agents."""

    tick: Count
    pos: Rows(Coord, 2)
    vel: Rows(Coord, 2)
    modes: Annotated[list[Mode | None], Meta(max_length=MAX_AGENTS)]
    sources: Rows(Coord, 2, MAX_SOURCES)
    silent: Agents
    fp: Opt(Name) = UNSET


class WorldEnd(Message, tag="world_end"):
    """world → all, once: the run is over (bodies as [x, y, vx, vy] rows)."""

    tick: Count
    bodies: Rows(Coord, 4)
    metrics: LastWins(Small)
    reason: Literal[END_REASONS]
    sources: Rows(Coord, 2, MAX_SOURCES)

    def __post_init__(self) -> None:
        self.metrics = msgspec.convert(self.metrics, Small)


#: the world's actuation counts, in its end's metrics when a limit bound or a command came late
#: (and in every realtime run): the brakes for late commands and the periods they lasted, the
#: periods a command was held at the acceleration limit, the physics steps a body was held at
#: the top speed, and the top speed sampled every 100 ms [m/s]; the summary's ``actuation``
ACTUATION_KEYS = ("late_brakes", "late_periods", "accel_limited", "speed_limited", "top_speed")


class Final(Message, tag="final"):
    """agent → ground station, after the end: its state vector (and replica, lost messages)."""

    tick: Count
    state: Annotated[list[Real], Meta(max_length=10000)]
    areas: Opt(Rows(Coord, 5, MAX_AREAS)) = UNSET
    growths: Opt(Rows(Coord, 6, MAX_AREAS)) = UNSET
    faults: Opt(LastWins(Counts)) = UNSET
    sent: Opt(LastWins(Counts)) = UNSET  # the peer messages its fault model judged, per class

    def __post_init__(self) -> None:
        if self.faults is not UNSET:
            self.faults = msgspec.convert(self.faults, Counts)
        if self.sent is not UNSET:
            self.sent = msgspec.convert(self.sent, Counts)


class Log(Message, tag="log"):
    """world → ground station: a log line (kills, restarts)."""

    level: Annotated[int, Meta(ge=0, le=5)]
    text: Annotated[str, Meta(max_length=4096)]


class Control(Message, tag="control"):
    """world → supervisors, at a tick where the faults file kills or restarts agents: which ones
    (a supervisor acts only on what its own copy of the faults file schedules for that tick)."""

    tick: Count
    kill: Agents
    restart: Agents


SimTime = Annotated[float, Meta(ge=0.0, le=1e9, description="s")]


class Restarted(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    """One restart of a lost agent's process by its host's supervisor (``--restart
    on-failure``), as summary.json's ``restart_events`` has it; the times as in
    :class:`AgentLost`."""

    restart: Annotated[int, Meta(ge=1, le=2**31)]
    after: Name
    wall_time: SimTime
    sim_time: Opt(SimTime) = UNSET
    rejoined_at_sim_time: Opt(SimTime) = UNSET


class AgentLost(Message, tag="lost"):
    """supervisor of the agent's host → ground station, when the agent's process ended before
    the run (and again at each restart and rejoin): how it ended and when, for summary.json's
    ``agents_lost`` and ``restart_events`` on the station's host (up across hosts). The sender
    is the agent; t is the world's sim time the supervisor had then; ``at_wall_time`` and the
    restarts' ``wall_time`` are wall seconds since that supervisor started."""

    how: Name
    at_wall_time: Annotated[float, Meta(ge=0.0, le=1e9)]
    restarts: Count
    at_sim_time: Opt(SimTime) = UNSET
    restart_events: Opt(Annotated[list[Restarted], Meta(max_length=64)]) = UNSET


class FState(Message, tag="fstate"):
    """leader → rejoining leader (a query reply): the formation's estimate and noise position."""

    tick: Annotated[int, Meta(ge=-1, le=2**62)]
    f: Annotated[list[Real], Meta(max_length=64)]
    consumed: Count


#: kind -> its Struct
SCHEMAS = {c.__struct_config__.tag: c for c in Message.__subclasses__()}
for _kind, _cls in SCHEMAS.items():
    _cls.kind = _kind
#: kind -> (fields always present, counting the tag; optional fields)
_FIELDS: dict = {}
_decoder = msgspec.msgpack.Decoder(Union[tuple(SCHEMAS.values())])


def _fields_of(cls) -> tuple:
    """(fields always present, counting the tag; the number of its optional fields; a function
    giving a message's values of them as a tuple) of a message Struct."""
    fields = msgspec.structs.fields(cls)
    optional = [f.name for f in fields if not f.required]
    get = operator.attrgetter(*optional) if optional else (lambda _m: ())
    if len(optional) == 1:
        one = get
        get = lambda m: (one(m),)  # noqa: E731
    return 1 + sum(f.required for f in fields), len(optional), get


@functools.lru_cache(maxsize=64)
def bounded_sense(n_agents: int, readings: int, coord: float, intensity: float, multi: bool):
    """:class:`Sense` as an agent of one run reads it: the same declaration with the run's
    bounds, checked by the decoder in C (a subclass of :class:`Sense`).

    Agent ids (``live``, ``map_seq``) below ``n_agents``; 1 to ``readings`` mic rows, each
    intensity at most ``intensity``; ``p`` and the track within ±``coord``; in a multi-source run
    no ``rel`` rows, in a single-source one no ``map_seq`` entries. Each bound is the tighter of
    the run's and the contract's.
    """
    ident = Annotated[int, Meta(ge=0, le=min(n_agents, MAX_AGENTS) - 1)]
    coord = min(float(coord), MAX_COORD)
    pos = Annotated[float, Meta(ge=-coord, le=coord)]
    loud = Annotated[float, Meta(ge=0.0, le=min(float(intensity), 1e300))]
    readings = min(readings, MAX_READINGS)
    seqs = list[tuple[ident, Annotated[int, Meta(ge=0, lt=2**40)]]]

    class BoundedSense(Sense, tag="sense"):
        p: tuple[pos, pos]
        mics: Annotated[list[tuple[(loud,) * 6]], Meta(min_length=1, max_length=readings)]
        track: Annotated[list[tuple[pos, pos]], Meta(max_length=readings)]
        live: Annotated[list[ident], Meta(max_length=MAX_AGENTS)]
        rel: Opt(Rows(Coord, 5, 0 if multi else MAX_AGENTS)) = UNSET
        map_seq: Opt(Annotated[seqs, Meta(max_length=MAX_AGENTS if multi else 0)]) = UNSET

    _FIELDS[BoundedSense] = _fields_of(BoundedSense)
    return BoundedSense


for _cls in SCHEMAS.values():
    _FIELDS[_cls] = _fields_of(_cls)


def _plain(obj):
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_encoder = msgspec.msgpack.Encoder(enc_hook=_plain)


# ---------------------------------------------------------------- encode / decode
def encode(kind: str, sender, seq: int, t: float, **fields) -> bytes:
    """A message as MessagePack bytes (numpy arrays and scalars as their values)."""
    return _encoder.encode(SCHEMAS[kind](v=VERSION, sender=sender, seq=seq, t=t, **fields))


@functools.lru_cache(maxsize=16)
def _rows_buffer(n: int, m: int, k: int) -> tuple:
    """n lists of ``m`` rows of ``k`` floats as the encoder writes them (a buffer), a (n, m, k)
    view of their values, the size of one list in bytes."""
    one = _encoder.encode([[0.0] * k] * m)
    row = [("n", "u1"), ("x", [("tag", "u1"), ("v", ">f8")], (k,))]
    form = np.dtype([("head", "u1", (len(one) - m * (1 + 9 * k),)), ("rows", row, (m,))])
    buf = np.repeat(np.frombuffer(one, form), n)
    return buf, buf["rows"]["x"]["v"], form.itemsize


def packed_rows(a) -> list:
    """The float rows ``a[i]`` (shape (n, m, k)) as n :class:`msgspec.Raw` values to put in
    messages: the bytes the encoder writes for ``a[i].tolist()``, with only the values written
    anew (no Python float or list per value: the world's senses; one thread, a node's)."""
    buf, values, size = _rows_buffer(*a.shape)
    values[...] = a
    b = memoryview(buf.tobytes())
    return [msgspec.Raw(b[i * size : (i + 1) * size]) for i in range(len(buf))]


def pack(msg: Message) -> bytes:
    """A message built as its Struct, as MessagePack bytes: :func:`encode` for the hot loops
    (a Struct takes keywords fastest when they are written out, not passed as ``**fields``)."""
    return _encoder.encode(msg)


def decode(payload, expect_kind: str | None = None, expect_sender=None, decoder=None) -> Message:
    """Parse and validate one message; raises :class:`WireError` with the reason. ``decoder``:
    a :class:`msgspec.msgpack.Decoder` of a message Struct with a run's bounds (see
    :func:`bounded_sense`) instead of the contract's."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("payload is not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise WireError(f"payload too large ({len(payload)} bytes)")
    try:
        msg = (decoder or _decoder).decode(payload)
    except msgspec.ValidationError as exc:
        raise WireError(str(exc)) from None
    except msgspec.DecodeError as exc:
        raise WireError(f"undecodable: {exc}") from None
    always, n_optional, optional = _FIELDS[type(msg)]
    present = always + n_optional - optional(msg).count(UNSET) if n_optional else always
    # the entries in the map's header (a decoded payload is a whole map: a fixmap, or a map16
    # with its two length bytes, are what messages use)
    c = payload[0]
    if 0x80 <= c <= 0x8F:
        entries = c - 0x80
    elif c == 0xDE:
        entries = (payload[1] << 8) | payload[2]
    else:
        entries = map_size(payload)
    if entries != present:
        raise WireError("a field is repeated")
    if expect_kind is not None and msg.kind != expect_kind:
        raise WireError(f"kind {msg.kind!r} on a key for {expect_kind!r}")
    if expect_sender is not None and msg.sender != expect_sender:
        raise WireError(f"sender {msg.sender!r} on a key of {expect_sender!r}")
    return msg


def decode_on_key(run: str, key: str, payload) -> Message:
    """Decode a message and check it belongs on ``key`` (its kind and, for agent keys, sender)."""
    info = kind_of_key(run, key)
    if info is None:
        raise WireError(f"not a data key of run {run!r}: {key}")
    kind, agent = info
    return decode(payload, kind, "world" if kind in _WORLD_KINDS else agent)


_WORLD_KINDS = frozenset(
    ("sense", "world_state", "world_end", "log", "control")
)  # only the world sends these


def map_size(payload) -> int:
    """The entry count in the header of the msgpack map at the start of ``payload`` (-1 if the
    payload does not start with a map header)."""
    if not payload:
        return -1
    c = payload[0]
    if 0x80 <= c <= 0x8F:
        return c - 0x80
    if c == 0xDE and len(payload) >= 3:
        return int.from_bytes(payload[1:3], "big")
    if c == 0xDF and len(payload) >= 5:
        return int.from_bytes(payload[1:5], "big")
    return -1


#: query reply keys: kind -> key function (a reply must come from the agent its key names)
_REPLY_KEYS = {"map": key_map_query, "fstate": key_formation_state}
_KEY_OF = {
    "sense": key_sense,
    "cmd": key_cmd,
    "reading": key_reading,
    "status": key_status,
    "map": key_map,
    "map reply": key_map_query,
    "world_state": key_world_state,
    "world_end": key_world_end,
    "final": key_final,
    "lost": key_lost,
    "log": key_world_log,
    "control": key_world_control,
    "fstate reply": key_formation_state,
}


def decode_reply(run: str, key: str, payload, kind: str) -> Message:
    """Decode a query reply of ``kind`` ("map" or "fstate") that came on ``key``.

    A reply is not a publication: it is numbered 0 and leaves the key's sequence alone; it must
    come from the agent whose queryable key it answers on (``.../map/replica/<id>``,
    ``.../formation/state/<id>``).
    """
    if kind not in _REPLY_KEYS:
        raise WireError(f"no query replies of kind {kind!r}")
    p = _REPLY_KEYS[kind](run, 0)[:-1]
    if not isinstance(key, str) or not key.startswith(p):
        raise WireError(f"not a {kind} reply key of run {run!r}: {key}")
    msg = decode(payload, kind, _agent_id(key[len(p) :]))
    if msg.seq != 0:
        raise WireError("a query reply is numbered 0")
    return msg


# ---------------------------------------------------------------- the reference (docs/wire.md)
def _num(x) -> str:
    if isinstance(x, int) and abs(x) >= 1 << 20 and abs(x) & (abs(x) - 1) == 0:
        return f"{'-' if x < 0 else ''}2^{abs(x).bit_length() - 1}"
    return f"{x:g}".replace("e+0", "e").replace("e+", "e")


def _number(t, name: str) -> str:
    lo, hi = (t.ge if t.ge is not None else t.gt), (t.le if t.le is not None else t.lt)
    if name == "float" and lo == -_MAX:
        return "finite float" if hi == _MAX else "float, finite or +inf"
    if hi is None or hi == _MAX:
        return f"{'finite ' if hi else ''}{name} ≥ {_num(lo)}{'' if hi else ' or +inf'}"
    return (
        f"{name} in {'[' if t.ge is not None else '('}{_num(lo)}, {_num(hi)}"
        f"{']' if t.le is not None else ')'}"
    )


def _type(t) -> str:
    """A field type of the declaration, in words."""
    if isinstance(t, mi.Metadata):
        if "type" in (t.extra or {}):
            return _type(mi.type_info(t.extra["type"])) + " (a repeated key: its last value)"
        unit = (t.extra_json_schema or {}).get("description")
        return _type(t.type) + (f" ({unit})" if unit else "")
    if isinstance(t, (mi.IntType, mi.FloatType)):
        return _number(t, "int" if isinstance(t, mi.IntType) else "float")
    if isinstance(t, mi.StrType):
        return f"str (≤ {t.max_length} characters)"
    if isinstance(t, mi.LiteralType):
        return " or ".join(f'"{v}"' if isinstance(v, str) else str(v) for v in t.values)
    if isinstance(t, mi.TupleType):
        items = [_type(x) for x in t.item_types]
        same = len(set(items)) == 1
        return f"[{len(items)} × {items[0]}]" if same else f"[{', '.join(items)}]"
    if isinstance(t, mi.ListType):
        return f"list (≤ {t.max_length}) of {_type(t.item_type)}"
    if isinstance(t, mi.DictType):
        return f"map (≤ {t.max_length}) of {_type(t.key_type)} → {_type(t.value_type)}"
    if isinstance(t, mi.UnionType):
        return " or ".join(_type(x) for x in t.types)
    if isinstance(t, mi.BytesType):
        return f"bytes (≤ {t.max_length})"
    if isinstance(t, mi.StructType):
        inner = ", ".join(f"{f.name}: {_type(f.type)}" for f in t.fields)
        return f"map {{{inner}}}"
    return {mi.BoolType: "bool", mi.NoneType: "nil"}[type(t)]


def reference() -> str:
    """The contract in Markdown (``docs/wire.md``), rendered from the declaration above."""
    head = [f.name for f in msgspec.structs.fields(Message)]
    out = [
        "# The wire contract",
        "",
        "Generated from `soundseek/core/wire.py` by `python -m soundseek.core.wire > "
        "docs/wire.md` (a test checks it is current).",
        "",
        f"Every message is a MessagePack map (at most {MAX_PAYLOAD} bytes) of its kind's "
        "fields, each once, nothing after it. An int is taken where a float is declared; "
        "a bool is never a number.",
        "",
        "## Keys",
        "",
        "| kind | key | sender |",
        "|---|---|---|",
    ]
    for kind, key in _KEY_OF.items():
        args = ("<run>", "<id>")[: key.__code__.co_argcount]
        out.append(
            f"| {kind} | `{key(*args)}` | {'world' if kind in _WORLD_KINDS else 'agent `<id>`'} |"
        )
    out += [
        "",
        "A query reply (map, fstate) is numbered 0.",
        "",
        "## Liveliness tokens",
        "",
        f"`{key_token('<run>', '<role>', '<id>', '<pid>')}` (`key_token`; every token of a run: "
        f"`{key_tokens('<run>')}`), parsed by `parse_token` alone. Roles: "
        + ", ".join(f"`{r}`" for r in TOKEN_ROLES)
        + f"; the id of {' and '.join(f'`{r}`' for r in _NUMBERED_ROLES)} is an agent's number. "
        "A token is a Zenoh liveliness token: it goes when its process's session does.",
        "",
        "## Every message",
        "",
        "| field | type |",
        "|---|---|",
        f"| kind | {' or '.join(f'`{k}`' for k in SCHEMAS)} |",
    ]
    out += [f"| {f.name} | {_type(f.type)} |" for f in mi.type_info(Message).fields]
    for kind, cls in SCHEMAS.items():
        out += [
            "",
            f"## {kind}",
            "",
            " ".join(cls.__doc__.split()),
            "",
            "| field | type | required |",
            "|---|---|---|",
        ]
        out += [
            f"| {f.name} | {_type(f.type)} | {'yes' if f.required else 'no'} |"
            for f in mi.type_info(cls).fields
            if f.name not in head
        ]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(reference(), end="")

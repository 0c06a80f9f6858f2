"""The run log: the wire messages into ``run.mcap``, plus channels Foxglove shows as they are.

Raw channels: every valid message of a kind the log level keeps (:mod:`ground_station.log_levels`;
``full`` keeps all) on its own channel, topic = its key relative to the run prefix with a leading
``/`` (``/world/state``, ``/agent/0/cmd``, ...), message encoding ``msgpack``, the bytes as they
came. Derived channels, built from the same messages (:mod:`ground_station.scene`), JSON with a
JSON Schema, sim time as log time (they can also be served live, :mod:`ground_station.live`):

============================ ========================= ===============================================
topic                        schema                    content
============================ ========================= ===============================================
``/scene``                   ``foxglove.SceneUpdate``  the scene in frame ``world``, ≤ 1 per 100 ms
``/scene/trails``            ``foxglove.SceneUpdate``  trails of the last 60 s, 1 per second
``/tf``                      ``foxglove.FrameTransforms`` ``world`` → ``agent<i>``, with each scene
``/log``                     ``foxglove.Log``          run start/end, mode switches, detections,
                                                       agents silent/back, world log lines, lost and
                                                       rejected messages (rate-limited)
``/plot/agent<i>``           ``soundseek.AgentPlot``   t, mode, P (null while ∞), K, mu_s, mu_theta,
                                                       switches, detections, speed (from status)
``/plot/centroid_distance``  ``soundseek.Distance``    single: centroid of the formation to the source
``/plot/team``               ``soundseek.Team``        multi: detections, areas, sources located
``/plot/doa<i>``             ``soundseek.Doa``         audio, multi: each DoA estimate of explorer i's
                                                       front end beside the true bearing, the error
                                                       (:mod:`ground_station.doa`)
``/plot/messages``           ``soundseek.Messages``    received / missed / rejected so far, per kind
``/summary``                 ``soundseek.Summary``     the run's summary (as summary.json), last
============================ ========================= ===============================================

MCAP metadata ``soundseek`` holds the scenario kind, seed, version, run name and all parameters;
``summary`` (at the end) the main results; the scenario is attached as ``scenario.json``.

Crash safety: the file is an :class:`~ground_station.mcap_log.McapLog`, whose open chunk is
ended, written and fsync-ed every ``flush_interval_s`` of wall time — from a background thread
(every half interval), and on a write as a fallback — so a SIGKILL loses at most about
``flush_interval_s`` (+ the flusher's period) of what the ground station had received, whatever the
chunk size: chunks (zstd level 1, up to 1 MiB uncompressed) are only the unit of compression, a
flush ends the open one early. :meth:`Recorder.close` finalises the file (summary section and
footer); when the run did not end it first writes a partial ``/summary`` (``"incomplete": true,
"interrupted": true`` and the message counts so far).

The recorder never changes what nodes see and never raises into the ground station for a problem
in the derived channels (it logs the problem on ``/log`` instead).
"""

from __future__ import annotations

import base64
import json
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
from msgspec import UNSET

from ground_station import foxglove as fg
from ground_station import log_levels, wire_json
from ground_station.doa import SCHEMA as DOA
from ground_station.doa import SCHEMA_NAME as DOA_SCHEMA
from ground_station.doa import DoaTrack, doa_topic
from ground_station.mcap_log import McapLog
from ground_station.scene import RunView, json_number, mode_name
from soundseek import __version__ as VERSION
from soundseek.core import summary as sm
from soundseek.core import wire
from soundseek.core.params import SINGLE

log = logging.getLogger("soundseek")


_NUM = {"type": "number"}
_INT = {"type": "integer", "minimum": 0}


def _schema(title: str, props: dict, required=None) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": props,
        "required": list(props if required is None else required),
    }


#: JSON Schemas of the plot and summary channels (Foxglove uses them to offer the fields)
PLOT_SCHEMAS = {
    "soundseek.AgentPlot": _schema(
        "soundseek.AgentPlot",
        {
            "t": _NUM,
            "mode": _NUM,
            "P": {"type": "number", "description": "absent while +inf (after a reset)"},
            "K": _NUM,
            "mu_s": _NUM,
            "mu_theta": _NUM,
            "switches": _INT,
            "detections": _INT,
            "speed": {"type": "number", "description": "absent before the 2nd world snapshot"},
        },
        required=["t", "mode", "K", "mu_s", "mu_theta", "switches", "detections"],
    ),
    "soundseek.Distance": _schema(
        "soundseek.Distance", {"t": _NUM, "distance": _NUM, "listening": {"type": "boolean"}}
    ),
    "soundseek.Team": _schema(
        "soundseek.Team",
        {"t": _NUM, "detections": _INT, "areas": _INT, "located": _INT, "sources": _INT},
    ),
    "soundseek.Messages": _schema(
        "soundseek.Messages",
        {
            "t": _NUM,
            "received": _INT,
            "missed": _INT,
            "rejected": _INT,
            "by_kind": {"type": "object", "additionalProperties": _INT},
        },
        required=["t", "received", "missed", "rejected"],
    ),
    DOA_SCHEMA: DOA,
    "soundseek.Summary": {
        "title": "soundseek.Summary",
        "type": "object",
        "properties": {
            "scenario": {"type": "string"},
            "sim_time": _NUM,
            "messages": {"type": "object"},
        },
        "required": ["scenario", "messages"],
    },
}


def _json_channel(name: str) -> dict:
    return {
        "message_encoding": "json",
        "schema_name": name,
        "schema_encoding": "jsonschema",
        "schema_data": json.dumps(PLOT_SCHEMAS[name], separators=(",", ":")).encode(),
    }


#: the channels of exact bytes (:data:`ground_station.wire_json.VERBATIM_SCHEMA`), and how many
#: rejected messages (and bytes of each) they keep
VERBATIM, REJECTED = wire_json.VERBATIM, wire_json.REJECTED
REJECTED_KEPT, REJECTED_BYTES = wire_json.REJECTED_KEPT, wire_json.REJECTED_BYTES


def _ns(t: float) -> int:
    return int(round(t * 1e9))


@dataclass(frozen=True)
class RecorderOptions:
    """How a :class:`Recorder` writes ``run.mcap`` and what it keeps (defaults: a run's)."""

    #: which raw messages the file keeps (:mod:`ground_station.log_levels`; every level keeps the
    #: derived channels and the metadata)
    level: str = log_levels.FULL
    #: wall seconds between durable flushes (bounds the loss at a crash; None: no timed flush)
    flush_interval_s: float | None = 0.25
    #: uncompressed bytes of a chunk (1 MiB, mcap's default; a flush ends the open chunk early,
    #: so the size does not change what a crash loses)
    chunk_size: int = 1 << 20
    #: the chunks' compression (None: the best available, as
    #: :func:`~ground_station.mcap_log.default_compression` picks it)
    compression: str | None = None
    #: zstd compression level of the chunks (1: fast, to keep up with a run's rate; None: zstd's
    #: default, 3, about 10 % smaller and 3 times the compression time)
    zstd_level: int | None = 1
    #: run a background thread that flushes when no message arrives
    idle_flush: bool = True
    #: sim seconds between scene updates (at most one per world snapshot)
    scene_period: float = 0.1
    #: the trails' length and sampling step, sim seconds
    trail_seconds: float = 60.0
    trail_step: float = 1.0
    #: rejected / lost-message events logged one by one before they are summed up (at most one
    #: summary line per second of wall time)
    log_limit: int = 20
    #: (audio runs at ``full``) the agents whose senses keep their microphone frames (``audio``);
    #: every other agent's sense is logged without them
    keep_audio: frozenset = frozenset()


class Recorder:
    """Writes ``run.mcap`` for a :class:`~ground_station.node.GroundStation` (see the module doc).

    :param options: how it writes and what it keeps (:class:`RecorderOptions`).
    :param counts: the station's message counts (its ``MessageCounts``, the table given to the
        GroundStation too), shown on ``/plot/messages`` and in a partial summary.
    :param live: a :class:`ground_station.live.LiveView` that serves the derived channels over
        the Foxglove WebSocket protocol while the run goes (None: no live view).
    :param version: the soundseek version written into the metadata.
    """

    def __init__(
        self,
        path,
        scenario,
        run: str,
        options: RecorderOptions = RecorderOptions(),
        *,
        counts=None,
        live=None,
        version: str = VERSION,
    ) -> None:
        o = self.options = options
        level = o.level
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.s = scenario
        self.run = run
        self.version = version
        self.n = scenario.n_agents
        self.single = scenario.kind == SINGLE
        self.log = McapLog(
            self.path,
            flush_interval_s=o.flush_interval_s,
            chunk_size=o.chunk_size,
            compression=o.compression,
            zstd_level=o.zstd_level,
            background_flush=o.idle_flush and o.flush_interval_s is not None,
        )
        self._append = self.log.append
        self.level = log_levels.check(level)
        self._unlogged = log_levels.unlogged_keys(run, self.n, level)
        self._verbatim = level == log_levels.FULL  # keep the exact bytes that are not canonical
        self.rejected_kept = 0  # rejected messages whose bytes are on /wire/rejected
        self.live = live
        self.final_summary: dict | None = None  # the run's summary once finish() has it
        self.log.metadata(
            "soundseek",
            {
                "scenario": scenario.kind,
                "seed": str(scenario.seed),
                "version": version,
                "run": run,
                "agents": str(self.n),
                "parameters": scenario.to_json(),
                "log_level": level,
            },
        )
        self.log.attachment("scenario.json", "application/json", scenario.to_json().encode())
        self._prefix = wire.prefix(run) + "/"
        self._raw: dict = {}  # key -> (topic, its JSON encoder)
        self.view = RunView(scenario, trail_seconds=o.trail_seconds, trail_step=o.trail_step)
        self.scene_period = o.scene_period
        self.last_scene_t = -math.inf
        self.counts = counts
        self.finished = False
        self.t = 0.0  # the latest sim time seen
        self.prev_mode: dict = {}
        self.formation_switches = -1
        self.log_limit = o.log_limit
        self.rejected_count = 0
        self.missed_count = 0
        self._quiet = {"rejected": [0, 0, None, 0.0], "missed": [0, 0, None, 0.0]}
        self.derive_errors = 0
        self.after_close = 0  # valid messages that came after the log was closed
        self._kind_of: dict = {}
        self._kinds = None  # (len, [(KeyCounts, kind), ...] in order)
        self._lock = threading.RLock()  # derived state vs. the idle flusher / tick()

        #: the DoA channels (an audio multi-source run's explorers; every level, as every
        #: derived channel: the station sees the senses and commands whatever it keeps)
        self.doa = DoaTrack(scenario) if scenario.sensing.audio and not self.single else None
        self._register_derived()
        if self.doa is not None:  # (ideal runs keep the plain method: no cost per message)
            self.record = self._record_audio
        if live is not None:
            live.attach(
                self.log,
                {
                    "scenario": scenario.kind,
                    "seed": scenario.seed,
                    "version": version,
                    "run": run,
                    "agents": self.n,
                    "log_level": level,
                    "parameters": scenario.to_dict(),
                },
            )
        self._derive = {
            "world_state": self._on_world_state,
            "status": self._on_status,
            "map": self._on_map,
            "final": self._on_final,
            "log": self._on_world_log,
            "world_end": self._on_world_end,
        }
        self.log_line(
            0.0,
            fg.LogLevel.INFO,
            "gs",
            f"run {run!r}: {scenario.kind} scenario, seed {scenario.seed}, "
            f"{self.n} agents, control period {scenario.physics.control_period_ms} ms "
            f"(soundseek {version})",
        )
        self._stop = threading.Event()
        self._flusher = None
        if o.idle_flush and o.flush_interval_s is not None:
            self._flusher = threading.Thread(
                target=self._flush_loop,
                name="gs-log-flusher",
                args=(max(0.02, o.flush_interval_s / 2),),
                daemon=True,
            )
            self._flusher.start()

    # -------------------------------------------------------------- channels
    def _register_derived(self) -> None:
        ch = self.log.channel
        ch("/scene", **fg.channel_args(fg.SCENE_UPDATE))
        ch("/scene/trails", **fg.channel_args(fg.SCENE_UPDATE))
        ch("/tf", **fg.channel_args(fg.FRAME_TRANSFORMS))
        ch("/log", **fg.channel_args(fg.LOG))
        for a in range(self.n):
            ch(f"/plot/agent{a}", **_json_channel("soundseek.AgentPlot"))
        if self.single:
            ch("/plot/centroid_distance", **_json_channel("soundseek.Distance"))
        else:
            ch("/plot/team", **_json_channel("soundseek.Team"))
        if self.doa is not None:
            for a in range(self.n):
                ch(doa_topic(a), **_json_channel(DOA_SCHEMA))
        ch("/plot/messages", **_json_channel("soundseek.Messages"))
        ch("/summary", **_json_channel("soundseek.Summary"))

    def _put(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Append to a registered derived channel (and to the live view, if any)."""
        self._append(topic, log_time_ns, data)
        if self.live is not None:
            self.live.put(topic, log_time_ns, data)

    def _topic(self, key: str) -> str:
        return "/" + (key[len(self._prefix) :] if key.startswith(self._prefix) else key)

    def _register_raw(self, key: str, kind: str) -> tuple:
        topic = self._topic(key)
        self.log.channel(topic, **wire_json.channel_args(kind))
        to_json = wire_json.encoder(kind)
        if kind == "sense" and self.s.sensing.audio:
            agent = wire.kind_of_key(self.run, key)[1]
            if agent not in self.options.keep_audio:
                to_json = _without_audio
        raw = self._raw[key] = (topic, to_json)
        return raw

    def _bytes(self, channel: str, topic: str, reason: str, payload, limit: int) -> None:
        """A message's exact bytes (its first ``limit``) on ``/wire/verbatim`` or ``/wire/rejected``."""
        if channel not in self.log.topics():
            self.log.channel(channel, **wire_json.verbatim_channel_args())
        data = bytes(payload)
        kept = data[:limit]
        doc = {
            "t": self.t,
            "topic": topic,
            "reason": reason,
            "size": len(data),
            "payload": base64.b64encode(kept).decode("ascii"),
            "kept": len(kept),
        }
        self._append(channel, _ns(self.t), fg.encode(doc))

    # -------------------------------------------------------------- input (from the GS)
    def record(self, key: str, payload: bytes, msg: wire.Message) -> None:
        """Log one valid message (raw) and update the derived channels."""
        if key in self._unlogged:  # left out at this log level (counted by the station)
            return
        raw = self._raw.get(key)
        if raw is None:
            if self.log.closed:
                self.after_close += 1
                return
            raw = self._register_raw(key, msg.kind)
        topic, to_json = raw
        t = msg.t
        try:
            self._append(topic, round(t * 1e9), to_json(msg))
            if self._verbatim and wire.pack(msg) != payload:
                with self._lock:
                    self._bytes(VERBATIM, topic, "not the canonical encoding", payload, 1 << 20)
        except ValueError:
            if self.log.closed:  # a straggler after the end: counted, not logged
                self.after_close += 1
                return
            raise
        handler = self._derive.get(msg.kind)
        if handler is not None:
            with self._lock:
                if t > self.t:
                    self.t = t
                try:
                    handler(msg)
                except Exception as exc:  # the log must never take the ground station down
                    self._derive_error(key, exc)

    def _record_audio(self, key: str, payload: bytes, msg: wire.Message) -> None:
        """:meth:`record` of an audio run, which also writes each explorer's DoA estimate,
        paired with its sense's position (:class:`~ground_station.doa.DoaTrack`), on
        ``/plot/doa<i>``."""
        Recorder.record(self, key, payload, msg)
        kind = msg.kind
        if kind != "sense" and kind != "cmd":
            return
        with self._lock:
            try:
                if kind == "cmd":
                    rows = self.doa.cmd(msg)
                else:
                    rows = self.doa.sense(wire.kind_of_key(self.run, key)[1], msg)
                for a, row in rows:
                    if a < self.n and not self.log.closed:
                        self._put(doa_topic(a), _ns(row["t"]), fg.encode(row))
            except Exception as exc:  # the log must never take the ground station down
                self._derive_error(key, exc)

    def rejected(self, key: str, reason: str, payload=None) -> None:
        """The GS refused a message (the wire contract's reason): a line on ``/log``
        (rate-limited) and, for the first :data:`REJECTED_KEPT`, its bytes on ``/wire/rejected``
        (at most :data:`REJECTED_BYTES` of each)."""
        self.rejected_count += 1
        if payload is not None and self.rejected_kept < REJECTED_KEPT:
            with self._lock:
                if not self.log.closed and self.log.failed is None:
                    self.rejected_kept += 1
                    self._bytes(REJECTED, self._topic(key), reason, payload, REJECTED_BYTES)
        self._event("rejected", f"rejected a message on {self._topic(key)}: {reason}")

    def missed(self, key: str, sender, count: int, first_seq: int) -> None:
        """The GS saw a sequence gap: ``count`` messages of ``sender`` on ``key`` never came."""
        self.missed_count += count
        last = first_seq + count - 1
        seqs = f"seq {first_seq}" if count == 1 else f"seq {first_seq}..{last}"
        self._event(
            "missed",
            f"lost {count} message{'s' if count > 1 else ''} of "
            f"{_sender_name(sender)} on {self._topic(key)} ({seqs})",
            count,
        )

    def tick(self) -> None:
        """Idle hook: emit pending rate-limited summaries, flush if due (GroundStation.tick();
        the background flusher calls it too)."""
        with self._lock:
            if self.log.closed:
                return
            self._flush_quiet(force=False)
        self.log.maybe_flush()

    # -------------------------------------------------------------- derived channels
    def _on_world_state(self, msg: wire.WorldState) -> None:
        v = self.view
        lost, back = v.world_state(msg)
        t = msg.t
        for a in lost:
            self.log_line(
                t,
                fg.LogLevel.WARNING,
                f"agent{a}",
                f"agent {a} is silent: the world brakes it (failsafe)",
            )
        for a in back:
            self.log_line(t, fg.LogLevel.INFO, f"agent{a}", f"agent {a} is live again")
        if self.single:
            d = v.centroid_distance()
            if d is not None:
                self._put(
                    "/plot/centroid_distance",
                    _ns(t),
                    fg.encode(
                        {
                            "t": t,
                            "distance": d,
                            "listening": v.agent_mode(v.leaders[0]) == "listening",
                        }
                    ),
                )
        if t - self.last_scene_t >= self.scene_period - 1e-9:
            self._publish_scene(t)
        if v.trail_sampled:
            self._put("/scene/trails", _ns(t), v.trails_json(t))

    def _publish_scene(self, t: float) -> None:
        self.last_scene_t = t
        ns = _ns(t)
        v = self.view
        self._put("/scene", ns, v.scene_json(t))
        self._put("/tf", ns, v.transforms_json(t))
        if not self.single:
            self._put("/plot/team", ns, fg.encode(dict(t=t, **v.team())))
        self._put("/plot/messages", ns, fg.encode(self._message_counts(t)))

    def _message_counts(self, t: float) -> dict:
        out = {"t": t, "received": 0, "missed": 0, "rejected": self.rejected_count, "by_kind": {}}
        counts = self.counts
        if counts is None:
            out["missed"] = self.missed_count
            return out
        kinds = self._kinds
        if kinds is None or kinds[0] != len(counts):
            # (the station only ever adds keys, and never replaces a key's KeyCounts)
            kinds = self._kinds = (
                len(counts),
                [(c, self._kind_of_count(k)) for k, c in list(counts.items())],
            )
        by_kind = out["by_kind"]
        rec = mis = rej = 0
        for c, kind in kinds[1]:
            by_kind[kind] = by_kind.get(kind, 0) + c.received
            rec += c.received
            mis += c.missed
            rej += c.rejected
        out.update(received=rec, missed=mis, rejected=rej)
        return out

    def _kind_of_count(self, k: str) -> str:
        kind = self._kind_of.get(k)
        if kind is None:
            info = wire.kind_of_key(self.run, self._prefix + k)
            kind = self._kind_of[k] = info[0] if info else "other"
        return kind

    def _on_status(self, msg: wire.Status) -> None:
        a = msg.sender
        v = self.view
        t = msg.t
        v.status[a] = msg
        if a < self.n:
            self._put(
                f"/plot/agent{a}",
                _ns(t),
                _agent_plot(
                    t,
                    msg.mode,
                    json_number(msg.P),
                    msg.K,
                    msg.mu_s,
                    msg.mu_theta,
                    msg.switches,
                    msg.detections,
                    json_number(v.speed(a)),
                ),
            )
        new, old = mode_name(msg.mode), self.prev_mode.get(a)
        self.prev_mode[a] = new
        if old is None or new == old:
            return
        detail = (
            f" (μ_s = {msg.mu_s:.3g} m, μ_θ = {math.degrees(msg.mu_theta):.1f}°)"
            if new == "moving"
            else ""
        )
        if self.single:
            if msg.switches <= self.formation_switches:
                return  # the other leader reported the same switch of the formation
            self.formation_switches = msg.switches
            self.log_line(
                t,
                fg.LogLevel.INFO,
                "formation",
                f"formation: {old} → {new}{detail}, switch {msg.switches}",
            )
        else:
            self.log_line(t, fg.LogLevel.INFO, f"agent{a}", f"agent {a}: {old} → {new}{detail}")

    def _on_map(self, msg: wire.Map) -> None:
        self._merge(msg.sender, msg.t, msg.areas, msg.growths)

    def _on_final(self, msg: wire.Final) -> None:
        if msg.areas or msg.growths:
            self._merge(msg.sender, msg.t, msg.areas or [], msg.growths or [])

    def _merge(self, sender, t: float, areas, growths) -> None:
        new_areas, new_growths = self.view.merge_map(areas, growths)
        for a in new_areas:
            self.log_line(
                t,
                fg.LogLevel.INFO,
                f"agent{int(a[0])}",
                f"agent {int(a[0])} detected a source at ({a[2]:.2f}, {a[3]:.2f}): "
                f"new explored area {int(a[0])}/{int(a[1])}, r = {a[4]:.2f} m" + _via(sender, a[0]),
            )
        for g in new_growths:
            r = self.view.area_radius(g[0], g[1])
            self.log_line(
                t,
                fg.LogLevel.INFO,
                f"agent{int(g[2])}",
                f"agent {int(g[2])} detected a source at ({g[4]:.2f}, {g[5]:.2f}): "
                f"explored area {int(g[0])}/{int(g[1])} grows to r = {r:.2f} m"
                + _via(sender, g[2]),
            )

    def _on_world_log(self, msg: wire.Log) -> None:
        name = _sender_name(msg.sender)
        self.log_line(msg.t, msg.level, name, msg.text)

    def _on_world_end(self, msg: wire.WorldEnd) -> None:
        t = msg.t
        if t - self.last_scene_t >= self.scene_period - 1e-9:
            self._publish_scene(t)
        self.log_line(
            t,
            fg.LogLevel.INFO,
            "world",
            f"world ended at t = {t:.3f} s (tick {msg.tick}): {msg.reason}",
        )

    # -------------------------------------------------------------- /log
    def log_line(self, t: float, level, name: str, text: str) -> None:
        """One ``foxglove.Log`` line on ``/log`` at sim time ``t``."""
        self._put("/log", _ns(t), fg.encode(fg.log(t, level, text, name)))

    def fault_event(self, t: float, text: str) -> None:
        """A fault window's start or end (faults file) as a warning line of ``/log``."""
        with self._lock:
            if not self.log.closed:
                self.log_line(t, fg.LogLevel.WARNING, "faults", text)

    def _event(self, what: str, text: str, count: int = 1) -> None:
        """A rejected/lost-message event: the first ``log_limit`` one by one, then summed up."""
        with self._lock:
            if self.log.closed:
                return
            q = self._quiet[what]  # [logged one by one, pending count, last text, last emit]
            if q[0] < self.log_limit:
                q[0] += 1
                self.log_line(self.t, fg.LogLevel.WARNING, "gs", text)
                if q[0] == self.log_limit:
                    self.log_line(
                        self.t,
                        fg.LogLevel.WARNING,
                        "gs",
                        f"further {what} messages are summed up (at most one line a second)",
                    )
                return
            q[1] += count
            q[2] = text
            self._flush_quiet(force=False)

    def _flush_quiet(self, force: bool) -> None:
        if not any(q[1] for q in self._quiet.values()):
            return
        now = time.monotonic()
        for what, q in self._quiet.items():
            if q[1] and (force or now - q[3] >= 1.0):
                self.log_line(
                    self.t,
                    fg.LogLevel.WARNING,
                    "gs",
                    f"{q[1]} more {what} message{'s' if q[1] > 1 else ''}; latest: {q[2]}",
                )
                q[1], q[3] = 0, now

    def _derive_error(self, key: str, exc: Exception) -> None:
        self.derive_errors += 1
        if self.derive_errors <= 5:
            log.warning("ground station log: derived channels failed on %s: %r", key, exc)
            try:
                self.log_line(
                    self.t,
                    fg.LogLevel.ERROR,
                    "gs",
                    f"derived channels failed on {self._topic(key)}: {exc!r}",
                )
            except Exception:
                pass

    # -------------------------------------------------------------- end
    def finish(self, summary: dict) -> None:
        """The run's summary: ``/summary``, a last log line, metadata; then close the file."""
        self.final_summary = summary  # (kept for summary.json should the log fail from here)
        with self._lock:
            if self.log.closed:
                return
            t = float(summary.get("sim_time") or self.t)
            self._flush_quiet(force=True)
            tot = summary.get("messages_total", {})
            if summary.get("scenario") == SINGLE:
                ts = summary.get("t_s")
                res = f"converged, t_s = {ts:.3f} s" if ts is not None else "not converged"
            else:
                res = (
                    f"located {summary.get('located')} of {len(summary.get('targets', []))} "
                    f"sources, {len(summary.get('detections', []))} detections"
                )
            level = (
                fg.LogLevel.INFO
                if not (tot.get("missed") or tot.get("rejected"))
                else fg.LogLevel.WARNING
            )
            self.log_line(
                t,
                level,
                "gs",
                f"run ended at t = {t:.3f} s: {res}; messages received "
                f"{tot.get('received')}, missed {tot.get('missed')}, "
                f"rejected {tot.get('rejected')}; digest {summary.get('digest')}",
            )
            self._put("/summary", _ns(t), json.dumps(summary).encode())
            self.log.metadata(
                "summary",
                {
                    k: json.dumps(summary[k])
                    for k in (
                        "sim_time",
                        "reason",
                        "digest",
                        "incomplete",
                        "t_s",
                        "converged",
                        "located",
                        "messages_total",
                        "wall_time",
                    )
                    if k in summary
                },
            )
            self.finished = True
        self.close()

    def partial_summary(self) -> dict:
        """The summary of a run that did not end (interrupted, or its log failed): what is known
        at the last sim time seen."""
        counts = self.counts
        partial = sm.Partial(
            scenario=self.s.kind,
            seed=self.s.seed,
            run=self.run,
            version=self.version,
            sim_time=sm.grid_time(self.t),  # (the newest message's; tick times are whole ms)
            incomplete=True,
            interrupted=True,
            messages={} if counts is None else counts.as_dict(),
            messages_total=UNSET if counts is None else counts.totals(),
        )
        return sm.as_dict(partial)

    def close(self) -> None:
        """Finalise the file (idempotent); an unfinished run gets a partial ``/summary`` first."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            if self.log.closed:
                return
            if not self.finished and self.log.failed is None:
                try:
                    self._flush_quiet(force=True)
                    self.log_line(
                        self.t,
                        fg.LogLevel.WARNING,
                        "gs",
                        f"log closed before the run ended (last sim time "
                        f"{self.t:.3f} s): interrupted",
                    )
                    partial = self.partial_summary()
                    self.log.write("/summary", _ns(self.t), json.dumps(partial).encode())
                except Exception as exc:
                    log.warning("ground station log: partial summary failed: %r", exc)
            self.log.close()

    def _flush_loop(self, period: float) -> None:
        failing = False  # said once per run of failures, not once per period
        while not self._stop.wait(period):
            try:
                if self.log.closed:
                    return
                self.tick()
                if failing:
                    log.warning("ground station log: idle flushes work again")
                failing = False
            except Exception as exc:  # e.g. a full disk; or closed between the check and the flush
                if self.log.closed:
                    return
                if not failing and self.log.failed is None:  # (a failed log: the owner says it)
                    log.warning("ground station log: idle flush failed (retrying): %r", exc)
                failing = True  # and keep flushing: the next flush may well work


def _agent_plot(t, mode, P, K, mu_s, mu_theta, switches, detections, speed) -> bytes:
    """The ``soundseek.AgentPlot`` row as ``fg.encode`` writes it, ``P`` and ``speed`` left out
    when None (Foxglove plots a gap: its schema reader takes no ``["number", "null"]`` type);
    formatted directly when every value is of the usual type (finite floats, ints, None), else
    by ``fg.encode``."""
    if (
        type(t) is float
        and type(mode) is float
        and type(K) is float
        and type(mu_s) is float
        and type(mu_theta) is float
        and type(switches) is int
        and type(detections) is int
        and (P is None or type(P) is float)
        and (speed is None or type(speed) is float)
        and t - t == 0.0
        and mode - mode == 0.0
        and K - K == 0.0
        and mu_s - mu_s == 0.0
        and mu_theta - mu_theta == 0.0
        and (P is None or P - P == 0.0)
        and (speed is None or speed - speed == 0.0)
    ):
        p = "" if P is None else f'"P":{P!r},'
        v = "" if speed is None else f',"speed":{speed!r}'
        return (
            f'{{"t":{t!r},"mode":{mode!r},{p}"K":{K!r},"mu_s":{mu_s!r},"mu_theta":{mu_theta!r},'
            f'"switches":{switches},"detections":{detections}{v}}}'
        ).encode()
    row = {"t": t, "mode": mode, "P": P, "K": K, "mu_s": mu_s, "mu_theta": mu_theta}
    row.update(switches=switches, detections=detections, speed=speed)
    if P is None:
        del row["P"]
    if speed is None:
        del row["speed"]
    return fg.encode(row)


def _without_audio(msg: wire.Sense) -> bytes:
    """The JSON of a sense without its microphone frames (an agent ``keep_audio`` leaves out)."""
    return wire_json.encode(msgspec.structs.replace(msg, audio=UNSET))


def _sender_name(sender) -> str:
    return f"agent{sender}" if isinstance(sender, int) else str(sender)


def _via(sender, origin) -> str:
    return "" if sender == int(origin) else f" (via agent {sender})"

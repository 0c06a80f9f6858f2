"""The ground station node: records every message of a run and writes the run's summary.

It validates and counts what it receives per key (received, missed from sequence gaps, rejected),
passes each valid message to the log, and when the world has ended and every agent has sent its
final state, it computes the run digest and the metrics that go into ``summary.json``. It meets
the node contract (:class:`soundseek.core.node.Node`) but publishes nothing.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from msgspec import UNSET

from soundseek import __version__ as VERSION
from soundseek.core import summary as sm
from soundseek.core import wire
from soundseek.core.guard import StationGuard
from soundseek.core.node import MAX_KEYS, OTHER_KEYS
from soundseek.core.params import SINGLE, Scenario
from soundseek.model.exploration import Replica
from soundseek.model.metrics import digest, located_targets, state_lengths, switches_of
from soundseek.model.search import StatusTrace, search_metrics

#: the sim times of a fault window (:meth:`soundseek.core.faults.FaultPlan.windows`)
_EVENT_TIMES = frozenset(("t", "end", "until"))
#: kinds that change what the ground station waits for (the others are only counted and logged)
_STATE_KINDS = frozenset(("world_state", "world_end", "final", "status", "map", "lost"))
#: kinds that can overtake the world's end or run ahead of this station's view of the world's
#: clock (other publishers, other routes): kept, and judged once the end has come
_HELD_KINDS = frozenset(("final", "lost"))


class KeyCounts:
    """Received / missed / rejected messages on one key (missed from per-sender seq gaps).

    Every sender numbers its messages on a key 1, 2, 3, ... (``seq``). ``missed`` counts the
    numbers never received: a first message with seq k means k − 1 were missed, a jump from
    j to k > j + 1 means k − j − 1; a late message that fills a gap takes it back (gaps of up to
    ``TRACKED_GAP`` numbers are remembered for that). A message with seq 1 after higher ones is a
    restarted sender (a new incarnation numbers from 1 again); any other seq at or below the last
    one is a duplicate (counted as received, not missed).
    """

    TRACKED_GAP = 1024
    _MAX_TRACKED = 65536

    __slots__ = ("received", "missed", "rejected", "last_seq", "gaps")

    def __init__(self) -> None:
        self.received = 0
        self.missed = 0
        self.rejected = 0
        self.last_seq: dict = {}
        self.gaps: dict = {}  # sender -> set of seqs still missing (small gaps only)

    def seen(self, sender, seq: int) -> int:
        """Count one message; returns how many messages its seq shows were missed just before."""
        self.received += 1
        last = self.last_seq.get(sender)
        if last is not None and seq == last + 1:
            self.last_seq[sender] = seq
            return 0
        if last is None:
            last = 0
        elif seq <= last:
            gaps = self.gaps.get(sender)
            if gaps and seq in gaps:
                gaps.discard(seq)
                self.missed -= 1
            elif seq == 1:
                self.last_seq[sender] = 1  # the sender restarted
                self.gaps.pop(sender, None)
            return 0
        self.last_seq[sender] = seq
        gap = seq - last - 1
        if gap:
            self.missed += gap
            if gap <= self.TRACKED_GAP:
                gaps = self.gaps.setdefault(sender, set())
                if len(gaps) + gap <= self._MAX_TRACKED:
                    gaps.update(range(last + 1, seq))
        return gap

    def as_dict(self) -> dict:
        return {"received": self.received, "missed": self.missed, "rejected": self.rejected}


class MessageCounts(dict):
    """Key (relative to the run's prefix) -> its :class:`KeyCounts`: what the station counts,
    and what its log shows as it goes (give the same table to both)."""

    def as_dict(self) -> dict:
        return {k: c.as_dict() for k, c in sorted(self.items())}

    def totals(self) -> dict:
        return {
            w: sum(getattr(c, w) for c in self.values()) for w in ("received", "missed", "rejected")
        }


class GroundStation:
    """The ground station of a run. ``recorder`` logs what it takes (see
    :class:`~ground_station.recorder.Recorder`), ``counts`` is the table it counts into (a new
    one if None; the recorder's, to show them), ``faults`` the run's
    :class:`~soundseek.core.faults.FaultPlan` (summed up in the summary), ``out_dir`` where
    ``summary.json`` goes."""

    def __init__(
        self,
        scenario: Scenario,
        run: str,
        *,
        out_dir=None,
        recorder=None,
        counts: MessageCounts | None = None,
        faults=None,
        bus_name: str = "memory",
    ) -> None:
        self.s = scenario
        self.run = run
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.recorder = recorder
        self.bus_name = bus_name
        self.counts = MessageCounts() if counts is None else counts
        self.faults = faults
        self.end: wire.WorldEnd | None = None
        self.finals: dict = {}
        since = faults.last_fault_end() if faults is not None and faults.timed else None
        self.trace = StatusTrace(scenario.multi.kr, scenario.multi.r0, since)  # the statuses
        self.changes: dict = {}  # (agent, map_seq) -> (t, agent, map_seq, areas, growths)
        self.silent: set = set()
        self.summary: dict | None = None
        self.done = False
        self.rejections: list = []
        self.started = time.monotonic()
        self._by_key: dict = {}  # full key -> its KeyCounts (counts is keyed by the
        #                                relative key)
        self.guard = StationGuard(scenario, run, state_len=state_lengths())
        self._early: list = []  # finals that came before the world's end: (key, payload)
        # the fault windows not logged yet (kills and restarts the world logs itself)
        windows = faults.windows(scenario.end_time) if faults is not None else ()
        self._fault_events = [e for e in windows if e["event"] not in ("kill", "restart")]
        self.t = 0.0  # sim time of the latest world snapshot
        self.started_run = False  # a world snapshot came
        self.joined: set = set()  # agents seen alive (liveliness)
        self.refusals: dict = {}  # agent -> why it refused the run
        self.left: dict = {}  # agent -> sim time it left (until it comes back)
        #: agent -> the latest word of its host's supervisor that its process was lost
        #: (:class:`~soundseek.core.wire.AgentLost`: ``up`` across hosts)
        self.lost_reports: dict = {}
        #: the world's own record of when it braked the agents that left (agent -> sim time),
        #: asked for once the run is over (the process loop sets it; None: this node's clock)
        self.world_left = None

    # -------------------------------------------------------------- the node contract
    def subscriptions(self) -> list:
        """Everything of the run."""
        return [wire.prefix(self.run) + "/**"]

    def start(self) -> list:
        """Nothing: the station only listens."""
        return []

    def handle(self, msg: wire.Message) -> list:
        """A message that changes what the station waits for (the world's snapshots and end,
        agents' final states and statuses; :meth:`handle_raw` checked, counted and logged it);
        writes the summary once the world has ended and every live agent's final state is in."""
        kind, sender = msg.kind, msg.sender
        if kind == "world_state":
            self.silent = set(msg.silent)
            if self._fault_events and self.recorder is not None:
                self._log_fault_events(msg.t)
            self.t = msg.t
            self.started_run = True
        elif kind == "world_end":
            self.end = msg
        elif kind == "final":
            self.finals[sender] = msg
        elif kind == "status":
            digest = None if msg.map is wire.UNSET else msg.map
            self.trace.status(msg.t, sender, msg.mode, msg.p[0], msg.p[1], digest)
        elif kind == "lost":  # (the latest word of the agent's supervisor counts)
            self.lost_reports[sender] = msg
            return []
        elif kind == "map":
            if not msg.full:  # an explorer's own change: its detection (search metrics)
                key = (sender, msg.map_seq)
                if key not in self.changes:
                    self.changes[key] = (msg.t, sender, msg.map_seq, msg.areas, msg.growths)
                    self.trace.change(msg.t, msg.areas, msg.growths)
            return []
        self._maybe_finish()
        return []

    def _log_fault_events(self, t: float) -> None:
        """The fault windows that began or ended by sim time ``t``, as lines of ``/log``."""
        from ground_station.fault_events import describe

        while self._fault_events and self._fault_events[0]["t"] <= t:
            e = self._fault_events.pop(0)
            self.recorder.fault_event(e["t"], describe(e))

    def missed(self, msg: wire.Message) -> list:
        """Nothing: no fault model acts on the station's side."""
        return []

    def member_changed(self, agent: int, alive: bool) -> list:
        """An agent left: do not wait for its final state."""
        if alive:
            self.joined.add(agent)
            self.left.pop(agent, None)
        else:
            self.left.setdefault(agent, self.t)
            self.silent.add(agent)
            self._maybe_finish()
        return []

    def refused(self, agent: int, why: str) -> None:
        """Agent ``agent`` refused the run (its scenario is another): it is missing from it."""
        self.refusals[agent] = why

    def missing_agents(self) -> list:
        """The agents missing from the run's end, each with why: refused, left (without a
        scripted kill) or never joined. An agent the faults file kills is not missing."""
        scripted = {k.agent for k in self.faults.kills} if self.faults is not None else set()
        # when the world braked each (its record: the one sim time of the event; this
        # station's clock, which lags the world's, is the fallback)
        when = dict(self.left)
        if self.left and self.world_left is not None:
            when.update({a: t for a, t in self.world_left().items() if a in when})
        out = []
        for a in range(self.s.n_agents):
            if a in self.finals or (a in scripted and a not in self.refusals):
                continue
            if a in self.refusals:
                out.append({"agent": a, "reason": "refused", "detail": self.refusals[a]})
            elif a in self.left:
                detail = f"left at sim time {when[a]:.2f} s and did not come back"
                out.append({"agent": a, "reason": "left", "detail": detail})
            elif a in self.joined or self.bus_name == "memory":
                detail = "sent no final state (braked, it did not answer again)"
                out.append({"agent": a, "reason": "lost", "detail": detail})
            else:
                out.append({"agent": a, "reason": "never joined", "detail": "never joined"})
        return out

    def abandon(self, reason: str, never_joined) -> dict:
        """The world gave up before the run began (``reason``): a summary of what did not
        happen, ``incomplete``, with the agents that never joined; the log is closed."""
        missing = []
        for a in range(self.s.n_agents):
            if a in self.refusals:
                missing.append({"agent": a, "reason": "refused", "detail": self.refusals[a]})
            elif a in never_joined:
                missing.append({"agent": a, "reason": "never joined", "detail": reason})
        summary = sm.as_dict(
            sm.Summary(
                scenario=self.s.kind,
                seed=self.s.seed,
                version=VERSION,
                bus=self.bus_name,
                run=self.run,
                sim_time=None,
                reason="abandoned",
                abandoned=reason,
                digest=None,
                agents_reporting=[],
                incomplete=True,
                agents_missing=[sm.Missing(**m) for m in missing],
                messages=self.counts.as_dict(),
                messages_total=self.counts.totals(),
                wall_time=round(time.monotonic() - self.started, 3),
            )
        )
        self._write(summary, missing)
        return summary

    def _maybe_finish(self) -> None:
        if self.end is not None and not self.done and self.expected_finals() <= set(self.finals):
            self.finish()

    def expected_finals(self) -> set:
        return set(range(self.s.n_agents)) - self.silent

    # -------------------------------------------------------------- input
    def handle_raw(self, key: str, payload: bytes) -> None:
        """Validate, count and record one sample (never raises for bad input)."""
        counts = self._by_key.get(key)
        if counts is None:
            counts = self._key_counts(key)
        try:
            msg = wire.decode_on_key(self.run, key, payload)
            kind = msg.kind
            if (
                kind in _HELD_KINDS
                and self.guard.end_tau is None
                and len(self._early) < 8 * self.s.n_agents
            ):
                # an agent's final state can overtake the world's end, and a supervisor's word
                # of a lost agent can run ahead of this station's view of the world's clock
                # (other publishers, other routes): kept, and judged when the end has come
                self._early.append((key, payload))
                return
            self.guard.admit(key, msg)
        except Exception as exc:  # WireError; anything else the decoder trips over is bad input too
            reason = (
                str(exc)
                if isinstance(exc, wire.WireError)
                else f"undecodable: {type(exc).__name__}: {exc}"
            )
            counts.rejected += 1
            if len(self.rejections) < 1000:
                self.rejections.append((key, reason))
            if self.recorder is not None:
                self.recorder.rejected(key, reason, payload)
            return
        sender = msg.sender
        seq = msg.seq
        last_seq = counts.last_seq
        last = last_seq.get(sender)
        if last is not None and seq == last + 1:  # the common case of KeyCounts.seen, inline
            last_seq[sender] = seq
            counts.received += 1
            gap = 0
        else:
            gap = counts.seen(sender, seq)
        rec = self.recorder
        if rec is not None:
            if gap and hasattr(rec, "missed"):
                rec.missed(key, sender, gap, seq - gap)
            rec.record(key, payload, msg)
        if kind in _STATE_KINDS:
            self.handle(msg)
            if kind == "world_end" and self._early:
                early, self._early = self._early, []
                for k, p in early:
                    self.handle_raw(k, p)

    def _key_counts(self, key: str) -> KeyCounts:
        """The KeyCounts of a key not seen before (cached for up to 65,536 keys)."""
        name = _count_key(self.run, key)
        if name not in self.counts and len(self.counts) >= MAX_KEYS:
            name = OTHER_KEYS  # an outsider's made-up keys: counted together
        counts = self.counts.setdefault(name, KeyCounts())
        if len(self._by_key) < 65536:
            self._by_key[key] = counts
        return counts

    def tick(self) -> None:
        """Idle hook for the node's loop (call it now and then, e.g. after every recv): lets the
        log flush and emit rate-limited lines even when no message arrives."""
        rec = self.recorder
        if rec is not None and hasattr(rec, "tick"):
            rec.tick()

    def _faults_summary(self, replicas_equal) -> sm.Faults:
        lost: dict = {}
        for fin in self.finals.values():
            for cls, n in (fin.faults or {}).items():
                lost[cls] = lost.get(cls, 0) + int(n)
        sent: dict = {}
        for fin in self.finals.values():
            for cls, n in (fin.sent or {}).items():
                sent[cls] = sent.get(cls, 0) + int(n)
        plan = self.faults
        # null where no partition or kill happened: nothing ended, nothing to converge after
        end = plan.last_fault_end() if plan.timed else None
        # (the file's times on the 1 ms grid: 11.4, not the 11.399999999999999 of 9.1 + 2.3; the
        # world acts on them at a tick)
        events = [
            {k: sm.grid_time(v) if k in _EVENT_TIMES else v for k, v in e.items()}
            for e in plan.windows(self.s.end_time)
        ]
        out = sm.Faults(
            lost=dict(sorted(lost.items())),
            sent=dict(sorted(sent.items())),
            last_fault_end=sm.grid_time(end),
            events=events,
        )
        if self.s.kind != SINGLE:
            out.replicas_equal = replicas_equal
            at = (
                None if end is None else map_converged_at(self.trace.digests, set(self.finals), end)
            )
            out.map_converged_at = sm.grid_time(at, self.s.physics.control_period_ms)
        return out

    # -------------------------------------------------------------- output
    def finish(self, incomplete: bool = False) -> dict:
        s, end = self.s, self.end
        if end is None:
            raise RuntimeError("the run has not ended: no world_end message")
        agents = [self.finals[a].state if a in self.finals else [] for a in range(s.n_agents)]
        period = s.physics.control_period_ms
        missing = self.missing_agents()
        results = self._single_results(period) if s.kind == SINGLE else self._multi_results()
        actuation = {k: end.metrics[k] for k in wire.ACTUATION_KEYS if k in end.metrics}
        if actuation:  # (the world's limits bound, or a realtime run)
            results["actuation"] = sm.Actuation(**actuation)
        if self.faults is not None:
            results["faults"] = self._faults_summary(results.get("replicas_equal"))
        lost = self._agents_lost()
        if lost:  # (the run is incomplete when one of them sent no final state)
            results["agents_lost"] = lost
            incomplete = incomplete or any(not x.finished for x in lost)
        restarted = self._restart_events()
        if restarted:
            results["restart_events"] = restarted
        summary = sm.as_dict(
            sm.Summary(
                scenario=s.kind,
                seed=s.seed,
                version=VERSION,
                bus=self.bus_name,
                run=self.run,
                sim_time=sm.grid_time(end.t, period),
                tick=end.tick,
                reason=end.reason,
                control_period_ms=period,
                digest=digest(end.bodies, agents, end.tick),
                agents_reporting=sorted(self.finals),
                # (agents_missing only when one is: a complete run's summary is as it always was)
                incomplete=incomplete or bool(missing),
                agents_missing=[sm.Missing(**m) for m in missing] if missing else UNSET,
                **results,
                messages=self.counts.as_dict(),
                messages_total=self.counts.totals(),
                wall_time=round(time.monotonic() - self.started, 3),
            )
        )
        self._write(summary, missing)
        return summary

    def _agents_lost(self) -> list:
        """``agents_lost`` as the agents' supervisors on other hosts told it (``up``)."""
        return [
            sm.lost_of_word(a, m, a in self.finals) for a, m in sorted(self.lost_reports.items())
        ]

    def _restart_events(self) -> list:
        """``restart_events`` of the agents on other hosts, as their supervisors told it."""
        events = [e for a, m in self.lost_reports.items() for e in sm.restarts_of_word(a, m)]
        return sorted(events, key=sm.in_time)

    def _single_results(self, period: int) -> dict:
        """The summary's single-source fields."""
        m = self.end.metrics
        return {
            "t_s": sm.grid_time(m.get("t_s"), period),
            "converged": m.get("converged"),
            "final_distance": m.get("final_distance"),
            "switches": _formation_switches(self.finals, self.s),
        }

    def _multi_results(self) -> dict:
        """The summary's multi-source fields: the merged map and the search."""
        s, end = self.s, self.end
        merged = Replica(s.multi.max_areas)
        for fin in self.finals.values():
            merged.merge_rows(fin.areas or [], fin.growths or [])
        dets = merged.detections()
        self.trace.finish(end.t)
        search = search_metrics(
            end.sources,
            list(self.changes.values()),
            self.trace,
            set(self.finals),
            s.n_agents,
            end.t,
            s.multi,
        )
        return {
            "located": located_targets(end.sources, dets, s.multi.r_tt),
            "detections": dets,
            "areas": merged.circles(s.multi.kr),
            "targets": np.asarray(end.sources).tolist(),
            "replicas_equal": _replicas_equal(self.finals),
            "search": sm.Search(**search),
        }

    def _write(self, summary: dict, missing: list) -> None:
        """The summary to the log (each missing agent a ``/log`` line first) and to the file."""
        self.summary = summary
        self.done = True
        if self.recorder is not None:
            t = summary.get("sim_time") or self.t
            for m in missing:
                self.recorder.log_line(
                    t, 4, "gs", f"agent {m['agent']} missing from the run: {m['detail']}"
                )
            self.recorder.finish(summary)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            with open(self.out_dir / "summary.json", "w") as fh:
                json.dump(summary, fh, indent=1)


def map_converged_at(history, agents, since: float):
    """The first sim time ≥ ``since`` at which every agent's replica digest (sampled by the
    status messages, every 100 ms) was the same; None if that never happened."""
    latest: dict = {}
    by_time: dict = {}
    for t, agent, h in history:
        if agent in agents:
            by_time.setdefault(t, []).append((agent, h))
    for t in sorted(by_time):
        for agent, h in by_time[t]:
            latest[agent] = h
        if t >= since and len(latest) == len(agents) and len(set(latest.values())) == 1:
            return t
    return None


def _count_key(run: str, key: str) -> str:
    p = wire.prefix(run) + "/"
    return key[len(p) :] if key.startswith(p) else key


def _formation_switches(finals: dict, s: Scenario):
    for a in sorted(s.single.leaders):
        st = finals[a].state if a in finals else None
        if st:
            return switches_of("leader", st)
    return None


def _replicas_equal(finals: dict) -> bool:
    keys = set()
    for fin in finals.values():
        areas, growths = fin.areas or [], fin.growths or []
        r = Replica(max(16, len(areas) + len(growths) + 1))
        r.merge_rows(areas, growths)
        keys.add(r.key())
    return len(keys) <= 1

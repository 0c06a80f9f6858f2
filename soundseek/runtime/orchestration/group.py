"""One process group: how ``soundseek run --bus zenoh`` and ``soundseek up`` (each host, or every
host here) start, follow and stop the processes of a run, through the same code.

A :class:`ProcessGroup` holds this host's processes by name (``router``, ``world``,
``ground_station``, ``agent<N>``), each started from the installed package (``python -P -m
soundseek``) and writing ``LOGS/<name>.log``. A :class:`Supervisor` follows them until the run is
over here:

* the faults file's kills and restarts of this host's agents, as the world carries them out
  (typed, guarded and checked against the faults file by
  :class:`~soundseek.runtime.orchestration.follow.WorldFollower`; never a log line's text);
* an agent that dies: reported, restarted by its policy and recorded for ``summary.json``
  (:class:`~soundseek.runtime.orchestration.supervision.Crashes`);
* a process the run cannot do without that fails (the world, the ground station; and, where the
  whole run is here, every agent gone or one the lockstep world waits for in vain): every
  process here stops;
* the end: every process here but the router has ended, or the ground station has.

It then stops what is left in order (the world and the agents first, the ground station, whose
log must be complete, last; the router is the caller's) and gives one exit status for the
outcome (:meth:`Supervisor.status`; the table is deploy/README.md's "Exit statuses").
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from soundseek.core.summary import complete, in_time, lost_of_word, restarts_of_word
from soundseek.runtime.orchestration.supervision import Crashes, WorldView
from soundseek.runtime.processes.exits import (
    EXIT_ABANDONED,
    EXIT_FAILED,
    EXIT_INCOMPLETE,
    EXIT_INTERRUPTED,
    EXIT_OK,
)
from soundseek.runtime.processes.kernel_cache import child_command
from soundseek.runtime.processes.scripted import KILL

WORLD, STATION, ROUTER = "world", "ground_station", "router"

#: wall seconds the world and the agents may take to end after the ground station has
END_GRACE = 15.0
#: wall seconds between two looks at the processes
POLL = 0.05


def agent_name(agent: int) -> str:
    return f"agent{agent}"


def exit_status(returncode: int) -> str:
    """A child's exit as a person reads it: ``status 3``, or ``SIGKILL`` for a signal."""
    if returncode < 0:
        try:
            return signal.Signals(-returncode).name
        except ValueError:
            return f"signal {-returncode}"
    return f"status {returncode}"


@contextlib.contextmanager
def stop_on_signals():
    """For the block: SIGINT and SIGTERM append their number to the list it gives (the
    supervisor's ``interrupted``) instead of ending this process; the handlers before, after."""
    got: list = []
    previous = {
        sig: signal.signal(sig, lambda signum, _frame: got.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield got
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class ProcessGroup:
    """The processes of one run on this host, by name, each writing ``LOGS/<name>.log``.

    ``fresh``: a name's first start in this group empties its log (``run``, whose directory is
    its own); else every start appends (``up``, whose relay reads the logs from where they
    were). A restart always appends: the ended process's output is kept before the new one's.
    """

    def __init__(
        self, logs: Path, say: Callable[[str], None] | None = None, fresh: bool = True
    ) -> None:
        self.logs = Path(logs)
        self.logs.mkdir(parents=True, exist_ok=True)
        self.say = say  # None: starts are not announced
        self.fresh = fresh
        self.procs: dict = {}
        self._started: set = set()

    def start(self, name: str, argv: list) -> subprocess.Popen:
        mode = "wb" if self.fresh and name not in self._started else "ab"
        self._started.add(name)
        log = self.logs / f"{name}.log"
        with open(log, mode) as fh:
            proc = subprocess.Popen(
                [*child_command(), *argv],  # the installed package, not the cwd's
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        self.procs[name] = proc
        if self.say is not None:
            self.say(f"started {name} (pid {proc.pid}), log {log}")
        return proc

    def running(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.poll() is None

    def stop(self, names=None, grace: float = 5.0) -> None:
        """SIGTERM the named processes (all by default), then SIGKILL what is left after
        ``grace`` seconds."""
        names = list(self.procs) if names is None else names
        for n in names:
            if self.running(n):
                self.procs[n].send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def stop_in_order(self, grace: float = 5.0) -> None:
        """Everything still running: the world and the agents, then the ground station (the
        log), then the router."""
        others = [n for n in self.procs if n not in (STATION, ROUTER)]
        self.stop(others, grace)
        self.stop([n for n in (STATION, ROUTER) if n in self.procs], grace)

    def kill(self, name: str) -> None:
        """SIGKILL ``name`` (a scripted fault); it is kept as ``<name>-killed``."""
        p = self.procs.get(name)
        if p is None:
            return
        if p.poll() is None:
            p.kill()
            p.wait()
        self.retire(name, "killed")

    def retire(self, name: str, why: str) -> None:
        """Keep the ended process ``name`` as ``<name>-<why>`` (numbered from the second on), so
        that ``name`` can be started again."""
        p = self.procs.pop(name, None)
        if p is None:
            return
        new, k = f"{name}-{why}", 1
        while new in self.procs:
            k += 1
            new = f"{name}-{why}{k}"
        self.procs[new] = p

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            text = (self.logs / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


class LogRelay:
    """Copies to the terminal the lines of the processes' logs a person waits for: whom the
    world (or an agent, the station) waits for, and why it gave up, refused or cannot reach its
    router (the lines :func:`soundseek.runtime.processes.run_description.say` writes)."""

    WORDS = ("waiting for", "gave up", "cannot reach", "refused", "missing from", "exiting with")

    def __init__(self, logs: Path, names) -> None:
        self.files = {n: Path(logs) / f"{n}.log" for n in names}
        self.pos = {n: 0 for n in names}
        for n, f in self.files.items():  # (a log appended to by an earlier run: from its end)
            self.pos[n] = f.stat().st_size if f.exists() else 0

    def pump(self) -> None:
        for n, f in self.files.items():
            try:
                with open(f, "rb") as fh:
                    fh.seek(self.pos[n])
                    chunk = fh.read(1 << 16)
            except OSError:
                continue
            end = chunk.rfind(b"\n") + 1  # whole lines only
            self.pos[n] += end
            for raw in chunk[:end].splitlines():
                line = raw.decode(errors="replace")
                if line.startswith("soundseek ") and any(w in line for w in self.WORDS):
                    print(line, file=sys.stderr, flush=True)


class Supervisor:
    """Follows the processes of a :class:`ProcessGroup` (started before) until the run is over
    here, a process it cannot do without fails, or a signal comes.

    ``agents``: agent id -> command line of this host's agents (to restart them);
    ``whole_run``: the world and every agent are here (then the supervisor also stops the run
    when the agents it needs are gone, which another host could not know);
    ``out``: the ground station's directory when the station is here (its ``summary.json``).
    """

    def __init__(
        self,
        group: ProcessGroup,
        agents: dict,
        crashes: Crashes,
        follower,
        say: Callable[[str], None],
        *,
        lockstep: bool,
        whole_run: bool,
        out: Path | None = None,
        relay: LogRelay | None = None,
        announce: bool = False,
    ) -> None:
        self.group = group
        self.agents = agents
        self.crashes = crashes
        self.follower = follower
        self.view = follower.view if follower is not None else WorldView()
        self.say = say
        self.lockstep = lockstep
        self.whole_run = whole_run
        self.out = None if out is None else Path(out)
        self.relay = relay
        self.announce = announce  # say each process's end (up)
        self.names = [n for n in group.procs if n != ROUTER]  # this host's, as started
        self._agent_of = {agent_name(a): a for a in agents}  # process name -> agent id
        self.ended: dict = {}  # name -> exit status of its latest process, once it ended
        self.failure: str | None = None  # why every process was stopped (not a signal)
        self.stopped: list = []  # what stopped the following (a signal, a failure), if anything
        self._told: dict = {}  # agent -> the loss last told to the station on another host

    # ---------------------------------------------------------------- following
    def follow(self, interrupted: list, progress=None) -> None:
        """Until the run is over here; a stop appends its reason to ``interrupted`` (a signal
        handler appends the signal's number there)."""
        self.stopped = interrupted  # (shut_down reads it: a stop ends every process at once)
        while not interrupted:
            if self.follower is not None:
                t, events = self.follower.pump()
                if t is not None and progress is not None:
                    progress(t)
                self._scripted(events)
            if self.relay is not None:
                self.relay.pump()
            now = time.monotonic()
            failure = self._essential_failed()
            if failure is None:
                running = self._notice_exits(now)
                crashes, view = self.crashes, self.view
                for line in crashes.report(view, now) + crashes.rejoins(view):
                    self.say(line)
                for a in crashes.restarts_due(view, now):
                    self.ended.pop(agent_name(a), None)
                    self.group.start(agent_name(a), self.agents[a])
                    running.add(a)
                self._tell_station()
                failure = self._needed_gone(running)
            if failure is not None:
                self.failure = failure
                interrupted.append(failure)
                return
            if self._over():
                return
            time.sleep(POLL)

    def _scripted(self, events) -> None:
        """The faults file's kills and restarts of this host's agents, as the world carries
        them out."""
        for e in events:
            if e.agent not in self.agents:
                continue
            name = agent_name(e.agent)
            if e.action == KILL:
                self.crashes.scripted_kill(e.agent)
                self.group.kill(name)
                self.say(f"agent {e.agent} killed at sim time {e.t:.2f} s (the faults file)")
                continue
            self.group.kill(name)  # (if its kill came too late: start it anew)
            self.crashes.scripted_restart(e.agent, self.view)
            self.ended.pop(name, None)
            self.group.start(name, self.agents[e.agent])
            self.say(f"agent {e.agent} restarted at sim time {e.t:.2f} s (the faults file)")

    def _summary(self) -> dict | None:
        """The ground station's ``summary.json`` (None when it is not here or wrote none)."""
        if self.out is None or STATION not in self.names:
            return None
        try:
            return json.loads((self.out / "summary.json").read_text())
        except (OSError, ValueError):
            return None

    def _essential_failed(self) -> str | None:
        """Why the run cannot go on: the world here exited in error (the agents would wait for
        it), or the ground station here ended before the run did (the log is gone)."""
        world = self.group.procs.get(WORLD) if WORLD in self.names else None
        if world is not None and world.poll() not in (
            None,
            EXIT_OK,
            EXIT_INCOMPLETE,
            EXIT_ABANDONED,  # (it gave up: it told every process, which end by themselves)
        ):
            self.say(
                f"the world process exited with {exit_status(world.returncode)}: stopping "
                f"every process:\n{self.group.tail(WORLD)}"
            )
            return "world failed"
        gs = self.group.procs.get(STATION) if STATION in self.names else None
        if gs is None or gs.poll() is None:
            return None
        doc = self._summary()
        if gs.returncode in (EXIT_OK, EXIT_INCOMPLETE) and doc is not None:
            return None  # the run ended (an incomplete one's station says so by its status)
        log_failed = doc is not None and doc.get("log_error")
        if gs.returncode == EXIT_ABANDONED and not log_failed:
            return None  # the world gave up or went away: the station said so and ended
        if log_failed:  # its one line says why (a full disk)
            self.say(self.group.tail(STATION, 1))
        where = self.out / "run.mcap" if self.out is not None else "the log"
        self.say(
            f"the ground station exited with {exit_status(gs.returncode)} before the run "
            f"ended: stopping every process; {where} keeps what it had logged"
        )
        return "ground station lost"

    def _notice_exits(self, now: float) -> set:
        """Record the processes that ended since the last call (an agent in error is lost: it
        is kept as ``agent<N>-lost`` and reported); the ids of this host's agents running."""
        running = set()
        for name in self.names:
            p = self.group.procs.get(name)
            if p is None or name in self.ended:
                continue  # (retired: lost, or killed by the faults file; or seen ended)
            rc = p.poll()
            a = self._agent_of.get(name)
            if rc is None:
                if a is not None:
                    running.add(a)
                continue
            self.ended[name] = rc
            if a is not None and rc != 0:
                self.crashes.exited(a, exit_status(rc), now)
                self.group.retire(name, "lost")
            elif self.announce and rc == 0:
                self.say(f"{name} finished")
            elif self.announce and a is None:
                self.say(f"{name} exited with {exit_status(rc)} (log {self.group.logs / name}.log)")
        return running

    def _tell_station(self) -> None:
        """Where the station is on another host, tell it of this host's lost agents (each
        loss once reported, and each restart), so that its ``summary.json`` has them."""
        if STATION in self.names or self.follower is None:
            return
        for a, loss in self.crashes.last.items():
            events = [dict(e) for e in self.crashes.events if e["agent"] == a]
            word = (loss.how, loss.sim, loss.noticed, self.crashes.restarts.get(a, 0), events)
            if self._told.get(a) == word:
                continue
            at_wall = round(loss.noticed - self.crashes.started, 3)
            if self.follower.tell_lost(a, loss.how, loss.sim, at_wall, word[3], events):
                self._told[a] = word

    def _needed_gone(self, running: set) -> str | None:
        """Why the run must stop for want of agents (where the whole run is here)."""
        if not self.whole_run:
            return None
        reason = self.crashes.stop_reason(running, self.view, self.lockstep)
        if reason is not None:
            self.say(f"{reason}: stopping every process")
        return reason

    def _over(self) -> bool:
        """The ground station here has ended; else every process here has (an agent the faults
        file killed for good counts as ended), and no loss or restart is pending."""
        if STATION in self.names and STATION in self.ended:
            return True
        for name in self.names:
            a = self._agent_of.get(name)
            if name not in self.ended and (a is None or a not in self.crashes.scripted_dead):
                return False
        return not self.crashes.due and not self.crashes.pending

    # ---------------------------------------------------------------- the end
    def shut_down(self) -> None:
        """Stop what is left here but the router, in order; after a normal end the world and
        the agents first get :data:`END_GRACE` seconds to end by themselves (after a signal or
        a failure, none)."""
        if not self.stopped:
            deadline = time.monotonic() + END_GRACE
            for n in [n for n in self.group.procs if n not in (STATION, ROUTER)]:
                try:
                    self.group.procs[n].wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        others = [n for n in self.group.procs if n not in (STATION, ROUTER)]
        self.group.stop(others)
        self.group.stop([STATION] if STATION in self.group.procs else [])

    def settle(self) -> None:
        """Report the losses still waiting for the world's word (the run is over here)."""
        if self.follower is not None:
            self.follower.pump()
            self.follower.settle()  # (the world's word on when the lost ones left)
        for line in self.crashes.report(self.view, float("inf")):
            self.say(line)
        self._tell_station()  # (a station elsewhere may still be listening)

    def summary(self) -> dict | None:
        """The ground station's summary, completed with this host's agents lost
        (:meth:`Crashes.fields`) and with what other hosts' supervisors told after the station
        wrote it (:meth:`_other_hosts`), and written back; None when none was written here."""
        doc = self._summary()
        if doc is None:
            return doc
        lost, events, late = self._other_hosts(doc)
        if not self.agents and not late:
            return doc  # (the station's file as it wrote it)
        if self.agents:
            fields = self.crashes.fields(doc)
            if events:  # (restarts on other hosts too: in sim time order)
                fields["restart_events"] = sorted([*events, *fields["restart_events"]], key=in_time)
            lost += fields["agents_lost"]
        else:
            fields = {"restart_events": sorted(events, key=in_time)}
        fields["agents_lost"] = sorted(lost, key=lambda x: _field(x, "agent"))
        fields["incomplete"] = bool(fields.get("incomplete", doc.get("incomplete"))) or any(
            not _field(x, "finished") for x in lost
        )
        return self._write_back(complete(doc, **fields))

    def _other_hosts(self, doc: dict) -> tuple:
        """The station's ``agents_lost`` entries and ``restart_events`` of the agents on other
        hosts, each agent's replaced by the latest word of its host's supervisor that this
        host's follower heard where the two differ (a word told after the station wrote the
        file; ``up`` across hosts, where the station is here); and whether any was."""
        import msgspec

        mine = set(self.agents)
        lost = {x["agent"]: x for x in doc.get("agents_lost") or () if x["agent"] not in mine}
        events: dict = {}
        for x in doc.get("restart_events") or ():
            if x["agent"] not in mine:
                events.setdefault(x["agent"], []).append(x)
        here = STATION in self.names and self.follower is not None
        reporting = set(doc.get("agents_reporting") or ())
        late = False
        for a, word in sorted(self.follower.lost_words.items()) if here else ():
            if a in mine:
                continue
            entry = msgspec.to_builtins(lost_of_word(a, word, a in reporting))
            told = msgspec.to_builtins(restarts_of_word(a, word))
            if lost.get(a) != entry or events.get(a, []) != told:
                lost[a], events[a], late = entry, told, True
        return list(lost.values()), [e for a in sorted(events) for e in events[a]], late

    def _write_back(self, doc: dict) -> dict:
        path = self.out / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        tmp.replace(path)
        return doc

    def lost(self) -> list:
        """This host's agents whose latest process ended in error (not brought back)."""
        return [a for a in self.agents if self.ended.get(agent_name(a), 0) != 0]

    def status(self, interrupted: list, summary: dict | None) -> int:
        """This host's exit status: a signal is 130; where the ground station is, what its
        summary says (:meth:`_station_status`); elsewhere a stop is 1, else the processes'
        (:meth:`_host_status`)."""
        if any(isinstance(x, int) for x in interrupted):
            return EXIT_INTERRUPTED
        if STATION in self.names:
            return self._station_status(summary)
        if self.failure is not None:
            return EXIT_FAILED
        return self._host_status()

    def _station_status(self, summary: dict | None) -> int:
        """4 for a log that failed or a world that gave up, 3 for an incomplete run, else 0; 1
        when no summary was written (4 if the station ended so because the world went away)."""
        if summary is None:
            gone = self.ended.get(STATION) == EXIT_ABANDONED and self.failure is None
            return EXIT_ABANDONED if gone else EXIT_FAILED
        if summary.get("log_error") or summary.get("abandoned"):
            return EXIT_ABANDONED  # (the log failed: LOG_FAILED, the same 4)
        return EXIT_INCOMPLETE if summary.get("incomplete") else EXIT_OK

    def _host_status(self) -> int:
        """A host without the station: the world's status when it is here (3 if it ended well
        but an agent here is lost); else 3 for an agent lost; else the first failure."""
        lost = {agent_name(a) for a in self.lost()}
        statuses = {n: rc for n, rc in self.ended.items() if n in self.names}
        rc = statuses.get(WORLD)
        if rc is None:
            rc = EXIT_INCOMPLETE if lost else next((r for r in statuses.values() if r != 0), 0)
        elif rc == 0 and lost:
            rc = EXIT_INCOMPLETE
        elif rc == 0:
            rc = next((r for n, r in statuses.items() if r != 0 and n not in lost), 0)
        return rc if rc >= 0 else EXIT_FAILED

    def kept(self) -> str:
        """What an interrupted run keeps here, in words."""
        mcap = self.out / "run.mcap" if self.out is not None and STATION in self.names else None
        if mcap is not None and mcap.exists():
            return (
                f"kept: {mcap} (what was logged, its /summary marked interrupted) and the logs "
                f"in {self.group.logs}; no summary.json (the run did not end)"
            )
        return f"kept: the logs in {self.group.logs}"


def _field(x, name: str):
    """A field of a summary entry, a dict (from the station) or a Struct (made here)."""
    return x[name] if isinstance(x, dict) else getattr(x, name)

"""Issue 5, realism with real packets: agents on their own (virtual) hosts, their links impaired.

Every test builds a virtual LAN of network namespaces (``tests/netns.py``) and runs a short
multi-source run on it, one soundseek process per role, each a Zenoh client of the router, with
the per-host commands of ``deploy/README.md``::

    h0:  soundseek router --listen tcp/<h0>:7447
    h1:  soundseek world ... ; soundseek ground-station ... --out DIR   (one host, two processes)
    h2+I: soundseek agent --id I ...                                    (I = 0..3)

The four sources sit 1.3 m from the agents' starting corners, so every explorer detects one by
t = 2.5 s of sim time and the map replicas have something to agree on early.

* ``test_netem_loss_and_delay_on_agent_links``: ``tc netem loss 10% delay 20ms`` on every agent
  host's eth0; skipped where the kernel has no ``sch_netem`` (with tc's error).
* ``test_random_packet_loss_and_delay_on_agent_links``: the same without netem: a firewall rule
  on the bridge drops 10 % of the frames on every agent's link, both ways (nft ``numgen
  random``, or iptables ``-m statistic`` where nft is missing), and an NFQUEUE rule with a
  verdict-delaying process holds each packet 20 ± 5 ms, both ways. TCP retransmits, so the
  application sees delay, jitter and bursts, not loss: with the world's deadline above the
  longest stall, the lockstep run is still a pure function of the scenario (the in-memory
  digest) and the replicas end equal. ``test_random_packet_loss_with_default_tcp_and_deadline``
  (slow) does 10 % loss with the kernel's TCP and the world's deadline as they come.
* ``test_realtime_delay_on_world_agent_links`` (slow): the realtime clock (``--clock realtime
  --speed 1``, 10 ms periods) with every agent host's link delayed 20 ± 5 ms both ways
  (NFQUEUE; netem is what this kernel lacks), and a 1 s stall of 300 ms on agent 0's link: the
  commands act periods late (the senses' ``lag`` in a full log), the stalled agent is braked and
  comes back, no body runs away (speeds within the actuator's top speed, positions near the
  search area), no agent is lost, the run completes.
* ``test_router_killed_and_restarted``: the router is SIGKILLed mid-run and started again on the
  same endpoint 1.5 s later; every client reconnects by itself, the world sees every agent leave
  and join again, the run completes and the replicas end equal. Then agent 1 is SIGKILLed and
  started again: it fetches the map from its peers and ends with the same map as the others.

Packets stay inside the namespaces (the root namespace has no route to the LAN); every process is
started through ``Host.popen`` and killed by pid / process group; the harness deletes every
namespace (and with it the bridge, veths and firewall rules) at the end.
"""

from __future__ import annotations

import datetime
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import netns  # (helper module beside this file)
import pytest

from soundseek.core.params import Scenario  # noqa: E402
from soundseek.runtime.engines.memory import run_memory  # noqa: E402

#: the realism requirements, probed when a test is set up (tests/conftest.py)
uses_netns = pytest.mark.needs("netns")
needs_packet_loss = pytest.mark.needs("packet_loss")
needs_link_delay = pytest.mark.needs("link_delay")
pytestmark = [pytest.mark.netns]

PORT = 7447
#: one source 1.3 m from each starting corner (±30, ±30): four detections by t = 3 s
TARGETS = ((29.0, 29.2), (-29.2, -29.0), (29.0, -29.1), (-29.1, 29.0))
AGENT_HOSTS = (2, 3, 4, 5)


def scenario(duration: float, period_ms: int = 10) -> Scenario:
    return Scenario().replace(
        multi__duration=duration,
        multi__n_targets=len(TARGETS),
        multi__targets=TARGETS,
        physics__control_period_ms=period_ms,
    )


class Deployment(netns.Deployment):
    """One run's processes on a virtual LAN: the router on ``hosts[0]``, the world and the
    ground station on ``hosts[1]``, agent I on ``hosts[AGENT_HOSTS[I]]``."""

    def __init__(
        self, hosts, tmp: Path, s: Scenario, run: str = "realism", client_config: str | None = None
    ) -> None:
        super().__init__(hosts, tmp, s, run, client_config=client_config, port=PORT)

    def world(self, *extra: str) -> subprocess.Popen:
        return super().world(self.hosts[1], *extra)

    def ground_station(self) -> subprocess.Popen:
        return super().ground_station(self.hosts[1])

    def agent(self, ident: int, name: str | None = None) -> subprocess.Popen:
        return super().agent(self.hosts[AGENT_HOSTS[ident]], ident, name)

    def observer(self, *until: int) -> subprocess.Popen:
        return super().observer(self.hosts[1], *until)


def _log_times(text: str, pattern: str) -> list:
    """(wall time, match) of every world-log line matching ``pattern`` (logging's asctime)."""
    out = []
    for m in re.finditer(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) (.*)$", text, re.M):
        hit = re.search(pattern, m.group(2))
        if hit:
            t = datetime.datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, hit))
    return out


def _check_multi(summary: dict, s: Scenario) -> None:
    """The run completed, every agent reported, the located count is sane, replicas agree."""
    assert summary["reason"] == "duration", summary
    assert summary["sim_time"] == pytest.approx(s.multi.duration)
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    assert summary["messages_total"]["rejected"] == 0
    assert 1 <= summary["located"] <= len(TARGETS)
    assert len(summary["detections"]) >= summary["located"]
    assert summary["replicas_equal"] is True


# ------------------------------------------------------------------------------------------
#: sim seconds of the loss runs: every source is found by 2.5 s, a whole-replica broadcast at 3 s
LOSS_RUN_S = 4.0


@uses_netns
def test_netem_loss_and_delay_on_agent_links(tmp_path, realism_unmet):
    """``tc netem loss 10% delay 20ms`` on every agent host's eth0 (its egress: commands, map
    changes, status), TCP's minimum RTO at 10 ms on every host's LAN route (as in
    ``test_random_packet_loss_and_delay_on_agent_links``); skipped where the kernel has no
    sch_netem."""
    s = scenario(LOSS_RUN_S)
    with netns.virtual_lan(6) as hosts:
        try:
            netns.netem(hosts[AGENT_HOSTS[0]], loss_pct=10, delay_ms=20)
            netns.netem(hosts[AGENT_HOSTS[0]])  # (back to none until every agent is in)
        except netns.NetnsError as exc:
            realism_unmet(f"netem unavailable: kernel has no sch_netem: {exc}")
        for h in hosts:
            netns.tcp_rto_min(h, 10)
        d = Deployment(hosts, tmp_path, s)
        d.ground_station()
        for a in range(4):
            d.agent(a)
        d.wait_alive(hosts[1], "ground station, 4 agents")  # (as in _loss_run)
        for i in AGENT_HOSTS:
            netns.netem(hosts[i], loss_pct=10, delay_ms=20)
        d.world("--deadline", "60")
        expected = run_memory(s)
        summary = d.summary(timeout=240.0)
        world_log = d.log("world")
    _check_multi(summary, s)
    # TCP hides the loss and the world's 60 s deadline is longer than any stall: an agent
    # braked is the failure this test is here to catch, and the lockstep run keeps the digest
    assert "braking it" not in world_log, world_log
    assert summary["digest"] == expected["digest"]


def _loss_run(
    tmp_path,
    loss_pct: float,
    rto_min_ms,
    deadline: str | None,
    duration: float = LOSS_RUN_S,
    delay_ms: float = 0,
    jitter_ms: float = 0,
    period_ms: int = 10,
):
    """A run with ``loss_pct`` % of the packets on every agent's link dropped and, with
    ``delay_ms``, each one delayed by ``delay_ms`` ± ``jitter_ms``, both ways; returns
    (summary, in-memory summary, world log, measurements)."""
    s = scenario(duration, period_ms)
    with netns.virtual_lan(6) as hosts:
        if rto_min_ms is not None:
            for h in hosts:
                netns.tcp_rto_min(h, rto_min_ms)
        d = Deployment(hosts, tmp_path, s)
        d.ground_station()
        for a in range(4):
            d.agent(a)
        expected = run_memory(s)  # meanwhile, in this process (and the agents warm up)
        # the loss starts before the world, once every agent is connected: their handshakes go
        # through clean (at 10 % loss a lost SYN costs a 1 s retry and, under load, an agent's
        # whole connect timeout: CI saw one give up; not the point here)
        d.wait_alive(hosts[1], "ground station, 4 agents")
        for i in AGENT_HOSTS:
            netns.packet_loss(hosts[i], loss_pct)
            if delay_ms:
                netns.link_delay(hosts[i], delay_ms, jitter_ms, seed=i)
        before = {i: netns.tcp_counters(hosts[i]) for i in AGENT_HOSTS}
        t0 = time.monotonic()
        d.world(*(["--deadline", deadline] if deadline else []))
        summary = d.summary(timeout=600.0)
        wall = time.monotonic() - t0
        dropped = [netns.packets_dropped(hosts[i]) for i in AGENT_HOSTS]
        after = {i: netns.tcp_counters(hosts[i]) for i in AGENT_HOSTS}
        for name in ("world", "agent0", "agent1", "agent2", "agent3"):
            assert d.wait(name, 30.0) == 0, f"{name} failed:\n{d.all_logs()}"
        world_log = d.log("world")
    sent = sum(after[i]["OutSegs"] - before[i]["OutSegs"] for i in AGENT_HOSTS)
    retrans = sum(after[i]["RetransSegs"] - before[i]["RetransSegs"] for i in AGENT_HOSTS)
    stats = dict(
        wall=wall,
        run_wall=summary["wall_time"],
        ms_per_tick=1000.0 * summary["wall_time"] / summary["tick"],
        dropped=sum(x["egress"] + x["ingress"] for x in dropped),
        agent_segments=sent,
        agent_retransmits=retrans,
    )
    print(f"loss {loss_pct} %, delay {delay_ms} ± {jitter_ms} ms, rto_min {rto_min_ms} ms: {stats}")
    return summary, expected, world_log, stats


@pytest.mark.slow
@uses_netns
@needs_packet_loss
@needs_link_delay
def test_random_packet_loss_and_delay_on_agent_links(tmp_path):
    """What ``netem loss 10% delay 20ms`` would do, without netem: 10 % of the packets on every
    agent's link dropped at random on the wire (a bridge rule) and every packet delayed by
    20 ± 5 ms (NFQUEUE), both ways, with TCP's minimum RTO lowered to 10 ms on the LAN route of
    every host. A 25 ms control period: 140 periods of at least 2 × 20 ms; the bound of 100
    dropped packets is far below what 10 % of such a run's packets are (a measured run:
    benchmarks/HISTORY.md#packets-dropped-in-the-realism-test).

    TCP retransmits every lost segment (and puts the reordered ones back in order), so Zenoh and
    the nodes see delay, jitter and bursts, never a lost message; the world's deadline (60 s
    here) is longer than any stall, so no agent is braked and the lockstep run keeps the
    in-memory digest; the replicas end equal."""
    summary, expected, world_log, stats = _loss_run(
        tmp_path, 10, 10, "60", duration=3.5, delay_ms=20, jitter_ms=5, period_ms=25
    )
    assert stats["dropped"] > 100 and stats["agent_retransmits"] > 50, stats
    assert stats["ms_per_tick"] > 40.0, stats  # at least the two delays of each period
    _check_multi(summary, scenario(3.5, 25))
    assert "braking it" not in world_log, world_log
    assert summary["messages_total"]["missed"] == 0
    assert summary["located"] == expected["located"] == len(TARGETS)
    assert summary["digest"] == expected["digest"]


@uses_netns
@pytest.mark.slow
@needs_packet_loss
def test_random_packet_loss_with_default_tcp_and_deadline(tmp_path):
    """10 % loss on every agent's link (no added delay) with the kernel's TCP as shipped (200 ms
    minimum RTO) and the world's default 5 s deadline: every loss is a stall of 200 ms or more,
    many times slower per period than a clean run (benchmarks/HISTORY.md, "Lockstep over real
    packets"); the run completes and the replicas end equal.
    The digest is the in-memory one unless a stall outlasted the deadline and an agent was
    braked (then logged)."""
    summary, expected, world_log, stats = _loss_run(tmp_path, 10, None, None)
    assert stats["dropped"] > 100 and stats["agent_retransmits"] > 50, stats
    _check_multi(summary, scenario(LOSS_RUN_S))
    if "left at" not in world_log:  # no session was dropped (lease): nothing was lost
        assert summary["messages_total"]["missed"] == 0
    if "braking it" not in world_log:
        assert summary["digest"] == expected["digest"]
    elif "missed the deadline" in world_log:
        assert "answers again" in world_log, world_log


# ------------------------------------------------------------------------------------------
#: the deploy/zenoh/client.json5 settings (1 s lease) as a client config file, with ``{retry}``
_CLIENT = """{{
  mode: "client",{retry}
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ link: {{ tx: {{ lease: 1000, keep_alive: 4 }} }} }},
}}
"""
#: with a faster reconnect: Zenoh's default retries a lost router after 1 s, then 2 s, 4 s, 4 s ...
FAST_RETRY = _CLIENT.format(
    retry="\n  connect: { retry: { period_init_ms: 100, period_max_ms: 500, "
    "period_increase_factor: 1.5 } },"
)
#: with Zenoh's own retry: a file that sets none (soundseek adds its fast retry only to clients
#: started without a config file)
ZENOH_RETRY = _CLIENT.format(retry="")


@uses_netns
@pytest.mark.slow
@pytest.mark.parametrize(
    "config",
    [pytest.param(ZENOH_RETRY, marks=pytest.mark.slow), FAST_RETRY],
    ids=["zenoh-defaults", "fast-retry"],
)  # (defaults: the slow run)
def test_router_killed_and_restarted(tmp_path, config):
    """Routed deployment: the router is SIGKILLed at t >= 5 s and started again on the same
    endpoint 1.5 s (wall) later. Every client reconnects by itself and re-declares; the world
    sees every agent leave (and brakes it) and join again, and the run goes on. Then agent 1 is
    SIGKILLed and started again: it fetches the explored-area map from its peers and ends with
    the same map as the others. The run completes and the replicas are equal."""
    # the router dies at t = 5 s (every source is found by 2.5 s) and agent 1 at 10 s; a restarted
    # agent process needed up to 6.3 s (wall) to come back here, while the world drove the other
    # three through up to 14 s of sim time: hence 45 s
    s = scenario(45.0)
    with netns.virtual_lan(6) as hosts:
        d = Deployment(hosts, tmp_path, s, client_config=config)
        d.ground_station()
        for a in range(4):
            d.agent(a)
        obs = d.observer(500, 1000)
        d.world()
        netns.wait_for_output(obs, "REACHED 500", timeout=120.0)
        t_kill = d.kill_router()
        time.sleep(1.5)
        t_back = d.start_router()
        deadline = time.monotonic() + 30.0
        while len(_log_times(d.log("world"), r"agent (\d) joined")) < 4:
            assert time.monotonic() < deadline, f"agents did not come back:\n{d.all_logs()}"
            time.sleep(0.05)
        t_joined = max(t for t, _ in _log_times(d.log("world"), r"agent (\d) joined"))
        # a killed and restarted agent ends with the same map as the others
        netns.wait_for_output(obs, "REACHED 1000", timeout=60.0)
        victim = d.procs["agent1"]
        os.kill(victim.pid, signal.SIGKILL)  # our own process, by pid
        victim.wait(5.0)
        netns.wait_for_output(obs, "SILENT 1", timeout=20.0)
        d.agent(1, name="agent1-restarted")
        netns.wait_for_output(obs, "BACK 1", timeout=60.0)
        summary = d.summary(timeout=120.0)
        for name in ("world", "agent0", "agent1-restarted", "agent2", "agent3"):
            assert d.wait(name, 30.0) == 0, f"{name} failed:\n{d.all_logs()}"
        world_log = d.log("world")
    left = _log_times(world_log, r"agent (\d) left at t=([0-9.]+) s")
    joined = _log_times(world_log, r"agent (\d) joined at t=([0-9.]+) s")
    # the router's death: all four left (within the first instants), all four came back
    outage_left = [(t, m) for t, m in left if t - t_kill < 1.0]
    assert sorted(int(m.group(1)) for _, m in outage_left) == [0, 1, 2, 3], world_log
    outage_joined = [(t, m) for t, m in joined if t <= t_joined]
    assert sorted(int(m.group(1)) for _, m in outage_joined) == [0, 1, 2, 3], world_log
    # sim time while nobody was live: from the last leave to the first join, where the world
    # admits the joiner and steps once (later joiners find it running with the first ones: how
    # much sim time that is depends on their reconnect times, wall-clock; a busy-neighbour pass
    # saw 3.8 s)
    stood = min(float(m.group(2)) for _, m in outage_joined) - max(
        float(m.group(2)) for _, m in outage_left
    )
    # then agent 1's restart
    assert [int(m.group(1)) for _, m in left[4:]] == [1], world_log
    assert [int(m.group(1)) for _, m in joined[4:]] == [1], world_log
    seen_gone = max(t for t, _ in outage_left) - t_kill
    print(
        f"router down {t_back - t_kill:.2f} s; the world saw all four leave {seen_gone:.3f} s "
        f"after the kill; all back {t_joined - t_back:.2f} s after the router, "
        f"{t_joined - t_kill:.2f} s after the kill; nobody live for {stood:.3f} s of sim time; "
        f"messages missed {summary['messages_total']['missed']}"
    )
    assert 0.0 <= stood <= s.physics.control_period_ms * 1e-3 + 1e-6  # it stood still
    _check_multi(summary, s)
    assert summary["located"] == len(TARGETS)  # all found before the router was killed
    assert len(summary["areas"]) >= len(TARGETS)
    if config is FAST_RETRY:
        assert t_joined - t_back < 1.5, "fast retry: back within the retry period"
    else:  # Zenoh's back-off from the kill: 1 s (router still down, 1.5 s), then 2 s more
        assert t_joined - t_kill > 2.5, "with Zenoh's defaults no retry comes before 3 s"


def test_world_admits_joiners_when_no_live_agent_is_left():
    """Unit check of the world's membership handling behind the router restart (in this process,
    no namespaces): every agent leaves, agent 2 comes back first and is admitted at once,
    agent 0 comes back and waits for the next period, agent 2 leaves again before answering:
    the world must not wait forever for a period nobody can finish."""
    from soundseek.core import wire
    from soundseek.core.bus import ALIVE, GONE, Delivery
    from soundseek.runtime.processes import loops as runtime
    from world.node import WorldNode

    class Recorder:
        def __init__(self):
            self.keys = []

        def publish(self, key, payload):
            self.keys.append(key)

    node, members, bus = WorldNode(scenario(1.0), "u"), runtime.Members("u"), Recorder()
    token = {a: wire.key_alive("u", "agent", f"{a}/{100 + a}") for a in range(4)}
    for a in range(4):
        members.event(Delivery(ALIVE, token[a]))
    node.start()
    for a in range(4):  # the router dies
        runtime._membership(bus, node, members, Delivery(GONE, token[a]))
    assert node.live == set() and node.tick == 0
    runtime._membership(bus, node, members, Delivery(ALIVE, token[2]))
    assert node.live == {2} and node.tick == 1
    runtime._membership(bus, node, members, Delivery(ALIVE, token[0]))
    assert node.joining == {0} and node.tick == 1
    bus.keys.clear()
    runtime._membership(bus, node, members, Delivery(GONE, token[2]))
    assert node.live == {0} and node.tick == 2  # admitted: not stuck
    assert wire.key_sense("u", 0) in bus.keys


# ------------------------------------------------------------------------------------------
#: the realtime run under delay: 25 s of sim time at --speed 1, the default 10 ms period
DELAY_RUN_S = 25.0
#: one-way delay ± jitter [ms] on every agent host's link (each way)
AGENT_DELAY_MS, AGENT_JITTER_MS = 20.0, 5.0
#: then, from sim time 10 s, agent 0's link holds each packet 300 ms (each way) for 1 s (wall)
STALL_AT_TICK, STALL_MS, STALL_S = 1000, 300.0, 1.0


def _from_log(mcap_path: Path) -> tuple:
    """(top speed, largest |x| or |y|) over the log's /world/state snapshots, every lag (the
    age in periods of the command the world applied, 0 when absent) of /world/sense/*, and the
    text of the world's log lines (/world/log)."""
    import msgspec
    from mcap.reader import make_reader

    top = far = 0.0
    lags: list = []
    lines: list = []
    with open(mcap_path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages():
            if ch.topic == "/world/state":
                st = msgspec.json.decode(m.data)
                top = max([top] + [(vx * vx + vy * vy) ** 0.5 for vx, vy in st["vel"]])
                far = max([far] + [max(abs(x), abs(y)) for x, y in st["pos"]])
            elif ch.topic.startswith("/world/sense/"):
                lags.append(msgspec.json.decode(m.data).get("lag", 0))
            elif ch.topic == "/world/log":
                lines.append(msgspec.json.decode(m.data)["text"])
    return top, far, lags, "\n".join(lines)


@pytest.mark.slow
@uses_netns
@needs_link_delay
def test_realtime_delay_on_world_agent_links(tmp_path):
    """Issue 28: the realtime clock (``--clock realtime --speed 1``, 10 ms periods) with real
    delay on the world–agent links: every agent host's link holds each packet 20 ± 5 ms, both
    ways (NFQUEUE, ``link_delay``), so every sense (world → router → agent) and every command
    (agent → router → world) crosses a delayed hop: a round trip of at least 2 × 15 ms, three
    periods and more. The commands act late (the lags the world sends back, kept in the full
    log, show it), mostly within the commands' age bound (100 ms). From t = 10 s agent 0's link
    holds each packet 300 ms for a second: its commands are too old, the world brakes it and
    drives it again once they come in time. No body runs away, no agent is lost, every speed
    stays within the actuator's top speed and every position near the search area, and the run
    completes."""
    s = scenario(DELAY_RUN_S)
    period_ms = s.physics.control_period_ms
    netem = netns.netem_unavailable_reason()
    with netns.virtual_lan(6) as hosts:
        d = Deployment(hosts, tmp_path, s)
        # the full log keeps every sense, with its lag
        d.start("gs", hosts[1], "ground-station", *d.common(), "--out", str(d.out), "--log", "full")
        for a in range(4):
            d.agent(a)
        d.wait_alive(hosts[1], "ground station, 4 agents")  # (connected before the delay)
        for i in AGENT_HOSTS:
            netns.link_delay(hosts[i], AGENT_DELAY_MS, AGENT_JITTER_MS, seed=i)
        obs = d.observer(STALL_AT_TICK)
        d.world("--clock", "realtime", "--speed", "1")
        # a stall on agent 0's link: its commands come older than the age bound
        netns.wait_for_output(obs, f"REACHED {STALL_AT_TICK}", timeout=180.0)
        netns.link_delay(hosts[AGENT_HOSTS[0]], STALL_MS, seed=10)
        time.sleep(STALL_S)  # (the stall's length, wall time: what the test imposes)
        netns.link_delay(hosts[AGENT_HOSTS[0]], AGENT_DELAY_MS, AGENT_JITTER_MS, seed=11)
        summary = d.summary(timeout=300.0)
        for name in ("world", "agent0", "agent1", "agent2", "agent3"):
            assert d.wait(name, 30.0) == 0, f"{name} failed:\n{d.all_logs()}"
    top, far, lags, world_log = _from_log(d.out / "run.mcap")
    act = summary["actuation"]
    agent_periods = 4 * round(DELAY_RUN_S * 1e3 / period_ms)
    least_rtt = 2 * (AGENT_DELAY_MS - AGENT_JITTER_MS)  # a delayed hop each way, at its shortest
    acting = sorted(lag for lag in lags if lag)  # (0: no command acted, or braked)
    median = acting[len(acting) // 2] if acting else 0
    print(
        f"realtime, {AGENT_DELAY_MS:g} ± {AGENT_JITTER_MS:g} ms on every agent host's link, both "
        f"ways: link_delay via NFQUEUE (netem: {netem or 'available, not used'}); command lag "
        f"(periods of {period_ms} ms): median {median}, range "
        f"{acting[0] if acting else 0}..{acting[-1] if acting else 0}, in {len(acting)} of "
        f"{len(lags)} senses; late brakes {act['late_brakes']}, late periods "
        f"{act['late_periods']} of {agent_periods}; top speed {top:.3f} m/s; largest |x|, |y| "
        f"{far:.2f} m"
    )
    _check_multi(summary, s)
    assert "agents_lost" not in summary and "agents_missing" not in summary, summary
    # the delay acted: the commands the world applied answered senses of periods ago
    assert len(lags) >= 0.9 * agent_periods, len(lags)
    assert acting and median * period_ms >= least_rtt - period_ms, acting
    # (all but the moments agent 0's delay was swapped, its link then undelayed)
    assert sum(lag * period_ms >= least_rtt - period_ms for lag in acting) >= 0.9 * len(acting)
    # the robots were controlled, not merely kept safe: at most half of the agent-periods
    # braked for late commands (as in tests/test_realtime_load.py)
    assert act["late_periods"] <= 0.5 * agent_periods, (act, world_log)
    assert len(acting) >= 0.5 * len(lags), (len(acting), len(lags))
    # the stall: agent 0 was braked for late commands, and driven again once they came in time
    assert act["late_brakes"] >= 1, act
    assert re.search(r"agent 0 braked: its newest command is \d+ periods old", world_log)
    assert "agent 0 back: its commands come in time again" in world_log, world_log
    # no body ran away: the actuator's top speed, positions near the search area (the agents
    # start at the corners (±30, ±30), their references move at c)
    assert top <= s.actuator.max_speed + 1e-9
    assert act["top_speed"] == pytest.approx(top)
    assert far <= s.multi.start_half_side + 2 * s.control.c * DELAY_RUN_S

"""Tests of the Zenoh transport: ZenohBus, the shared Zenoh flags/config helper and the router.

Hermetic: every session uses explicit ``tcp/127.0.0.1:<free port>`` endpoints with multicast
scouting off. Readiness is awaited on liveliness events or on messages actually arriving, in
loops bounded by deadlines; no test sleeps for a fixed time to "let things settle".
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core.bus import ALIVE, GONE, PUT, Delivery
from soundseek.runtime.transport.router import run_router
from soundseek.runtime.transport.zconfig import (
    add_zenoh_args,
    config_endpoints,
    config_from_args,
    config_mode,
    free_tcp_endpoint,
    make_config,
    validate_endpoint,
)
from soundseek.runtime.transport.zenoh_bus import Receive, ZenohBus

REPO = pathlib.Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy" / "zenoh"


# --------------------------------------------------------------------------- helpers
#: how long a helper waits for what must come (a bound that only a hang reaches, not a speed:
#: no test here asserts how fast the bus is; benchmarks/ measure that)
LIVENESS = 60.0
#: a query's timeout where the test checks the query was finalised (not timed out): it returns
#: long before this unless the querier waited for the timeout
QUERY_TIMEOUT = 120.0


def next_delivery(bus, pred=lambda d: True, timeout=LIVENESS):
    """The first delivery satisfying ``pred`` within ``timeout`` s (others are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AssertionError(f"no matching delivery within {timeout} s")
        d = bus.recv(timeout=remaining)
        if d is not None and pred(d):
            return d


def collect(bus, count, timeout=LIVENESS, pred=lambda d: True):
    """``count`` deliveries satisfying ``pred``, in arrival order."""
    deadline = time.monotonic() + timeout
    out = []
    while len(out) < count:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AssertionError(f"got {len(out)} of {count} deliveries in {timeout} s: {out[:5]}")
        d = bus.recv(timeout=remaining)
        if d is not None and pred(d):
            out.append(d)
    return out


def await_alive(watcher, key, timeout=LIVENESS):
    return next_delivery(watcher, lambda d: d.kind == ALIVE and d.key == key, timeout)


def ready(receiver, sender, name):
    """Make ``sender`` know ``receiver``'s declarations so far: ``receiver`` declares a token
    after them, and ``sender`` waits until it sees that token (declarations keep their order)."""
    key = f"ready/{name}"
    receiver.declare_token(key)
    sender.watch_alive(key)
    await_alive(sender, key)


RECEIVE_MODES = {
    "callback": {},
    "direct": {"receive": Receive.DIRECT},
    "poll": {"receive": Receive.POLL, "poll": 0.002},
}


@pytest.fixture(params=sorted(RECEIVE_MODES))
def pair(request):
    """Two peers in this process: ``a`` listens, ``b`` connects to it; ``a`` receives in each
    of the bus's receive modes (callback inbox, direct first channel, polled channels)."""
    endpoint = free_tcp_endpoint()
    a = ZenohBus(make_config("peer", listen=[endpoint]), **RECEIVE_MODES[request.param])
    b = ZenohBus(make_config("peer", connect=[endpoint]))
    yield a, b
    b.close()
    a.close()


# --------------------------------------------------------------------------- pub/sub


def test_pubsub_in_order(pair):
    a, b = pair
    a.subscribe("robot/1/pose")
    ready(a, b, "sub")
    payloads = [f"msg-{i}".encode() for i in range(300)]
    for p in payloads:
        b.publish("robot/1/pose", p)
    got = collect(a, len(payloads), pred=lambda d: d.kind == PUT)
    assert got == [Delivery(PUT, "robot/1/pose", p) for p in payloads]


def test_recv_many_keeps_recvs_order_and_batches_what_is_ready(pair):
    """The ground station's loop takes its deliveries in batches: the same deliveries in the
    same order as one recv at a time, liveliness included; in poll mode a batch is everything
    the last drain of the channels took (more than one message when a burst is waiting)."""
    a, b = pair
    a.subscribe("robot/1/pose")
    ready(a, b, "sub")
    a.watch_alive("node/**")
    payloads = [f"msg-{i}".encode() for i in range(300)]
    for p in payloads[:150]:
        b.publish("robot/1/pose", p)
    b.declare_token("node/b")
    for p in payloads[150:]:
        b.publish("robot/1/pose", p)
    got, sizes = [], []
    deadline = time.monotonic() + 10
    while len([d for d in got if d.kind == PUT]) < len(payloads) or not any(
        d.kind == ALIVE and d.key == "node/b" for d in got
    ):
        assert time.monotonic() < deadline, f"only {len(got)} deliveries"
        batch = a.recv_many(0.5)
        sizes.append(len(batch))
        got += batch
    assert [d for d in got if d.kind == PUT] == [Delivery(PUT, "robot/1/pose", p) for p in payloads]
    assert all(type(d) is Delivery for d in got)
    assert a.recv_many(0.05) == []  # nothing more: an empty batch after the timeout
    if a._receive is Receive.POLL:
        assert max(sizes) > 1


def test_poll_backlog_moves_into_the_bus_queue_in_order():
    """A polling node that falls behind (the ground station on a loaded machine): its Zenoh
    channel stays short (a sample waiting there keeps its batch's receive buffer alive), each
    ``recv_many`` empties it into the bus's own queue of copied deliveries and hands out at
    most ``HAND_OUT``; nothing is lost or reordered, and a liveliness event that comes while a
    backlog waits is handed out before that backlog is worked off."""
    from soundseek.runtime.transport import zenoh_bus as zb

    endpoint = free_tcp_endpoint()
    a = ZenohBus(make_config("peer", listen=[endpoint]), receive=Receive.POLL, poll=0.002)
    b = ZenohBus(make_config("peer", connect=[endpoint]))
    try:
        assert a._fifo_capacity == zb.POLL_FIFO
        a.subscribe("robot/1/pose")
        a.watch_alive("node/**")
        ready(a, b, "sub")
        n = 3 * zb.POLL_FIFO
        payloads = [f"msg-{i}".encode() for i in range(n)]
        sender = threading.Thread(target=lambda: [b.publish("robot/1/pose", p) for p in payloads])
        sender.start()  # (it waits whenever a's channel is full)
        got, sizes, backlog, alive_with_backlog = [], [], 0, None
        deadline = time.monotonic() + 30
        while len([d for d in got if d.kind == PUT]) < n or alive_with_backlog is None:
            assert time.monotonic() < deadline, f"only {len(got)} deliveries"
            batch = a.recv_many(0.5)
            sizes.append(len(batch))
            got += batch
            backlog = max(backlog, len(a._ready))
            if len(got) > zb.POLL_FIFO and not any(d.kind == ALIVE for d in got):
                if alive_with_backlog is None and a._ready:
                    b.declare_token("node/b")  # now, while a backlog waits in the queue
                    alive_with_backlog = len(a._ready)
            if alive_with_backlog is None and len(got) >= n:
                alive_with_backlog = 0  # the backlog was gone before the token could be sent
                b.declare_token("node/b")
            time.sleep(0.01)  # a slow node: the sender is ahead of it
        sender.join(10)
        while not any(d.kind == ALIVE for d in got):
            assert time.monotonic() < deadline
            got += a.recv_many(0.5)
        assert [d for d in got if d.kind == PUT] == [
            Delivery(PUT, "robot/1/pose", p) for p in payloads
        ]
        assert max(sizes) <= zb.HAND_OUT
        assert backlog > zb.POLL_FIFO  # more waited than the channel holds: in the bus's queue
        assert alive_with_backlog  # the token was declared while a backlog was queued ...
        alive_at = next(i for i, d in enumerate(got) if d.kind == ALIVE)
        assert len([d for d in got[alive_at:] if d.kind == PUT]) > 0  # ... and came before its end
    finally:
        b.close()
        a.close()


def test_take_waits_at_most_its_timeout_and_wakes_for_a_put():
    """The inbox's timed wait (issue 24's realtime hang: ``SimpleQueue.get(timeout)`` could wait
    forever after a delivery on a loaded machine; ``benchmarks/probe_simplequeue.py``): an item
    at once; on an empty queue, whether its lock is free (after a delivery) or not, Empty after
    about the timeout; a put from another thread ends the wait."""
    import queue

    from soundseek.runtime.transport.zenoh_bus import take

    q = queue.SimpleQueue()
    q.put(1)
    assert take(q, 0.5) == 1
    for _ in range(3):  # after a delivery (the lock free), then after timeouts (it held)
        t0 = time.monotonic()
        with pytest.raises(queue.Empty):
            take(q, 0.05)
        assert 0.04 <= time.monotonic() - t0 < 1.0
    q.put(2)
    assert take(q, 0.05) == 2
    threading.Timer(0.1, q.put, args=(3,)).start()
    t0 = time.monotonic()
    assert take(q, 5.0) == 3
    assert time.monotonic() - t0 < 2.0


@pytest.mark.slow
def test_take_never_hangs_on_a_loaded_core():
    """The probe of the hang (benchmarks/probe_simplequeue.py): a consumer that takes a message,
    works 200 µs and waits 20 µs on the empty inbox, on one core with three busy processes, for
    120 s. ``SimpleQueue.get(timeout)`` itself hung 10 times in 240 s so on this machine
    (benchmarks/HISTORY.md): were ``take`` no better, 120 s would show a hang with probability
    1 − e^(−5) ≈ 0.99. ``take`` must never hang."""
    r = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "probe_simplequeue.py"), "--wait", "take",
         "--seconds", "120", "--cpu", str(max(os.sched_getaffinity(0)))],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert " 0 hung" in r.stdout


def test_wildcard_subscribe(pair):
    a, b = pair
    a.subscribe("robot/*/pose")
    ready(a, b, "sub")
    for key in [
        "robot/1/pose",
        "robot/1/heading",
        "robot/2/pose",
        "robot/1/pose/extra",
        "station/pose",
        "robot/3/pose",
    ]:
        b.publish(key, key.encode())
    got = collect(a, 3, pred=lambda d: d.kind == PUT)
    assert [d.key for d in got] == ["robot/1/pose", "robot/2/pose", "robot/3/pose"]
    assert all(d.payload == d.key.encode() for d in got)
    # the non-matching keys were published before robot/3/pose on the same link
    assert a.recv(timeout=0) is None


def test_overlapping_subscriptions_deliver_once(pair):
    a, b = pair
    a.subscribe("robot/**")
    a.subscribe("robot/1/pose")
    a.subscribe("robot/1/pose")  # identical: ignored
    ready(a, b, "sub")
    for i in range(20):
        b.publish("robot/1/pose", bytes([i]))
    b.publish("robot/2/pose", b"end")
    got = collect(a, 21, pred=lambda d: d.kind == PUT)
    assert [d.payload for d in got if d.key == "robot/1/pose"] == [bytes([i]) for i in range(20)]
    assert a.recv(timeout=0.2) is None  # bounded check that no duplicate follows


def test_publish_reaches_own_subscription(pair):
    a, _ = pair
    a.subscribe("self/**")
    a.publish("self/x", b"hello")
    assert next_delivery(a, lambda d: d.kind == PUT) == Delivery(PUT, "self/x", b"hello")


def test_ordered_mode_keeps_order_across_subscriptions():
    endpoint = free_tcp_endpoint()
    with (
        ZenohBus(make_config("peer", listen=[endpoint]), receive=Receive.ORDERED) as a,
        ZenohBus(make_config("peer", connect=[endpoint])) as b,
    ):
        a.subscribe("odd")
        a.subscribe("even")
        ready(a, b, "subs")
        for i in range(400):
            b.publish("even" if i % 2 == 0 else "odd", str(i).encode())
        got = collect(a, 400, pred=lambda d: d.kind == PUT)
        assert [int(d.payload) for d in got] == list(range(400))


# --------------------------------------------------------------------------- liveliness


def test_liveliness_alive_then_gone_on_close(pair):
    a, b = pair
    a.declare_token("node/a")  # a's own token is reported to a's own watch
    a.watch_alive("node/**")
    assert await_alive(a, "node/a").key == "node/a"
    b.declare_token("node/b")
    await_alive(a, "node/b")
    b.close()
    gone = next_delivery(a, lambda d: d.kind == GONE, timeout=2.0)
    assert gone == Delivery(GONE, "node/b")


def test_liveliness_history_reports_existing_tokens(pair):
    a, b = pair
    b.declare_token("node/early")
    ready(b, a, "early")  # a now knows b's token
    a.watch_alive("node/*")
    assert await_alive(a, "node/early") == Delivery(ALIVE, "node/early")


# --------------------------------------------------------------------------- queries


def test_serve_query_round_trip(pair):
    a, b = pair
    calls = []

    def provider(key):
        calls.append(key)
        return b"map-of-" + key.encode()

    a.serve("map/a", provider)
    a.serve("map/none", lambda key: None)  # no reply, but the query is finalised
    ready(a, b, "serve")
    t0 = time.monotonic()
    replies = b.query("map/*", timeout=QUERY_TIMEOUT)
    elapsed = time.monotonic() - t0
    assert replies == [("map/a", b"map-of-map/a")]
    assert calls == ["map/a"]
    # both queryables finalised the query: the querier did not wait for its timeout
    assert elapsed < QUERY_TIMEOUT / 2, "the querier hit its timeout"
    assert b.query("map/a", timeout=2.0) == [("map/a", b"map-of-map/a")]
    assert b.query("nothing/here", timeout=2.0) == []
    # like MemoryBus, a bus does not answer its own queries
    assert a.query("map/*", timeout=0.5) == []


def test_provider_exception_still_finalises(pair):
    a, b = pair

    def broken(key):
        raise RuntimeError("boom")

    a.serve("bad/q", broken)
    ready(a, b, "serve")
    t0 = time.monotonic()
    assert b.query("bad/q", timeout=QUERY_TIMEOUT) == []
    assert time.monotonic() - t0 < QUERY_TIMEOUT / 2, "the querier hit its timeout"


# --------------------------------------------------------------------------- recv / close


def test_recv_timeout_returns_none(pair):
    a, _ = pair
    a.subscribe("quiet/**")
    assert a.recv(timeout=0) is None
    t0 = time.monotonic()
    assert a.recv(timeout=0.2) is None
    assert time.monotonic() - t0 >= 0.19  # it waited (how much longer depends on the load)


def test_close_idempotent_and_closed_behaviour():
    bus = ZenohBus(make_config("peer", listen=[free_tcp_endpoint()]))
    bus.subscribe("x/**")
    bus.declare_token("x/token")
    bus.serve("x/q", lambda k: b"1")
    bus.publish("x/y", b"1")
    bus.close()
    bus.close()
    assert bus.closed
    assert bus.recv(timeout=None) is None  # does not block once closed
    with pytest.raises(RuntimeError):
        bus.publish("x/y", b"2")
    with pytest.raises(RuntimeError):
        bus.subscribe("z/**")


def test_close_wakes_blocked_recv():
    bus = ZenohBus(make_config("peer", listen=[free_tcp_endpoint()]))
    result = []
    t = threading.Thread(target=lambda: result.append(bus.recv(timeout=None)), daemon=True)
    t.start()
    bus.close()
    t.join(timeout=5)
    assert not t.is_alive() and result == [None]


def test_direct_mode_wakes_for_other_subscriptions_and_liveliness(wait_until):
    """In direct mode the node blocks on its first subscription; a sample of another
    subscription or a liveliness change must wake it all the same (nudged). The ticker, which
    would also wake it, is stopped first: only the nudge can."""
    endpoint = free_tcp_endpoint()
    with (
        ZenohBus(make_config("peer", listen=[endpoint]), receive=Receive.DIRECT, tick=1.0) as a,
        ZenohBus(make_config("peer", connect=[endpoint])) as b,
    ):
        a.subscribe("first/key")
        a.subscribe("other/*")
        a.watch_alive("tok/**")
        ready(a, b, "direct")
        a._stop_ticker.set()
        a._ticker.join()
        result = []
        th = threading.Thread(target=lambda: result.append(a.recv(timeout=None)), daemon=True)
        th.start()
        wait_until(lambda: a._waiting, "a blocked on its first channel")
        b.publish("other/1", b"x")
        th.join(timeout=LIVENESS)
        assert result == [Delivery(PUT, "other/1", b"x")]  # woken by the nudge
        th = threading.Thread(target=lambda: result.append(a.recv(timeout=None)), daemon=True)
        th.start()
        wait_until(lambda: a._waiting, "a blocked on its first channel")
        b.declare_token("tok/b")
        th.join(timeout=LIVENESS)
        assert result[1:] == [Delivery(ALIVE, "tok/b")]
        b.publish("first/key", b"y")
        # the nudges came first on the first channel: never delivered
        assert a.recv(timeout=None) == Delivery(PUT, "first/key", b"y")


def test_direct_mode_close_wakes_blocked_recv(wait_until):
    bus = ZenohBus(make_config("peer", listen=[free_tcp_endpoint()]), receive=Receive.DIRECT)
    bus.subscribe("first/key")
    result = []
    t = threading.Thread(target=lambda: result.append(bus.recv(timeout=None)), daemon=True)
    t.start()
    wait_until(lambda: bus._waiting, "recv blocked on the first channel")
    bus.close()
    t.join(timeout=LIVENESS)
    assert not t.is_alive() and result == [None]


def test_receive_mode_and_its_settings_are_checked():
    config = make_config("peer", listen=[free_tcp_endpoint()])
    with pytest.raises(ValueError, match="not a valid Receive"):
        ZenohBus(config, receive="both")
    with pytest.raises(ValueError, match="poll"):
        ZenohBus(config, receive=Receive.POLL, poll=0)
    with pytest.raises(ValueError, match="tick"):
        ZenohBus(config, receive=Receive.DIRECT, tick=2.0)
    with ZenohBus(config, receive="direct") as bus:  # a mode's name is accepted too
        bus.subscribe("first/key")
        bus.publish("first/key", b"x")
        assert next_delivery(bus) == Delivery(PUT, "first/key", b"x")


def test_context_manager_closes():
    with ZenohBus.from_flags("peer", None, [free_tcp_endpoint()], None, lowlatency=True) as bus:
        bus.subscribe("a")
        bus.publish("a", b"x")
        assert next_delivery(bus).payload == b"x"
    assert bus.closed


# --------------------------------------------------------------------------- config helper


@pytest.mark.parametrize(
    "name,mode", [("router", "router"), ("peer", "peer"), ("client", "client")]
)
def test_deploy_configs_load(name, mode):
    path = DEPLOY / f"{name}.json5"
    config = zenoh.Config.from_file(str(path))
    assert config_mode(config) == mode
    assert config.get_json("transport/link/tx/lease") == "1000"
    assert config.get_json("scouting/multicast/enabled") == "false"
    made = make_config(None, None, None, str(path))
    assert config_mode(made) == mode
    # flags override the file
    ep = free_tcp_endpoint()
    over = make_config(None, [ep], None, str(path))
    assert config_endpoints(over, "connect") == [ep]


def test_make_config_settings():
    router = make_config("router", listen="tcp/127.0.0.1:7447", lowlatency=True)
    assert router.get_json("mode") == '"router"'
    assert router.get_json("scouting/delay") == "0"
    assert router.get_json("scouting/multicast/enabled") == "false"
    assert router.get_json("transport/unicast/lowlatency") == "true"
    assert router.get_json("transport/unicast/qos/enabled") == "false"
    assert config_endpoints(router, "listen") == ["tcp/127.0.0.1:7447"]
    assert make_config(multicast=True).get_json("scouting/multicast/enabled") == "true"
    assert config_mode(make_config()) == "peer"


def test_a_client_without_a_config_file_retries_a_lost_router_fast(tmp_path):
    fast = json.loads(make_config("client", connect="tcp/127.0.0.1:7447").get_json("connect/retry"))
    assert fast == {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
    # a config file is the user's word: its retry is kept as written (deploy's client.json5 has
    # the same fast one), and a file that sets none gets Zenoh's
    with_file = make_config(None, None, None, str(DEPLOY / "client.json5"))
    assert json.loads(with_file.get_json("connect/retry")) == fast
    bare = tmp_path / "bare.json5"
    bare.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    assert make_config(None, None, None, str(bare)).get_json(
        "connect/retry"
    ) == zenoh.Config().get_json("connect/retry")
    # peers and routers keep Zenoh's retry
    for mode in ("peer", "router"):
        assert make_config(mode).get_json("connect/retry") == zenoh.Config().get_json(
            "connect/retry"
        )


@pytest.mark.parametrize(
    "endpoint",
    [
        "foo",
        "tcp/",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:70000",
        "tcp/host:abc",
        "TCP/1.2.3.4:5",
        "tcp/:7447",
        "",
    ],
)
def test_bad_endpoint_is_a_clear_error(endpoint):
    with pytest.raises(ValueError, match="endpoint"):
        make_config("peer", connect=[endpoint])


def test_good_endpoints_accepted():
    for ep in [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "udp/10.0.0.1:7447",
        "tls/robot.local:7447",
        "tcp/0.0.0.0:7447#iface=lo",
        "unixsock-stream//tmp/z.sock",
    ]:
        assert validate_endpoint(ep) == ep


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        make_config(config_file=str(tmp_path / "missing.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', no_such_setting: 1 }")
    with pytest.raises(ValueError, match="invalid Zenoh config file"):
        make_config(config_file=str(bad))
    with pytest.raises(ValueError, match="mode"):
        make_config("bogus")
    with pytest.raises(ValueError, match="client needs a router"):
        make_config("client")


def test_argparse_flags():
    parser = add_zenoh_args(argparse.ArgumentParser())
    args = parser.parse_args(
        [
            "--mode",
            "client",
            "--connect",
            "tcp/127.0.0.1:7001",
            "--connect",
            "tcp/127.0.0.1:7002",
            "--listen",
            "tcp/127.0.0.1:0",
        ]
    )
    assert args.connect == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]
    config = config_from_args(args)
    assert config_mode(config) == "client"
    assert config_endpoints(config, "connect") == args.connect
    defaults = parser.parse_args([])
    assert config_mode(config_from_args(defaults)) == "peer"
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "bogus"])


def test_free_tcp_endpoint():
    ep = free_tcp_endpoint()
    assert ep.startswith("tcp/127.0.0.1:") and int(ep.rsplit(":", 1)[1]) > 0


# --------------------------------------------------------------------------- processes

CHILD = textwrap.dedent("""
    import os, sys
    from soundseek.runtime.transport.zconfig import make_config
    from soundseek.runtime.transport.zenoh_bus import Receive, ZenohBus
    bus = ZenohBus(make_config("peer", connect=[sys.argv[1]]))
    bus.subscribe("ctl/go")
    bus.declare_token(f"child/{os.getpid()}")     # after the subscription: parent sees both
    while True:
        d = bus.recv(timeout=10)
        if d is None:
            sys.exit("no go message")
        if d.key == "ctl/go":
            break
    for i in range(50):
        bus.publish("data/child", b"%d" % i)
    print("published", flush=True)
    while True:                                    # wait to be killed
        bus.recv(timeout=1)
""")


def test_cross_process_alive_data_gone_on_sigkill():
    endpoint = free_tcp_endpoint()
    with ZenohBus(make_config("peer", listen=[endpoint])) as parent:
        parent.subscribe("data/child")
        parent.watch_alive("child/*")
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, endpoint],
            cwd=str(REPO),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            alive = next_delivery(parent, lambda d: d.kind == ALIVE)
            assert alive.key == f"child/{child.pid}"
            parent.publish("ctl/go", b"")
            data = collect(parent, 50, pred=lambda d: d.kind == PUT)
            assert [d.payload for d in data] == [b"%d" % i for i in range(50)]
            os.kill(child.pid, signal.SIGKILL)
            gone = next_delivery(parent, lambda d: d.kind == GONE)
            assert gone.key == alive.key
        finally:
            if child.poll() is None:
                child.kill()
            out, err = child.communicate(timeout=10)
        assert child.returncode == -signal.SIGKILL, err.decode(errors="replace")


def test_process_exits_without_close():
    """An unclosed bus with callback subscriptions must not keep the interpreter alive."""
    code = textwrap.dedent("""
        from soundseek.runtime.transport.zconfig import make_config, free_tcp_endpoint
        from soundseek.runtime.transport.zenoh_bus import Receive, ZenohBus
        bus = ZenohBus(make_config("peer", listen=[free_tcp_endpoint()]))
        bus.subscribe("a/**")
        bus.watch_alive("a/**")
        bus.serve("a/q", lambda k: b"")
        raise SystemExit(3)
    """)
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=str(REPO), timeout=20, capture_output=True
    )
    assert proc.returncode == 3, proc.stderr.decode(errors="replace")


def test_router_routes_between_clients():
    endpoint = free_tcp_endpoint()
    stop = threading.Event()
    sessions = []
    thread = threading.Thread(
        target=run_router,
        daemon=True,
        args=(make_config("router", listen=[endpoint]), stop, sessions.append),
    )
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not sessions:
            assert thread.is_alive(), "router thread died"
            assert time.monotonic() < deadline, "router did not become ready"
            thread.join(timeout=0.02)
        a = ZenohBus.from_flags("client", [endpoint], None, None)
        b = ZenohBus.from_flags("client", [endpoint], None, None)
        with a, b:
            a.subscribe("via/router/**")
            a.serve("via/router/q", lambda k: b"answer")
            ready(a, b, "a")
            for i in range(100):
                b.publish("via/router/x", b"%d" % i)
            got = collect(a, 100, pred=lambda d: d.kind == PUT)
            assert [d.payload for d in got] == [b"%d" % i for i in range(100)]
            assert b.query("via/router/q", timeout=5) == [("via/router/q", b"answer")]
            b.watch_alive("ready/a")
            a.close()
            next_delivery(b, lambda d: d.kind == GONE and d.key == "ready/a")
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive()


def test_router_cli():
    """``soundseek router --listen ...`` prints where it listens and stops on SIGTERM."""
    endpoint = free_tcp_endpoint()
    proc = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "router", "--listen", endpoint],
        cwd=str(REPO),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert "listening on" in line and endpoint in line, line
        with (
            ZenohBus.from_flags("client", [endpoint], None, None) as c1,
            ZenohBus.from_flags("client", [endpoint], None, None) as c2,
        ):
            c1.declare_token("cli/c1")
            c2.watch_alive("cli/*")
            await_alive(c2, "cli/c1")
        # a second router on the same port: a one-line error, not a traceback
        second = _cli("router", "--listen", endpoint, timeout=30)
        assert second.returncode == 1
        assert second.stderr.startswith("soundseek router: cannot start: "), second.stderr
        assert "Traceback" not in second.stderr
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)

"""Tests of the network-namespace harness in ``tests/netns.py``.

They build small isolated virtual LANs (root + iproute2 needed; otherwise the
whole module is skipped with the reason) and check: TCP between hosts over
their namespace addresses, that the root namespace gets no address/route/link
for the LAN, that teardown leaves nothing behind even on exceptions, that
netem loss cuts and restores a link (skipped when the kernel lacks sch_netem),
and that two Zenoh peers in different hosts exchange a message.

No packet is ever sent from the root namespace: its default route leads to a
real network.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import subprocess
import sys
import textwrap
import time

import netns  # (helper module beside this file)
import pytest

pytestmark = [pytest.mark.netns, pytest.mark.needs("netns")]

ECHO_PORT = 9009

ECHO_SERVER = textwrap.dedent("""
    import socket, sys
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((sys.argv[1], int(sys.argv[2])))
    s.listen(8)
    print("READY", flush=True)
    while True:
        c, _ = s.accept()
        with c:
            c.settimeout(5)
            c.sendall(c.recv(65536))
""")

ECHO_CLIENT = textwrap.dedent("""
    import socket, sys
    addr, port, msg, timeout = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4])
    try:
        with socket.create_connection((addr, port), timeout=timeout) as c:
            c.sendall(msg.encode())
            print(c.recv(65536).decode(), end="", flush=True)
    except OSError as exc:
        print(f"ERROR {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        sys.exit(2)
""")


def _start_echo_server(host: netns.Host) -> subprocess.Popen:
    proc = host.popen(
        [sys.executable, "-c", ECHO_SERVER, host.addr, str(ECHO_PORT)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    netns.wait_for_output(proc, "READY", timeout=10)
    return proc


def _echo(client: netns.Host, server: netns.Host, *, connect_timeout: float = 3.0):
    msg = f"hello-{secrets.token_hex(4)}"
    res = client.run(
        [sys.executable, "-c", ECHO_CLIENT, server.addr, str(ECHO_PORT), msg, str(connect_timeout)],
        timeout=connect_timeout + 10,
    )
    return msg, res


def test_tcp_echo_between_hosts():
    with netns.virtual_lan(2) as hosts:
        h0, h1 = hosts
        assert h0.addr != h1.addr
        assert {ipaddress.ip_address(h.addr) for h in hosts} <= set(
            ipaddress.ip_network(netns.DEFAULT_SUBNET)
        )
        _start_echo_server(h0)
        msg, res = _echo(h1, h0)
        assert res.returncode == 0, res.stderr
        assert res.stdout == msg


def _root_state():
    ip = netns._ip_bin()
    links = {
        l["ifname"]
        for l in json.loads(
            subprocess.run(
                [ip, "-j", "link", "show"], capture_output=True, text=True, check=True
            ).stdout
        )
    }
    addrs = [
        a["local"]
        for l in json.loads(
            subprocess.run(
                [ip, "-j", "addr", "show"], capture_output=True, text=True, check=True
            ).stdout
        )
        for a in l.get("addr_info", [])
        if "local" in a
    ]
    routes = [
        r["dst"]
        for family in ("-4", "-6")
        for r in json.loads(
            subprocess.run(
                [ip, family, "-j", "route", "show", "table", "all"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
    ]
    return links, addrs, routes


def test_root_namespace_gets_no_link_address_or_route():
    subnet = ipaddress.ip_network(netns.DEFAULT_SUBNET)
    links_before, _, _ = _root_state()
    with netns.virtual_lan(2) as hosts:
        links, addrs, routes = _root_state()
        assert links == links_before, f"new links in the root namespace: {links ^ links_before}"
        assert not [
            a
            for a in addrs
            if ipaddress.ip_address(a).version == 4 and ipaddress.ip_address(a) in subnet
        ]
        for dst in routes:
            if dst == "default":
                continue
            net = ipaddress.ip_network(
                dst if "/" in dst else f"{dst}/{32 if '.' in dst else 128}", strict=False
            )
            assert not (net.version == 4 and net.overlaps(subnet)), f"root has a route to {dst}"
        # The hosts, in turn, know only their LAN: no default route out.
        for h in hosts:
            res = h.run([netns._ip_bin(), "-4", "-j", "route", "show"], timeout=5, check=True)
            dsts = {r["dst"] for r in json.loads(res.stdout)}
            assert dsts == {str(subnet)}, dsts


def test_teardown_removes_everything_even_on_exception():
    names = []
    procs = []
    with pytest.raises(RuntimeError, match="boom"):
        with netns.virtual_lan(2) as hosts:
            names = [h.name for h in hosts]
            assert set(names) <= set(netns.list_namespaces())
            procs = [h.popen([sys.executable, "-c", "import time; time.sleep(60)"]) for h in hosts]
            raise RuntimeError("boom")
    left = set(netns.list_namespaces())
    assert not [n for n in left if n.startswith(names[0].rsplit("-", 1)[0])], left
    for n in names:
        assert not os.path.exists(f"/run/netns/{n}")
    for p in procs:
        assert p.returncode is not None, "process survived teardown"


def test_netem_fails_clearly_or_clears_without_netem():
    """Clearing impairments works everywhere; impairing raises if netem is missing."""
    with netns.virtual_lan(1) as (h0,):
        netns.netem(h0)  # all zero: delete root qdisc; a no-op on a fresh link
        if netns.netem_unavailable_reason() is not None:
            with pytest.raises(netns.NetnsError):
                netns.netem(h0, loss_pct=100)
        with pytest.raises(ValueError):
            netns.netem(h0, loss_pct=101)


@pytest.mark.needs("netem")
def test_netem_total_loss_cuts_link_and_zero_restores_it():
    with netns.virtual_lan(2) as (h0, h1):
        _start_echo_server(h0)
        msg, res = _echo(h1, h0)
        assert res.returncode == 0 and res.stdout == msg, res.stderr

        netns.netem(h0, loss_pct=100)  # server's replies (SYN-ACK) are dropped
        t0 = time.monotonic()
        _, res = _echo(h1, h0, connect_timeout=1.0)
        assert res.returncode != 0, "connect succeeded despite 100% loss"
        assert time.monotonic() - t0 < 8

        netns.netem(h0)  # back to the default qdisc
        msg, res = _echo(h1, h0)
        assert res.returncode == 0 and res.stdout == msg, res.stderr

        netns.netem(h0, delay_ms=150)
        t0 = time.monotonic()
        msg, res = _echo(h1, h0)
        assert res.returncode == 0 and res.stdout == msg, res.stderr
        # connect (1 RTT) + request/reply (1 RTT), each >= 150 ms one way
        assert time.monotonic() - t0 >= 0.3


ZENOH_SUB = textwrap.dedent("""
    import json, sys, threading, zenoh
    addr, key = sys.argv[1], sys.argv[2]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{addr}:7447"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    got = threading.Event()
    def on_sample(sample):
        print("GOT", sample.payload.to_string(), flush=True)
        got.set()
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key, on_sample)
        print("READY", flush=True)
        sys.exit(0 if got.wait(30) else 3)
""")

ZENOH_PUB = textwrap.dedent("""
    import json, sys, time, zenoh
    peer, key, payload = sys.argv[1], sys.argv[2], sys.argv[3]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/{peer}:7447"]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:   # until the test kills us
            session.put(key, payload)
            time.sleep(0.05)
""")


def test_zenoh_peers_in_two_hosts_exchange_a_message():
    key = "ssk/netns-test/ping"
    payload = f"hello-{secrets.token_hex(4)}"
    with netns.virtual_lan(2) as (h0, h1):
        sub = h0.popen(
            [sys.executable, "-c", ZENOH_SUB, h0.addr, key],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        netns.wait_for_output(sub, "READY", timeout=15)
        h1.popen(
            [sys.executable, "-c", ZENOH_PUB, h0.addr, key, payload],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        out = netns.wait_for_output(sub, f"GOT {payload}", timeout=15)
        assert f"GOT {payload}" in out
        assert sub.wait(timeout=10) == 0

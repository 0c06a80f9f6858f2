"""The secured deployment: certificates, mutual TLS, and the router's access control (ACL).

A real router process runs the generated configuration (``soundseek certs`` → DIR/zenoh/
router.json5) on a loopback TLS port; clients open sessions with the run's identities and try
what each may and may not do. Readiness is awaited on messages that must arrive (never on a
fixed sleep): a forged message published *before* a legitimate one on the same session and
subscriber would have arrived first.
"""

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from support import run_soundseek as _cli

from soundseek.core import wire
from soundseek.core.bus import ALIVE, PUT, key_matches
from soundseek.runtime.orchestration.group import ProcessGroup
from soundseek.runtime.orchestration.launcher import wait_port
from soundseek.runtime.transport import secure, zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus

RUN = "sec"
P = wire.prefix(RUN)
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    r = _cli(
        "certs",
        "--out",
        str(d),
        "--agents",
        "4",
        "--ip",
        "10.1.2.3",
        "--dns",
        "router.example",
        "--run",
        RUN,
    )
    assert r.returncode == 0, r.stderr
    return d


@pytest.fixture(scope="module")
def router(certs, tmp_path_factory):
    """A router process with the generated router.json5 (TLS, mTLS, ACL for run RUN)."""
    out = tmp_path_factory.mktemp("router")
    endpoint = zconfig.free_tcp_endpoint(protocol="tls")
    launch = ProcessGroup(out / "logs")
    proc = launch.start(
        "router",
        ["router", "--config", str(certs / "zenoh" / "router.json5"), "--listen", endpoint],
    )
    try:
        wait_port(endpoint, proc=proc)
        yield endpoint
    finally:
        launch.stop()


class Client:
    """A ZenohBus with one identity that keeps everything it receives."""

    def __init__(self, endpoint, certs, identity, config_file=None):
        tls = secure.tls_files(certs, identity) if identity and not config_file else None
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, config_file, tls=tls))
        self.got = []

    def pump(self):
        d = self.bus.recv(0.02)
        while d is not None:
            self.got.append(d)
            d = self.bus.recv(0)

    def puts(self, key=None):
        return [d for d in self.got if d.kind == PUT and (key is None or d.key == key)]

    def close(self):
        self.bus.close()


@pytest.fixture
def clients(router, certs):
    opened = []

    def open_client(identity, config_file=None):
        c = Client(router, certs, identity, config_file)
        opened.append(c)
        return c

    yield open_client
    for c in opened:
        c.close()


def _until(pred, clients, limit=10.0, action=None):
    """Pump ``clients`` until ``pred()``; ``action()`` (e.g. a publication) runs every 50 ms."""
    deadline = time.monotonic() + limit
    last = 0.0
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        if action is not None and time.monotonic() - last > 0.05:
            action()
            last = time.monotonic()
        for c in clients:
            c.pump()
    for c in clients:  # let anything still on its way in
        c.pump()


# ------------------------------------------------------------------ certificates
def test_certs_one_identity_per_process(certs):
    names = [
        "router",
        "world",
        "ground-station",
        "agent-0",
        "agent-1",
        "agent-2",
        "agent-3",
        "tool",
    ]
    assert secure.missing_certs(certs, 4) == []
    for name in names:
        assert secure.common_name(certs / f"{name}.pem") == name
        assert stat.S_IMODE(os.stat(certs / f"{name}.key").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(certs / "ca.key").st_mode) == 0o600
    assert (certs / ".gitignore").read_text().strip().endswith("*")

    from cryptography import x509

    cert = x509.load_pem_x509_certificate((certs / "router.pem").read_bytes())
    alt = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(ip) for ip in alt.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.1.2.3"}
    assert set(alt.get_values_for_type(x509.DNSName)) == {"localhost", "router.example"}
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    cert.verify_directly_issued_by(ca)
    # again: everything still valid is kept, the new agent is added
    report = secure.make_certs(certs, 5, ips=["10.1.2.3"], dns=["router.example"])
    assert report.pop("agent-4") == "created"
    assert set(report.values()) == {"kept"}
    (certs / "agent-4.pem").unlink()
    (certs / "agent-4.key").unlink()


def test_git_ignores_the_default_certs_directory():
    r = subprocess.run(["git", "check-ignore", "-q", "deploy/secure/certs/ca.key"], cwd=ROOT)
    assert r.returncode == 0


def test_static_examples_are_what_the_code_generates(tmp_path):
    secure.write_examples(tmp_path)
    made = sorted((tmp_path / "deploy" / "secure" / "zenoh").glob("*.json5"))
    shipped = ROOT / "deploy" / "secure" / "zenoh"
    assert [p.name for p in made] == sorted(p.name for p in shipped.glob("*.json5"))
    for p in made:
        assert p.read_text() == (shipped / p.name).read_text(), p.name
        zenoh.Config.from_file(str(shipped / p.name))  # and Zenoh accepts them


# ------------------------------------------------------------------ the ACL on paper
def _allowed(acl, identity, flow, message, key):
    policy = next((p for p in acl["policies"] if identity in p["subjects"]), None)
    if policy is None:
        return False
    rules = {r["id"]: r for r in acl["rules"]}
    return any(
        flow in rules[rid]["flows"]
        and message in rules[rid]["messages"]
        and any(key_matches(k, key) for k in rules[rid]["key_exprs"])
        for rid in policy["rules"]
    )


def test_acl_grants_each_key_to_its_owner_only():
    acl = secure.access_control(RUN, 4)
    assert acl["default_permission"] == "deny"
    ids = secure.identities(4)
    owner = {
        wire.key_world_state(RUN): "world",
        wire.key_world_end(RUN): "world",
        wire.key_world_log(RUN): "world",
    }
    for a in range(4):
        owner[wire.key_sense(RUN, a)] = "world"
        for key in (wire.key_cmd, wire.key_status, wire.key_final, wire.key_reading, wire.key_map):
            owner[key(RUN, a)] = f"agent-{a}"
    for key, who in owner.items():
        assert [i for i in ids if _allowed(acl, i, "ingress", "put", key)] == [who], key
        assert _allowed(acl, "ground-station", "egress", "put", key)
        assert _allowed(acl, "tool", "egress", "put", key)
    # an agent hears its own sensing only, and its peers' maps and readings
    assert _allowed(acl, "agent-1", "egress", "put", wire.key_sense(RUN, 1))
    assert not _allowed(acl, "agent-1", "egress", "put", wire.key_sense(RUN, 2))
    assert _allowed(acl, "agent-1", "egress", "put", wire.key_map(RUN, 3))
    assert _allowed(acl, "agent-1", "egress", "put", wire.key_reading(RUN, 0))
    assert not _allowed(acl, "agent-1", "egress", "put", wire.key_cmd(RUN, 0))
    # queryables and tokens: each on its own keys
    assert _allowed(acl, "agent-1", "ingress", "declare_queryable", wire.key_map_query(RUN, 1))
    assert not _allowed(acl, "agent-1", "ingress", "declare_queryable", wire.key_map_query(RUN, 2))
    assert _allowed(acl, "agent-1", "ingress", "liveliness_token", f"{P}/alive/agent/1/77")
    assert not _allowed(acl, "agent-1", "ingress", "liveliness_token", f"{P}/alive/agent/2/77")
    assert not _allowed(acl, "agent-1", "ingress", "liveliness_token", f"{P}/alive/gs/0/77")
    # the tool and the router identity publish, declare and answer nothing
    for message in ("put", "delete", "declare_queryable", "reply", "query", "liveliness_token"):
        for key in [*owner, f"{P}/alive/tool/0/1", f"{P}/map/replica/1"]:
            assert not _allowed(acl, "tool", "ingress", message, key)
            assert not _allowed(acl, "router", "ingress", message, key)
    # another run's keys are nobody's
    assert not any(_allowed(acl, i, "ingress", "put", wire.key_cmd("other", 1)) for i in ids)


def test_tls_settings_refuse_plain_endpoints(certs):
    files = secure.tls_files(certs, "agent-0")
    with pytest.raises(ValueError, match="tls/HOST:PORT"):
        zconfig.make_config("client", ["tcp/127.0.0.1:7447"], None, None, tls=files)
    with pytest.raises(ValueError, match="needs TLS"):
        zconfig.make_config("router", None, ["tcp/127.0.0.1:7447"], None, acl={})
    with pytest.raises(secure.SecureError, match="not found"):
        secure.TlsFiles(files.ca, files.cert, str(certs / "nope.key")).check()


# ------------------------------------------------------------------ on a live router
def test_client_without_a_valid_certificate_is_refused_at_open(router, certs, tmp_path):
    with pytest.raises(zenoh.ZError):
        ZenohBus(zconfig.make_config("client", [router], None, None))  # no certificate
    with pytest.raises(zenoh.ZError):  # plain tcp
        ZenohBus(zconfig.make_config("client", [router.replace("tls/", "tcp/")], None, None))
    # a certificate named like an agent, from another CA
    secure.make_certs(tmp_path / "foreign", 2)
    foreign = secure.tls_files(tmp_path / "foreign", "agent-1")
    with pytest.raises(zenoh.ZError):
        ZenohBus(zconfig.make_config("client", [router], None, None, tls=foreign))
    # the right CA, but another identity's certificate with this identity's key
    stolen = secure.TlsFiles(
        str(certs / "ca.pem"), str(certs / "world.pem"), str(certs / "agent-1.key")
    )
    with pytest.raises(zenoh.ZError):
        ZenohBus(zconfig.make_config("client", [router], None, None, tls=stolen))


def test_the_router_refuses_a_client_that_trusts_the_runs_ca_without_its_certificate(
    router, certs, tmp_path
):
    """The refusals above could be the client's own (it trusts another CA, or none, so it
    rejects the router's certificate). Here every client trusts the run's CA, so it accepts the
    router: what refuses it is the router's mutual TLS."""
    ca = str(certs / "ca.pem")
    # the control: the same construction with a certificate of the run opens
    ZenohBus(
        zconfig.make_config("client", [router], None, None, tls=secure.tls_files(certs, "agent-1"))
    ).close()
    # a certificate named like an agent, signed by another CA
    secure.make_certs(tmp_path / "foreign", 2)
    foreign = secure.tls_files(tmp_path / "foreign", "agent-1")
    presented = secure.TlsFiles(ca, foreign.cert, foreign.key)
    with pytest.raises(zenoh.ZError, match="(?i)open|connect|tls|handshake"):
        ZenohBus(zconfig.make_config("client", [router], None, None, tls=presented))
    # no certificate at all
    bare = zconfig.make_config("client", [router], None, None)
    bare.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(ca))
    with pytest.raises(zenoh.ZError, match="(?i)open|connect|tls|handshake"):
        ZenohBus(bare)


def test_an_agent_cannot_speak_for_another(clients, certs):
    world, gs, a2 = (clients(i) for i in ("world", "ground-station", "agent-2"))
    # agent 1 from its generated config file (DIR/zenoh/agent-1.json5) instead of flags
    a1 = clients("agent-1", str(certs / "zenoh" / "agent-1.json5"))
    world.bus.subscribe(f"{P}/agent/*/cmd")
    world.bus.watch_alive(f"{P}/alive/**")
    gs.bus.subscribe(f"{P}/**")
    a2.bus.subscribe(wire.key_sense(RUN, 2))
    a1.bus.subscribe(wire.key_sense(RUN, 2))  # eavesdropping on agent 2's sensing

    def forge_then_speak():
        for _ in range(3):
            a1.bus.publish(wire.key_cmd(RUN, 2), b"forged cmd")
            a1.bus.publish(wire.key_sense(RUN, 2), b"forged sense")
            a1.bus.session.put(wire.key_cmd(RUN, 2), b"forged cmd, raw")
            a1.bus.session.put(wire.key_world_state(RUN), b"forged state, raw")
        a1.bus.publish(wire.key_cmd(RUN, 1), b"own cmd")

    own = wire.key_cmd(RUN, 1)
    _until(
        lambda: len(world.puts(own)) >= 3 and len(gs.puts(own)) >= 3,
        [world, gs, a1, a2],
        action=forge_then_speak,
    )
    for c in (world, gs):
        assert {d.key for d in c.puts()} == {own}, [d.key for d in c.puts()]
    # the world's sensing reaches agent 2, not agent 1
    sense2 = wire.key_sense(RUN, 2)
    _until(
        lambda: len(a2.puts(sense2)) >= 3 and len(gs.puts(sense2)) >= 3,
        [world, gs, a1, a2],
        action=lambda: world.bus.publish(sense2, b"sense 2"),
    )
    assert {d.payload for d in a2.puts(sense2)} == {b"sense 2"}
    # a1's own publications are delivered inside its session (as MemoryBus does): only those
    assert {d.payload for d in a1.puts(sense2)} <= {b"forged sense"}
    # liveliness: its own token is seen, a forged one for agent 2 is not
    a1.bus.declare_token(f"{P}/alive/agent/2/666")
    a1.bus.declare_token(f"{P}/alive/agent/1/123")
    _until(lambda: any(d.key.endswith("/agent/1/123") for d in world.got), [world])
    assert not any(d.kind == ALIVE and "/agent/2/" in d.key for d in world.got)


def test_queries_reach_peers_only_on_their_own_keys(clients):
    gs, a1, a2, a3 = (clients(i) for i in ("ground-station", "agent-1", "agent-2", "agent-3"))
    a1.bus.serve(wire.key_map_query(RUN, 1), lambda _k: b"replica of 1")
    a1.bus.serve(wire.key_map_query(RUN, 2), lambda _k: b"replica of 2, forged")
    deadline = time.monotonic() + 10
    while True:  # a queryable declaration reaches the router asynchronously
        replies = a2.bus.query(f"{P}/map/replica/*", timeout=1.0)
        if replies or time.monotonic() > deadline:
            break
    assert replies == [(wire.key_map_query(RUN, 1), b"replica of 1")]
    assert gs.bus.query(f"{P}/map/replica/*", timeout=1.0) == replies
    assert a3.bus.query(wire.key_map_query(RUN, 2), timeout=0.5) == []


def test_the_tool_identity_may_only_subscribe(clients):
    world, gs, tool = (clients(i) for i in ("world", "ground-station", "tool"))
    gs.bus.subscribe(f"{P}/**")
    tool.bus.subscribe(f"{P}/**")
    state = wire.key_world_state(RUN)

    def tool_then_world():
        tool.bus.publish(state, b"from the tool")
        tool.bus.publish(wire.key_cmd(RUN, 0), b"from the tool")
        tool.bus.session.put(wire.key_world_end(RUN), b"from the tool, raw")
        world.bus.publish(state, b"from the world")

    _until(
        lambda: (
            len(gs.puts(state)) >= 3
            and any(d.payload == b"from the world" for d in tool.puts(state))
        ),
        [world, gs, tool],
        action=tool_then_world,
    )
    assert {d.payload for d in gs.puts()} == {b"from the world"}
    tool.bus.serve(wire.key_map_query(RUN, 0), lambda _k: b"tool answer")
    assert gs.bus.query(f"{P}/map/replica/*", timeout=0.5) == []
    assert tool.bus.query(f"{P}/**", timeout=0.5) == []


# ------------------------------------------------------------------ a whole secured run
@pytest.mark.slow
def test_secure_run_has_the_memory_digest(tmp_path):
    # a run name and a team size other than the defaults: the ACL is generated from both
    args = [
        "--scenario",
        "multi",
        "--agents",
        "2",
        "--duration",
        "6",
        "--seed",
        "4",
        "--run",
        "field-7",
    ]
    cmd = [sys.executable, "-m", "soundseek", "run", *args]
    t0 = time.monotonic()
    memory = subprocess.Popen(
        [*cmd, "--bus", "memory", "--out", str(tmp_path / "m")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    z = subprocess.run(
        [*cmd, "--bus", "zenoh", "--secure", "--out", str(tmp_path / "z")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    t_zenoh = time.monotonic() - t0
    m_out, _ = memory.communicate(timeout=300)
    assert z.returncode == 0, z.stderr
    assert memory.returncode == 0, m_out
    sz = json.loads((tmp_path / "z" / "summary.json").read_text())
    sm = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert sz["bus"] == "zenoh" and sz["digest"] == sm["digest"]
    assert sz["messages_total"]["missed"] == 0 and sz["messages_total"]["rejected"] == 0
    assert sz["agents_reporting"] == [0, 1]
    assert secure.missing_certs(tmp_path / "z" / "secure", 2) == []
    router_log = (tmp_path / "z" / "logs" / "router.log").read_text()
    assert "listening on tls/127.0.0.1:" in router_log
    print(f"secured zenoh run: {t_zenoh:.1f} s wall")


def test_secure_run_with_too_few_certificates_says_what_to_do(tmp_path, certs, capsys):
    from soundseek.app.cli import main

    rc = main(
        [
            "run",
            "--scenario",
            "multi",
            "--agents",
            "6",
            "--bus",
            "zenoh",
            "--certs",
            str(certs),
            "--out",
            str(tmp_path / "z"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2  # EXIT_USAGE: bad input, said before anything starts
    assert "agent-4, agent-5" in err and "soundseek certs" in err
    with pytest.raises(SystemExit, match="--bus zenoh"):
        main(["run", "--scenario", "multi", "--secure", "--out", str(tmp_path / "m")])


def test_router_certificate_names_the_address_clients_use(tmp_path):
    """--ip puts another address in the router's certificate; without it clients refuse it."""
    import socket

    try:
        with socket.socket() as s:
            s.bind(("127.0.0.2", 0))
    except OSError:
        pytest.skip("127.0.0.2 is not a loopback address here")
    import threading

    from soundseek.runtime.transport.router import run_router

    d = tmp_path / "certs"
    secure.make_certs(d, 1)

    def connects() -> bool:
        endpoint = zconfig.free_tcp_endpoint("127.0.0.2", protocol="tls")
        config = zconfig.make_config(
            "router",
            None,
            [endpoint],
            None,
            tls=secure.tls_files(d, "router"),
            acl=secure.access_control(RUN, 1),
        )
        stop, ready = threading.Event(), threading.Event()
        thread = threading.Thread(target=run_router, args=(config, stop, lambda _s: ready.set()))
        thread.start()
        try:
            assert ready.wait(10)
            try:
                ZenohBus(
                    zconfig.make_config(
                        "client", [endpoint], None, None, tls=secure.tls_files(d, "world")
                    )
                ).close()
                return True
            except zenoh.ZError:
                return False
        finally:
            stop.set()
            thread.join(10)

    assert not connects()  # the certificate names 127.0.0.1 only
    report = secure.make_certs(d, 1, ips=["127.0.0.2"])
    assert report["router"] == "created" and report["world"] == "kept"
    assert connects()


def test_a_process_warns_when_its_certificate_is_another_identity(certs):
    files = secure.tls_files(certs, "agent-0")
    assert secure.identity_warning(files, "agent-0") is None
    assert "rights of agent-0 only" in secure.identity_warning(files, "agent-1")

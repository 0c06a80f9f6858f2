"""A secured deployment: a development CA, one certificate per process, and the router's ACL.

Every process of a run gets its own identity, the common name (CN) of its certificate:
``router``, ``world``, ``ground-station``, ``agent-0`` … ``agent-(N-1)``, and ``tool`` for outside
tools that may only subscribe. :func:`make_certs` creates the CA and the certificates (EC P-256,
PEM) with the ``cryptography`` package (the optional extra ``soundseek[secure]``);
:func:`access_control` writes the router's Zenoh ``access_control`` section for a run name and
team size: deny by default, and for each identity exactly the keys it publishes, subscribes to,
queries, answers and declares liveliness tokens on (see ``deploy/secure/README.md``).
The router enforces it on mutual-TLS links, where it reads the CN of each client's certificate.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from soundseek.core import wire

CA = "ca"  #: DIR/ca.pem (public, every host), DIR/ca.key (stays private)
ROUTER = "router"
WORLD = "world"
GROUND_STATION = "ground-station"
TOOL = "tool"  #: outside tools (progress follower, viewers, status): listen only
DEFAULT_DAYS = 365
DEFAULT_DNS = ("localhost",)
DEFAULT_IPS = ("127.0.0.1",)

INSTALL_HINT = (
    "the 'cryptography' package is needed to make certificates: "
    "pip install 'soundseek[secure]' (or pip install cryptography)"
)


class SecureError(ValueError):
    """Certificates that cannot be made or used (the text says why and what to do)."""


def agent_identity(agent: int) -> str:
    return f"agent-{int(agent)}"


def identities(n_agents: int) -> list:
    """Every identity of a run with ``n_agents`` agents, the router first."""
    if n_agents < 1 or n_agents > wire.MAX_AGENTS:
        raise SecureError(f"the number of agents must be in 1..{wire.MAX_AGENTS}, not {n_agents}")
    return [ROUTER, WORLD, GROUND_STATION, *(agent_identity(a) for a in range(n_agents)), TOOL]


def process_identity(process: str, agent: int | None = None) -> str:
    """The default identity of a soundseek process (``agent`` needs its id)."""
    if process == "agent":
        if agent is None:
            raise SecureError("an agent's identity needs its id")
        return agent_identity(agent)
    names = {"world": WORLD, "ground-station": GROUND_STATION, "router": ROUTER, "tool": TOOL}
    if process not in names:
        raise SecureError(f"no identity for process {process!r}")
    return names[process]


@dataclass(frozen=True)
class TlsFiles:
    """The three files a process needs: the CA's certificate and its own certificate and key."""

    ca: str
    cert: str
    key: str

    def check(self) -> TlsFiles:
        for what, path in (
            ("CA certificate", self.ca),
            ("certificate", self.cert),
            ("private key", self.key),
        ):
            if not os.path.isfile(path):
                raise SecureError(f"TLS {what} not found: {path}")
        return self


def tls_files(certs_dir, identity: str) -> TlsFiles:
    """The files of ``identity`` in a directory made by :func:`make_certs` (not checked)."""
    d = Path(certs_dir)
    return TlsFiles(str(d / f"{CA}.pem"), str(d / f"{identity}.pem"), str(d / f"{identity}.key"))


def missing_certs(certs_dir, n_agents: int) -> list:
    """Identities of a run whose certificate or key is not in ``certs_dir`` (``ca`` for the CA)."""
    d = Path(certs_dir)
    out = [] if (d / f"{CA}.pem").is_file() else [CA]
    for name in identities(n_agents):
        if not ((d / f"{name}.pem").is_file() and (d / f"{name}.key").is_file()):
            out.append(name)
    return out


def have_cryptography() -> bool:
    try:
        import cryptography  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------ certificates
def make_certs(
    out,
    n_agents: int = 4,
    ips: Sequence[str] = (),
    dns: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    force: bool = False,
) -> dict:
    """Create (or complete) a development CA and one certificate+key per identity in ``out``.

    An existing CA (``ca.pem`` + ``ca.key``) is kept, and so is every certificate it signed that
    is still valid for a day and, for the router, names every requested address; anything else
    is (re)issued. ``force`` makes a new CA and everything. The router's certificate carries
    subjectAltName IP:127.0.0.1 and DNS:localhost plus ``ips`` and ``dns`` (the addresses other
    hosts use to reach it). Keys are written with mode 0600; the directory gets a
    ``.gitignore`` of ``*`` so that nothing in it can be committed by accident. Returns
    ``{identity: "kept" | "created"}`` (``ca`` included).
    """
    if not have_cryptography():
        raise SecureError(INSTALL_HINT)
    from cryptography.hazmat.primitives.asymmetric import ec

    names = identities(n_agents)
    if days < 1:
        raise SecureError("--days must be at least 1")
    ip_list = _check_ips([*DEFAULT_IPS, *ips])
    dns_list = _check_dns([*DEFAULT_DNS, *dns])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        os.chmod(out, 0o700)
    except OSError:
        pass
    gitignore = out / ".gitignore"
    if not gitignore.exists():
        gitignore.write_text("# generated keys and certificates: never commit them\n*\n")

    report = {}
    ca_cert, ca_key = (None, None) if force else _load_ca(out)
    if ca_cert is None:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_cert = _issue_ca(ca_key, days=max(days, 2))
        _write_key(out / f"{CA}.key", ca_key)
        _write_cert(out / f"{CA}.pem", ca_cert)
        report[CA] = "created"
        force = True  # a new CA invalidates every old certificate
    else:
        report[CA] = "kept"
    for name in names:
        sans = (ip_list, dns_list) if name == ROUTER else ((), (name,))
        if not force and _still_good(out / f"{name}.pem", out / f"{name}.key", ca_cert, sans):
            report[name] = "kept"
            continue
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _issue_leaf(name, key, ca_cert, ca_key, sans, days)
        _write_key(out / f"{name}.key", key)
        _write_cert(out / f"{name}.pem", cert)
        report[name] = "created"
    return report


def _check_ips(values: Iterable[str]) -> list:
    out = []
    for v in values:
        try:
            ip = ipaddress.ip_address(v)
        except ValueError:
            raise SecureError(f"--ip {v!r} is not an IP address") from None
        if ip not in out:
            out.append(ip)
    return out


def _check_dns(values: Iterable[str]) -> list:
    out = []
    for v in values:
        labels = v.split(".")
        if (
            not v
            or len(v) > 253
            or not all(
                label
                and len(label) <= 63
                and label.replace("-", "").isalnum()
                and label.isascii()
                and not label.startswith("-")
                for label in labels
            )
        ):
            raise SecureError(f"--dns {v!r} is not a DNS name")
        if v not in out:
            out.append(v)
    return out


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.timezone.utc)


def _not_after(cert) -> datetime.datetime:
    """End of validity, timezone-aware (``not_valid_after_utc`` is cryptography >= 42)."""
    end = getattr(cert, "not_valid_after_utc", None)
    if end is None:
        end = cert.not_valid_after.replace(tzinfo=datetime.timezone.utc)
    return end


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "soundseek"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _issue_ca(key, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    now = _now()
    name = _name("soundseek development CA")
    return (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )


def _issue_leaf(cn: str, key, ca_cert, ca_key, sans, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ips, dns = sans
    now = _now()
    not_after = min(now + datetime.timedelta(days=days), _not_after(ca_cert))
    alt = [x509.IPAddress(ip) for ip in ips] + [x509.DNSName(d) for d in dns]
    ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    return (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=False,
                crl_sign=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        # both: a process is a TLS client of the router, and may also listen (peer mode)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski), critical=False
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )


def _load_ca(out: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    cert_path, key_path = out / f"{CA}.pem", out / f"{CA}.key"
    if not (cert_path.is_file() and key_path.is_file()):
        if cert_path.is_file() or key_path.is_file():
            raise SecureError(
                f"{out} holds only half of a CA (ca.pem and ca.key go together); "
                "remove it or pass --force to start a new CA"
            )
        return None, None
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise SecureError(
            f"cannot read the CA in {out}: {exc}; pass --force to start a new CA"
        ) from None
    if _not_after(cert) < _now() + datetime.timedelta(days=1):
        return None, None  # expired (or about to): a new CA
    return cert, key


def _still_good(cert_path: Path, key_path: Path, ca_cert, sans) -> bool:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    if not (cert_path.is_file() and key_path.is_file()):
        return False
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        cert.verify_directly_issued_by(ca_cert)
    except Exception:  # unreadable, foreign or tampered: issue a new one
        return False
    if cert.public_key().public_numbers() != key.public_key().public_numbers():
        return False
    if _not_after(cert) < _now() + datetime.timedelta(days=1):
        return False
    try:
        alt = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    ips, dns = sans
    return set(ips) <= set(alt.get_values_for_type(x509.IPAddress)) and set(dns) <= set(
        alt.get_values_for_type(x509.DNSName)
    )


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    _write(path, data, 0o600)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    _write(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _write(path: Path, data: bytes, mode: int) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def common_name(cert_path) -> str:
    """The CN of a PEM certificate (to check which identity a file holds)."""
    if not have_cryptography():
        raise SecureError(INSTALL_HINT)
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def identity_warning(files: TlsFiles, expected: str) -> str | None:
    """A warning when the certificate in ``files`` is not ``expected``'s (None if it is, or if
    it cannot be read here): the router would give the process the other identity's rights."""
    if not have_cryptography():
        return None
    try:
        cn = common_name(files.cert)
    except Exception:  # unreadable: Zenoh says so at open
        return None
    if cn == expected:
        return None
    return (
        f"{files.cert} is the certificate of {cn}, not of {expected}: the router's access "
        f"control gives this process the rights of {cn} only"
    )


# ------------------------------------------------------------------ access control
# What a client may do, as Zenoh ACL rules on the router. "ingress" rules act on messages from
# the client (what it publishes, declares, asks, answers), "egress" rules on messages the router
# sends it (what it receives). A rule on key expression K applies to a message whose key
# expression K includes: a query on map/replica/* is not matched by a rule on map/replica/2.
# Measured with Zenoh 1.10: a client's publisher stops sending after its first sample unless
# the router may tell it about matching subscribers (egress "declare_subscriber": a publisher
# sends only while someone listens), so every publisher is allowed to see the run's subscriber
# declarations (key expressions only, no data), and every querier its queryable declarations.
# Liveliness subscribers with history get the tokens already declared without the
# "liveliness_query" message type, so only the tool identity has it (`soundseek status` asks
# who is alive instead of waiting for the history to come).
_PUBLISH = ("put",)  # ingress: it may publish on these keys
_RECEIVE = ("put",)  # egress: it is sent samples on these keys
_SUBSCRIBE = ("declare_subscriber",)  # ingress
_WATCH = ("declare_liveliness_subscriber",)  # ingress: it follows membership
_TOKENS = ("liveliness_token",)  # ingress: declares; egress: is told about


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(keys),
    }


#: the liveliness an agent follows: the station, its peers, the world and the world's giving up
_AGENT_HEARS = ("gs", "agent", "world", "abort")


def _grants(run: str, identity: str) -> list:
    """(flow, messages, key expressions) that ``identity`` is allowed in run ``run``.

    Mirrors who does what in ``soundseek/runtime/processes/loops.py``, ``soundseek/runtime/engines/memory.py`` and the nodes:
    the world publishes sensing, state, end, log and control and reads every command; agent ``i``
    publishes only its own cmd/status/final/reading/map keys, reads its own sense key, the end
    and its peers' readings and maps, answers queries on its own map-replica and
    formation-state keys and asks its peers'; the ground station reads (and may query)
    everything; the tool identity may only subscribe, ask for the run's description and ask who
    is alive. Each declares only its own liveliness token (``alive/<role>/<id>/<pid>``).
    """
    p = wire.prefix(run)
    alive = f"{p}/alive"
    everything = [f"{p}/**"]
    run_info = f"{p}/world/run"  # the world's run description (soundseek.runtime.processes.run_description)
    # for publishers (and queriers): who listens (answers), so that they send at all
    see_subscribers = ("egress", ("declare_subscriber",), everything)
    see_queryables = ("egress", ("declare_queryable",), everything)
    if identity == WORLD:
        sensing = [
            f"{p}/world/sense/*",
            wire.key_world_state(run),
            wire.key_world_end(run),
            wire.key_world_log(run),
            wire.key_world_control(run),
        ]
        return [
            ("ingress", _PUBLISH, sensing),
            ("ingress", _SUBSCRIBE, [f"{p}/agent/*/cmd"]),
            ("egress", _RECEIVE, [f"{p}/agent/*/cmd"]),
            ("ingress", _TOKENS, [f"{alive}/world/0/*", f"{alive}/abort/world/*"]),
            ("ingress", _WATCH, [f"{alive}/**"]),
            ("egress", _TOKENS, [f"{alive}/**"]),
            ("ingress", ("declare_queryable", "reply"), [run_info]),
            ("egress", ("query",), [run_info]),
            see_subscribers,
        ]
    if identity == GROUND_STATION:
        return [
            ("ingress", _SUBSCRIBE + ("query",), everything),
            ("egress", _RECEIVE + ("reply",), everything),
            ("ingress", _TOKENS, [f"{alive}/gs/0/*"]),
            ("ingress", _WATCH, [f"{alive}/**"]),
            ("egress", _TOKENS, [f"{alive}/**"]),
            see_queryables,
        ]
    if identity == TOOL:  # listens; asks for the run's description and who is alive (status)
        return [
            ("ingress", _SUBSCRIBE + _WATCH, everything),
            ("egress", _RECEIVE + _TOKENS, everything),
            ("ingress", ("query",), [run_info]),
            ("egress", ("reply",), [run_info]),
            ("egress", ("declare_queryable",), [run_info]),
            # status without --run follows every run's processes (this router carries one),
            # and asks who is alive now (a liveliness query)
            ("ingress", _WATCH + ("liveliness_query",), [wire.key_tokens()]),
        ]
    if identity.startswith("agent-"):
        a = int(identity[len("agent-") :])
        own = [
            wire.key_cmd(run, a),
            wire.key_status(run, a),
            wire.key_final(run, a),
            wire.key_reading(run, a),
            wire.key_map(run, a),
        ]
        listens = [
            wire.key_sense(run, a),
            wire.key_world_end(run),
            f"{p}/formation/reading/*",
            f"{p}/map/areas/*",
        ]
        answers = [wire.key_map_query(run, a), wire.key_formation_state(run, a)]
        asks = [f"{p}/map/replica/*", f"{p}/formation/state/*", run_info]
        return [
            ("ingress", _PUBLISH, own),
            ("ingress", _SUBSCRIBE, listens),
            ("egress", _RECEIVE, listens),
            ("ingress", ("declare_queryable", "reply"), answers),
            ("ingress", ("query",), asks),  # a rejoining agent asks its peers
            ("egress", ("query",), asks),  # peers' queries reach its queryables
            ("egress", ("reply",), asks),  # and their answers reach it
            ("ingress", _TOKENS, [f"{alive}/agent/{a}/*", f"{alive}/refused/{a}/*"]),
            ("ingress", _WATCH, [f"{alive}/{r}/**" for r in _AGENT_HEARS]),
            ("egress", _TOKENS, [f"{alive}/{r}/**" for r in _AGENT_HEARS]),
            see_subscribers,
            see_queryables,
        ]
    return []  # the router (and anyone else): nothing on the run's keys


def access_control(runs, n_agents: int) -> dict:
    """The Zenoh ``access_control`` section for the router of run(s) ``runs`` (a name or list).

    ``default_permission`` is deny; each identity is a subject matched by its certificate's CN,
    with one policy binding it to its own rules. An identity not listed (or a client without a
    certificate) can do nothing.
    """
    runs = [runs] if isinstance(runs, str) else list(runs)
    if not runs:
        raise SecureError("access control needs at least one run name")
    for run in runs:
        wire.prefix(run)  # a bad run name raises ValueError here
    rules, subjects, policies = [], [], []
    for identity in identities(n_agents):
        rule_ids = []
        for run in runs:
            for flow, messages, keys in _grants(run, identity):
                rid = f"{run} {identity} {flow} {'+'.join(messages)}"
                assert rid not in rule_ids, rid
                rules.append(_rule(rid, flow, messages, keys))
                rule_ids.append(rid)
        if not rule_ids:
            continue
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies.append({"id": identity, "rules": rule_ids, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# ------------------------------------------------------------------ configuration files
def router_config(
    files: TlsFiles, runs, n_agents: int, listen: Sequence[str] = ("tls/0.0.0.0:7447",)
) -> dict:
    """A whole router configuration (TLS listener, mutual TLS, the ACL) as a plain dict."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"delay": 0, "multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": files.ca,
                    "listen_certificate": files.cert,
                    "listen_private_key": files.key,
                    "enable_mtls": True,
                    "connect_certificate": files.cert,
                    "connect_private_key": files.key,
                },
                "tx": {"lease": 1000, "keep_alive": 4},
            }
        },
        "access_control": access_control(runs, n_agents),
    }


def client_config(files: TlsFiles, connect: Sequence[str] = ("tls/127.0.0.1:7447",)) -> dict:
    """A client configuration (mutual TLS to the router) as a plain dict."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": files.ca,
                    "enable_mtls": True,
                    "connect_certificate": files.cert,
                    "connect_private_key": files.key,
                },
                "tx": {"lease": 1000, "keep_alive": 4},
            }
        },
    }


def _dumps(value, indent: int = 0) -> str:
    """JSON (valid json5) with two-space indents, lists of plain values and small objects on
    one line, so that an ACL reads as one line per rule field."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    flat = json.dumps(value)
    if not isinstance(value, (dict, list)) or (
        len(flat) + len(inner) <= 96
        and (
            isinstance(value, list)
            and not any(isinstance(v, (dict, list)) for v in value)
            or isinstance(value, dict)
            and not any(isinstance(v, dict) for v in value.values())
        )
    ):
        return flat
    if isinstance(value, list):
        items = [inner + _dumps(v, indent + 1) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    items = [f"{inner}{json.dumps(k)}: {_dumps(v, indent + 1)}" for k, v in value.items()]
    return "{\n" + ",\n".join(items) + "\n" + pad + "}"


def write_configs(
    out,
    certs_dir,
    run: str,
    n_agents: int,
    *,
    router_host: str = "127.0.0.1",
    port: int = 7447,
    header: str = "",
) -> list:
    """Write ``router.json5`` and one client config ``<identity>.json5`` per identity into
    ``out``; certificate paths are ``certs_dir/...`` as given (absolute or relative to the
    directory the processes are started from). Returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    connect = [f"tls/{router_host}:{port}"]
    docs = {
        ROUTER: router_config(tls_files(certs_dir, ROUTER), run, n_agents, [f"tls/0.0.0.0:{port}"])
    }
    for name in identities(n_agents)[1:]:
        docs[name] = client_config(tls_files(certs_dir, name), connect)
    for name, doc in docs.items():
        path = out / f"{name}.json5"
        what = (
            "the router (TLS, mutual TLS, access control)"
            if name == ROUTER
            else f"the process with identity {name!r} (a mutual-TLS client)"
        )
        text = (
            f"// Zenoh 1.x configuration for {what}, run {run!r}, {n_agents} agents.\n"
            f"{header}"
            "// Made by soundseek.runtime.transport.secure.write_configs; see deploy/secure/README.md.\n"
            + _dumps(doc)
            + "\n"
        )
        path.write_text(text)
        written.append(path)
    return written


#: the static examples in deploy/secure/zenoh/ (run name, team size, certificates directory)
EXAMPLES = {"run": "local", "agents": 4, "certs": "deploy/secure/certs"}


def write_examples(root=None) -> list:
    """(Re)write ``deploy/secure/zenoh/*.json5`` under the checkout ``root`` (default: this
    one): the configs for run ``local`` with 4 agents, certificate paths relative to the
    checkout (a test checks that they are what this module generates)."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent.parent
    return write_configs(
        root / "deploy" / "secure" / "zenoh",
        EXAMPLES["certs"],
        EXAMPLES["run"],
        EXAMPLES["agents"],
        header="// Static example: paths are relative to the checkout's root (start "
        "the process there,\n// after `soundseek certs --out "
        "deploy/secure/certs`); `soundseek certs --run NAME` writes\n// "
        "the same files for your run into DIR/zenoh/ with absolute paths.\n",
    )

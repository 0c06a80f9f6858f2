"""Zenoh command-line flags and session configuration, shared by every soundseek process.

Every entry point that opens a Zenoh session uses the same four flags, in the style of the
zenoh-python examples::

    --mode peer|client|router   (default: the config file's mode, else peer)
    --connect ENDPOINT          (repeatable, e.g. --connect tcp/10.0.0.2:7447)
    --listen ENDPOINT           (repeatable, e.g. --listen tcp/0.0.0.0:7447)
    --config FILE.json5         (a Zenoh 1.x configuration file, see deploy/zenoh/)

and, for a secured deployment (mutual TLS, see deploy/secure/README.md)::

    --certs DIR                 (made by ``soundseek certs``: DIR/ca.pem, DIR/<identity>.pem/.key)
    --identity NAME             (whose certificate; default: the process's own, e.g. agent-2)
    --tls-ca FILE --tls-cert FILE --tls-key FILE   (explicit files instead of --certs)

:func:`add_zenoh_args` adds them to the command line's parser, :func:`config_from_args` turns the
parsed options into a ``zenoh.Config`` and :func:`make_config` does the same from plain values.
Flags win over the file. Multicast scouting is switched off unless asked for, so sessions only
meet through explicit endpoints (hermetic tests, predictable deployments). Bad endpoints, an
unknown mode and a missing or invalid config file raise :class:`ValueError` with the reason.
"""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Iterable
from typing import Union

import zenoh

MODES = ("peer", "client", "router")

#: protocols whose address must be ``host:port``
_HOST_PORT_PROTOCOLS = {"tcp", "udp", "tls", "quic", "ws", "wss"}
_PROTOCOL_RE = re.compile(r"^[a-z][a-z0-9_-]*$")

Endpoints = Union[None, str, Iterable[str]]


def add_zenoh_args(parser):
    """Add ``--mode``, ``--connect``, ``--listen``, ``--config`` and the TLS flags
    (:func:`add_tls_args`) to ``parser`` (an ``argparse.ArgumentParser``; returned)."""
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--mode",
        dest="mode",
        choices=MODES,
        default=None,
        help="Zenoh session mode (default: the config file's mode, else peer)",
    )
    group.add_argument(
        "--connect",
        dest="connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        dest="listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    group.add_argument(
        "--config",
        dest="config",
        metavar="FILE.json5",
        default=None,
        help="Zenoh configuration file (json5); the flags above override it",
    )
    return add_tls_args(parser)


def add_tls_args(parser):
    """Add ``--certs``, ``--identity`` and ``--tls-ca/-cert/-key`` to ``parser`` (returned)."""
    tls = parser.add_argument_group(
        "mutual TLS",
        "connect (or listen) over tls/HOST:PORT with this process's certificate; "
        "see deploy/secure/README.md",
    )
    tls.add_argument(
        "--certs",
        dest="certs",
        metavar="DIR",
        default=None,
        help="directory made by `soundseek certs`: uses DIR/ca.pem and DIR/<identity>.pem/.key",
    )
    tls.add_argument(
        "--identity",
        dest="identity",
        metavar="NAME",
        default=None,
        help="whose certificate in --certs (default: this process's, e.g. world, agent-2)",
    )
    tls.add_argument(
        "--tls-ca",
        dest="tls_ca",
        metavar="FILE",
        default=None,
        help="CA certificate (PEM), instead of DIR/ca.pem",
    )
    tls.add_argument(
        "--tls-cert",
        dest="tls_cert",
        metavar="FILE",
        default=None,
        help="this process's certificate (PEM), instead of DIR/<identity>.pem",
    )
    tls.add_argument(
        "--tls-key",
        dest="tls_key",
        metavar="FILE",
        default=None,
        help="this process's private key (PEM), instead of DIR/<identity>.key",
    )
    return parser


def tls_from_args(args, identity: str | None = None):
    """The :class:`soundseek.runtime.transport.secure.TlsFiles` of ``--certs``/``--tls-*`` (checked), or None.

    ``identity`` is the process's default identity; ``--identity`` overrides it. Without
    ``--certs``, all three of ``--tls-ca``, ``--tls-cert`` and ``--tls-key`` are needed.
    """
    certs, ca, cert, key = args.certs, args.tls_ca, args.tls_cert, args.tls_key
    if not certs and not (ca or cert or key):
        if args.identity:
            raise ValueError("--identity needs --certs DIR")
        return None
    from soundseek.runtime.transport.secure import SecureError, TlsFiles, tls_files

    if certs:
        name = args.identity or identity
        if not name:
            raise ValueError("--certs needs --identity NAME here (whose certificate?)")
        if not os.path.isdir(certs):
            raise ValueError(
                f"--certs {certs}: no such directory (make it with `soundseek certs --out {certs}`)"
            )
        base = tls_files(certs, name)
        files = TlsFiles(ca or base.ca, cert or base.cert, key or base.key)
    else:
        missing = [f"--tls-{n}" for n, v in (("ca", ca), ("cert", cert), ("key", key)) if not v]
        if missing:
            raise ValueError(f"mutual TLS needs {', '.join(missing)} too (or --certs DIR)")
        files = TlsFiles(ca, cert, key)
    try:
        return files.check()
    except SecureError as exc:
        raise ValueError(str(exc)) from None


def config_from_args(
    args, identity: str | None = None, acl: dict | None = None, mode: str | None = None
) -> zenoh.Config:
    """The ``zenoh.Config`` for options parsed with :func:`add_zenoh_args`.

    ``identity`` is the default identity for ``--certs`` (see :func:`tls_from_args`); ``acl``
    an ``access_control`` section (routers, with TLS); ``mode``, if given, replaces ``--mode``.
    """
    return make_config(
        mode or args.mode,
        args.connect,
        args.listen,
        args.config,
        tls=tls_from_args(args, identity),
        acl=acl,
    )


def make_config(
    mode: str | None = None,
    connect: Endpoints = None,
    listen: Endpoints = None,
    config_file: str | None = None,
    *,
    multicast: bool | None = False,
    lowlatency: bool = False,
    tls=None,
    acl: dict | None = None,
) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    ``config_file`` (json5/json/yaml) is loaded first; then ``mode`` and the ``connect`` /
    ``listen`` endpoints (a string or a list of strings; None or empty keeps the file's) are
    inserted. ``multicast=False`` switches multicast scouting off, ``True`` on, ``None`` leaves
    the file's (or Zenoh's) setting. A router gets ``scouting/delay: 0`` (its open otherwise
    takes ~500 ms). ``lowlatency`` sets ``transport/unicast/lowlatency: true`` with
    ``transport/unicast/qos/enabled: false`` (lowlatency with QoS on fails at open).

    ``tls`` (a :class:`soundseek.runtime.transport.secure.TlsFiles`: CA, certificate, key) turns on mutual TLS:
    the session presents its certificate on the links it opens and on those it accepts, and
    accepts only peers whose certificate the CA signed. Every endpoint must then be
    ``tls/HOST:PORT`` (a ``tcp/`` one would bypass the certificates). ``acl`` is inserted as
    the ``access_control`` section (a router's, see :func:`soundseek.runtime.transport.secure.access_control`);
    it needs ``tls``, since the ACL names its subjects by certificate common name.
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"unknown Zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    connect_list = _endpoint_list(connect, "connect")
    listen_list = _endpoint_list(listen, "listen")

    config = _load_file(config_file) if config_file else zenoh.Config()
    if mode is not None:
        _insert(config, "mode", json.dumps(mode))
    elif not config_file:
        _insert(config, "mode", json.dumps("peer"))
    if connect_list:
        _insert(config, "connect/endpoints", json.dumps(connect_list))
    if listen_list:
        _insert(config, "listen/endpoints", json.dumps(listen_list))
    if multicast is not None:
        _insert(config, "scouting/multicast/enabled", json.dumps(bool(multicast)))
    effective_mode = config_mode(config)
    if effective_mode == "router":
        _insert(config, "scouting/delay", "0")
    elif effective_mode == "client" and not config_file:
        # a lost router is retried every 0.1 s at first, at most every 0.5 s (Zenoh's default
        # back-off of 1, 2, 4 s kept the run waiting 1.1-1.4 s after the router was back)
        _insert(
            config,
            "connect/retry",
            '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}',
        )
    if lowlatency:
        _insert(config, "transport/unicast/lowlatency", "true")
        _insert(config, "transport/unicast/qos/enabled", "false")
    if acl is not None and tls is None:
        raise ValueError("access control by certificate needs TLS (--certs DIR)")
    if tls is not None:
        _apply_tls(config, tls, effective_mode)
    if acl is not None:
        _insert(config, "access_control", json.dumps(acl))

    multicast_on = _mode_value(config, "scouting/multicast/enabled", effective_mode)
    if (
        effective_mode == "client"
        and multicast_on is False
        and not _mode_value(config, "connect/endpoints", effective_mode)
    ):
        raise ValueError(
            "a Zenoh client needs a router endpoint (--connect tcp/HOST:7447) "
            "when multicast scouting is off"
        )
    return config


def _apply_tls(config: zenoh.Config, tls, mode: str) -> None:
    settings = {
        "root_ca_certificate": tls.ca,
        "enable_mtls": True,
        "connect_certificate": tls.cert,
        "connect_private_key": tls.key,
        "listen_certificate": tls.cert,
        "listen_private_key": tls.key,
    }
    for name, value in settings.items():
        _insert(config, f"transport/link/tls/{name}", json.dumps(value))
    for which in ("listen", "connect"):
        for endpoint in _mode_value(config, f"{which}/endpoints", mode) or []:
            if not str(endpoint).startswith(SECURE_PROTOCOLS):
                raise ValueError(
                    f"with TLS on, every endpoint must be tls/HOST:PORT: {which} endpoint "
                    f"{endpoint} would bypass the certificates"
                )


#: endpoint prefixes that carry TLS (and so the client certificates the ACL needs)
SECURE_PROTOCOLS = ("tls/", "quic/")


def config_mode(config: zenoh.Config) -> str:
    """The mode a session opened with ``config`` will run in (Zenoh's default is peer)."""
    return _mode_value(config, "mode", "peer") or "peer"


def config_endpoints(config: zenoh.Config, which: str = "listen") -> list:
    """The ``listen`` or ``connect`` endpoints configured for the config's own mode."""
    return list(_mode_value(config, f"{which}/endpoints", config_mode(config)) or [])


def free_tcp_endpoint(host: str = "127.0.0.1", protocol: str = "tcp") -> str:
    """``<protocol>/<host>:<port>`` with a TCP port that was free a moment ago (bound to port 0,
    released); ``protocol`` may be ``tls`` (TLS runs over TCP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"{protocol}/{host}:{port}"


def validate_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it has the form ``<protocol>/<address>[?meta][#config]``.

    For tcp/udp/tls/quic/ws the address must be ``host:port`` with a numeric port (Zenoh itself
    accepts ``tcp/host`` or ``tcp/host:99999`` and only fails when opening).
    """
    if not isinstance(endpoint, str) or not endpoint.strip():
        raise ValueError(f"bad Zenoh endpoint {endpoint!r}: empty")
    endpoint = endpoint.strip()
    example = "expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
    protocol, sep, rest = endpoint.partition("/")
    if not sep or not rest:
        raise ValueError(f"bad Zenoh endpoint {endpoint!r}: {example}")
    if not _PROTOCOL_RE.match(protocol):
        raise ValueError(f"bad Zenoh endpoint {endpoint!r}: bad protocol {protocol!r}; {example}")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not address:
        raise ValueError(f"bad Zenoh endpoint {endpoint!r}: empty address; {example}")
    if protocol in _HOST_PORT_PROTOCOLS:
        host, colon, port = address.rpartition(":")
        if not colon or not host or host in ("[", "[]"):
            raise ValueError(
                f"bad Zenoh endpoint {endpoint!r}: {protocol} needs host:port, "
                f"e.g. {protocol}/127.0.0.1:7447"
            )
        if host.startswith("[") != host.endswith("]"):
            raise ValueError(f"bad Zenoh endpoint {endpoint!r}: unbalanced brackets in IPv6 host")
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(
                f"bad Zenoh endpoint {endpoint!r}: port {port!r} is not a number in 0..65535"
            )
    return endpoint


def _endpoint_list(value: Endpoints, what: str) -> list:
    if value is None:
        return []
    if isinstance(value, str):
        value = [value]
    out = []
    for item in value:
        try:
            out.append(validate_endpoint(item))
        except ValueError as exc:
            raise ValueError(f"--{what}: {exc}") from None
    return out


def _load_file(path: str) -> zenoh.Config:
    if not os.path.isfile(path):
        raise ValueError(f"Zenoh config file not found: {path}")
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise ValueError(f"invalid Zenoh config file {path}: {_short(exc)}") from None


def _insert(config: zenoh.Config, key: str, value_json5: str) -> None:
    try:
        config.insert_json5(key, value_json5)
    except zenoh.ZError as exc:
        raise ValueError(f"bad Zenoh setting {key} = {value_json5}: {_short(exc)}") from None


def _mode_value(config: zenoh.Config, key: str, mode: str):
    """A config value that may be mode-dependent (``{router: .., peer: .., client: ..}``)."""
    try:
        value = json.loads(config.get_json(key))
    except (zenoh.ZError, ValueError):
        return None
    if isinstance(value, dict) and set(value) <= set(MODES):
        return value.get(mode)
    return value


def _short(exc: BaseException) -> str:
    """Zenoh errors end with the Rust source location; keep the message only."""
    text = str(exc)
    return re.sub(r" at /\S+\.rs:\d+\.?$", "", text)

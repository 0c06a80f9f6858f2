"""Virtual LANs of Linux network namespaces for multi-host tests on one machine.

This is a helper module for tests (not a test file).  It builds a small,
fully isolated virtual LAN:

* a dedicated *switch* namespace ``<prefix>-sw`` holding a Linux bridge;
* ``n`` *host* namespaces ``<prefix>-h<i>``, each with ``lo`` up and one
  interface ``eth0`` whose veth peer is a port of that bridge;
* addresses from a private /24 (default ``10.231.7.0/24``) that exist ONLY
  inside those namespaces.

Nothing is ever created in the root namespace: every veth pair is created in
the switch namespace with its peer placed straight into the host namespace,
so the root namespace gets no link, address or route to the subnet.  Never
send packets to the subnet from the root namespace either: they would follow
its default route onto a real network.

Processes started through :meth:`Host.popen` / :meth:`Host.run` run in their
own session (process group == pid) and are killed, by process group, on
teardown; anything else still inside one of our namespaces (e.g. a daemon
they forked) is killed by pid, as ``ip netns pids`` lists it;
then every namespace (and with it every veth and the bridge) is deleted, even
when the body of the ``with`` block raised.

Public API::

    netns_unavailable_reason() -> str | None
    netem_unavailable_reason() -> str | None
    private_mount_unavailable_reason() -> str | None   (unshare -m and a tmpfs: a small disk)
    with virtual_lan(2) as hosts:            # list[Host]
        hosts[0].name, hosts[0].addr
        proc = hosts[0].popen([...], stdout=subprocess.PIPE)
        res = hosts[1].run([...], timeout=5)  # CompletedProcess (text)
        netem(hosts[0], loss_pct=100)         # tc netem on eth0 in the host ns
        netem(hosts[0])                       # all zero: back to the default qdisc
        packet_loss(hosts[1], 15)             # random drop of 15 % of the packets on h1's
        packet_loss(hosts[1])                 #   link, both ways (nft/iptables); 0: off
        packets_dropped(hosts[1]), tcp_counters(hosts[1])
        tcp_rto_min(hosts[1], 10)             # TCP's minimum RTO on the LAN route (None: 200 ms)
        link_delay(hosts[1], 20, 5)           # 20 ± 5 ms each way without netem (NFQUEUE); 0: off
    wait_for_output(proc, "READY", timeout=5)
    list_namespaces(), remove_stale_namespaces()

Needs root and iproute2 (``ip``, ``tc``); :func:`netem` also needs the
``sch_netem`` qdisc in the kernel, :func:`packet_loss` nftables (``nft``, with
``numgen``) or iptables (``-m statistic``), :func:`link_delay` iptables and the
kernel's NFQUEUE (``nfnetlink_queue``, ``xt_NFQUEUE``).  The ``*_unavailable_reason`` functions
detect what is missing so tests can skip with a clear reason.
"""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import json
import os
import re
import secrets
import select
import selectors
import shutil
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "Deployment",
    "DEFAULT_SUBNET",
    "HOST_IFNAME",
    "Host",
    "link_delay",
    "link_delay_unavailable_reason",
    "VirtualLan",
    "list_namespaces",
    "netem",
    "netem_unavailable_reason",
    "netns_unavailable_reason",
    "packet_loss",
    "packet_loss_method",
    "packet_loss_unavailable_reason",
    "packets_dropped",
    "remove_stale_namespaces",
    "tcp_counters",
    "tcp_rto_min",
    "virtual_lan",
    "wait_for_output",
]

#: Private subnet used only inside the namespaces (unlikely to be in real use).
DEFAULT_SUBNET = "10.231.7.0/24"
#: Name of the LAN interface inside every host namespace.
HOST_IFNAME = "eth0"
#: Every namespace this module makes starts with this.
NAME_ROOT = "ssk-"

_PREFIX_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,40}$")
_AUTO_PREFIX_RE = re.compile(r"^ssk-(\d+)-[0-9a-f]+-(?:sw|h\d+)$")
_CMD_TIMEOUT = 15.0


class NetnsError(RuntimeError):
    """An ``ip``/``tc`` command needed to build or change the LAN failed."""


# --------------------------------------------------------------------------
# low-level helpers


def _ip_bin() -> str | None:
    return shutil.which("ip") or next(
        (
            p
            for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip")
            if os.access(p, os.X_OK)
        ),
        None,
    )


def _tc_bin() -> str | None:
    return shutil.which("tc") or next(
        (
            p
            for p in ("/usr/sbin/tc", "/sbin/tc", "/usr/bin/tc", "/bin/tc")
            if os.access(p, os.X_OK)
        ),
        None,
    )


def _cmd(
    argv: Sequence[str], *, check: bool = True, timeout: float = _CMD_TIMEOUT
) -> subprocess.CompletedProcess:
    """Run a short configuration command, capturing text output."""
    res = subprocess.run(
        list(argv),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and res.returncode != 0:
        raise NetnsError(
            f"{' '.join(argv)!r} failed (rc={res.returncode}): {res.stderr.strip() or res.stdout.strip()}"
        )
    return res


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    ip = _ip_bin()
    if ip is None:
        raise NetnsError("iproute2 (ip) not installed")
    return _cmd([ip, *args], check=check)


def list_namespaces() -> list[str]:
    """Names of all named network namespaces (as ``ip netns list`` shows)."""
    res = _ip("netns", "list", check=False)
    if res.returncode != 0:
        return []
    # lines look like "name" or "name (id: 3)"
    return [line.split()[0] for line in res.stdout.splitlines() if line.strip()]


def _namespace_pids(ns: str) -> list[int]:
    res = _ip("netns", "pids", ns, check=False)
    if res.returncode != 0:
        return []
    return [int(tok) for tok in res.stdout.split() if tok.isdigit()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _delete_namespace(ns: str) -> None:
    """Kill what is left inside ``ns`` (all ours: we created it) and delete it."""
    for pid in _namespace_pids(ns):
        if pid != os.getpid():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 3.0
    while _namespace_pids(ns) and time.monotonic() < deadline:
        time.sleep(0.02)
    _ip("netns", "delete", ns, check=False)


def remove_stale_namespaces() -> list[str]:
    """Delete namespaces left by *dead* runs of this module (auto-named ones).

    Only names of the form ``ssk-<pid>-<hex>-(sw|h<i>)`` whose ``<pid>`` is no
    longer alive are touched.  Returns the names deleted.  Opt-in: nothing in
    this module calls it automatically.
    """
    removed = []
    for ns in list_namespaces():
        m = _AUTO_PREFIX_RE.match(ns)
        if m and not _pid_alive(int(m.group(1))):
            _delete_namespace(ns)
            removed.append(ns)
    return removed


# --------------------------------------------------------------------------
# availability checks


@functools.cache
def netns_unavailable_reason() -> str | None:
    """``None`` if namespaces, veth and bridges work here, else why not.

    Checks root, the ``ip`` binary, and really creates (then deletes) a
    throwaway namespace with a bridge and a veth pair inside it.
    """
    if not sys.platform.startswith("linux"):
        return f"network namespaces need Linux (platform is {sys.platform})"
    if os.geteuid() != 0:
        return f"needs root to create network namespaces (euid={os.geteuid()})"
    if _ip_bin() is None:
        return "iproute2 (ip) not installed (apt-get install -y iproute2)"
    probe = f"{NAME_ROOT}probe-{os.getpid()}-{secrets.token_hex(3)}"
    try:
        res = _ip("netns", "add", probe, check=False)
        if res.returncode != 0:
            return f"cannot create network namespaces: {res.stderr.strip()}"
        for args, what in (
            (("link", "add", "br0", "type", "bridge"), "a bridge"),
            (("link", "add", "v0", "type", "veth", "peer", "name", "v1"), "a veth pair"),
            (("link", "set", "lo", "up"), "lo up"),
        ):
            res = _ip("-n", probe, *args, check=False)
            if res.returncode != 0:
                return f"cannot create {what} in a network namespace: {res.stderr.strip()}"
        res = _ip("netns", "exec", probe, "true", check=False)
        if res.returncode != 0:
            return f"cannot run a process in a network namespace: {res.stderr.strip()}"
    except (OSError, subprocess.SubprocessError) as exc:
        return f"cannot create network namespaces: {exc}"
    finally:
        with contextlib.suppress(Exception):
            _ip("netns", "delete", probe, check=False)
    if probe in list_namespaces():
        return f"cannot delete network namespaces (probe {probe} is left behind)"
    return None


@functools.cache
def private_mount_unavailable_reason() -> str | None:
    """``None`` if ``unshare -m`` can mount a small tmpfs in a mount namespace of its own (the
    full-disk tests' disk), else why not. Checks root and ``unshare``, and really mounts one."""
    if not sys.platform.startswith("linux"):
        return f"mount namespaces need Linux (platform is {sys.platform})"
    if os.geteuid() != 0:
        return f"needs root to mount a tmpfs (euid={os.geteuid()})"
    unshare = _tool_bin("unshare")
    if unshare is None:
        return "unshare not installed (it is part of util-linux)"
    res = _cmd(
        [unshare, "-m", "sh", "-c", "mount -t tmpfs -o size=1m none /mnt"],
        check=False,
    )
    if res.returncode != 0:
        return f"cannot mount a tmpfs in a private mount namespace: {res.stderr.strip()}"
    return None


def netem_unavailable_reason() -> str | None:
    """``None`` if ``tc ... netem`` works inside a namespace, else why not."""
    reason = netns_unavailable_reason()
    if reason is not None:
        return reason
    tc = _tc_bin()
    if tc is None:
        return "tc not installed (it is part of iproute2)"
    probe = f"{NAME_ROOT}probe-{os.getpid()}-{secrets.token_hex(3)}"
    try:
        _ip("netns", "add", probe)
        _ip("-n", probe, "link", "set", "lo", "up")
        res = _cmd(
            [
                tc,
                "-n",
                probe,
                "qdisc",
                "replace",
                "dev",
                "lo",
                "root",
                "netem",
                "loss",
                "1%",
                "delay",
                "1ms",
                "1ms",
            ],
            check=False,
        )
        if res.returncode != 0:
            return (
                "netem unavailable: the kernel has no sch_netem qdisc (built in or as a module): "
                f"{res.stderr.strip()}"
            )
    except (OSError, subprocess.SubprocessError, NetnsError) as exc:
        return f"netem unavailable: {exc}"
    finally:
        with contextlib.suppress(Exception):
            _ip("netns", "delete", probe, check=False)
    return None


# --------------------------------------------------------------------------
# the LAN


@dataclass
class Host:
    """One simulated host: a network namespace with ``eth0`` on the LAN."""

    name: str  #: network namespace name
    addr: str  #: IPv4 address of eth0 (no prefix length)
    index: int  #: position in the LAN (0-based)
    ifname: str = HOST_IFNAME  #: LAN interface inside the namespace
    prefixlen: int = 24
    _lan: VirtualLan | None = field(default=None, repr=False, compare=False)

    def argv(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed so that it runs inside this host's namespace."""
        if isinstance(argv, (str, bytes)):
            raise TypeError("argv must be a sequence of strings, not a string")
        ip = _ip_bin()
        if ip is None:
            raise NetnsError("iproute2 (ip) not installed")
        return [ip, "netns", "exec", self.name, *map(os.fspath, argv)]

    def popen(self, argv: Sequence[str], **kw) -> subprocess.Popen:
        """Start ``argv`` inside this namespace; returns the Popen.

        The process gets its own session (process group id == pid) and is
        killed with its group when the LAN is torn down.  ``kw`` goes to
        :class:`subprocess.Popen` (stdin defaults to /dev/null).
        """
        if kw.get("start_new_session") is False or "process_group" in kw or "preexec_fn" in kw:
            raise ValueError("Host.popen always starts a new session; do not override it")
        kw["start_new_session"] = True
        kw.setdefault("stdin", subprocess.DEVNULL)
        proc = subprocess.Popen(self.argv(argv), **kw)
        if self._lan is not None:
            self._lan.procs.append(proc)
        return proc

    def run(
        self,
        argv: Sequence[str],
        timeout: float = 10.0,
        *,
        input: str | None = None,
        check: bool = False,
    ) -> subprocess.CompletedProcess:
        """Run ``argv`` in this namespace to completion (text output captured).

        On timeout the process group is killed and ``subprocess.TimeoutExpired``
        is raised.  With ``check=True`` a non-zero exit raises
        ``subprocess.CalledProcessError``.
        """
        proc = self.popen(
            argv,
            stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            out, err = proc.communicate(input=input, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            _kill_group(proc)
            out, err = exc.output, exc.stderr
            try:  # a detached grandchild may still hold the pipes open
                out, err = proc.communicate(timeout=2.0)
            except subprocess.TimeoutExpired:
                for stream in (proc.stdin, proc.stdout, proc.stderr):
                    if stream is not None:
                        with contextlib.suppress(Exception):
                            stream.close()
            raise subprocess.TimeoutExpired(proc.args, timeout, out, err) from None
        res = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
        if check:
            res.check_returncode()
        return res


def _kill_group(proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    """Signal ``proc``'s own process group (it is a session leader).

    Only while the leader is not yet reaped: until we reap it its pid (and so
    its group id) cannot be reused by anyone else.  Stray members of a group
    whose leader already exited are still inside one of our namespaces and
    are killed by the namespace sweep in teardown.
    """
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)


@dataclass
class VirtualLan:
    """Book-keeping for one LAN: its namespaces and the processes started."""

    prefix: str
    subnet: ipaddress.IPv4Network
    switch_ns: str
    hosts: list[Host] = field(default_factory=list)
    namespaces: list[str] = field(default_factory=list)  # created, in order
    procs: list[subprocess.Popen] = field(default_factory=list)
    losses: dict = field(default_factory=dict)  # port -> (egress %, ingress %)
    delayers: dict = field(default_factory=dict)  # host index -> its NFQUEUE delay process

    def kill_processes(self, grace: float = 2.0) -> None:
        """SIGTERM every started process group, then SIGKILL what is left."""
        live = [p for p in self.procs if p.poll() is None]
        for p in live:
            _kill_group(p, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
        for p in self.procs:
            _kill_group(p, signal.SIGKILL)
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=2.0)
            for stream in (p.stdin, p.stdout, p.stderr):
                if stream is not None:
                    with contextlib.suppress(Exception):
                        stream.close()

    def teardown(self) -> None:
        """Kill our processes and delete every namespace we made."""
        try:
            self.kill_processes()
        finally:
            for ns in reversed(self.namespaces):
                with contextlib.suppress(Exception):
                    _delete_namespace(ns)
            left = set(self.namespaces) & set(list_namespaces())
            for ns in left:  # one more try; e.g. a slow-dying process
                with contextlib.suppress(Exception):
                    _delete_namespace(ns)


def _check_subnet(subnet: str, n_hosts: int) -> ipaddress.IPv4Network:
    net = ipaddress.ip_network(subnet, strict=True)
    if not isinstance(net, ipaddress.IPv4Network):
        raise ValueError(f"subnet must be IPv4, got {subnet!r}")
    if not net.is_private or net.is_loopback or net.is_link_local:
        raise ValueError(f"subnet {subnet!r} must be a private (RFC 1918) range")
    if n_hosts > net.num_addresses - 2:
        raise ValueError(f"{n_hosts} hosts do not fit in {subnet}")
    return net


def _wait_link_up(ns: str, ifname: str, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while True:
        res = _ip("-n", ns, "-o", "link", "show", "dev", ifname, check=False)
        if res.returncode == 0 and ("state UP" in res.stdout or "LOWER_UP" in res.stdout):
            return
        if time.monotonic() > deadline:
            raise NetnsError(
                f"{ifname} in {ns} did not come up: {res.stdout.strip() or res.stderr.strip()}"
            )
        time.sleep(0.01)


@contextlib.contextmanager
def virtual_lan(
    n_hosts: int, *, prefix: str | None = None, subnet: str = DEFAULT_SUBNET
) -> Iterator[list[Host]]:
    """Build an isolated LAN of ``n_hosts`` namespaces; yield ``list[Host]``.

    ``prefix`` names the namespaces (``<prefix>-sw``, ``<prefix>-h<i>``);
    default ``ssk-<pid>-<random hex>``.  Host ``i`` gets address
    ``subnet[i + 1]``.  Everything is torn down on exit, also on exceptions.
    """
    if n_hosts < 1:
        raise ValueError("n_hosts must be >= 1")
    reason = netns_unavailable_reason()
    if reason is not None:
        raise NetnsError(reason)
    net = _check_subnet(subnet, n_hosts)
    if prefix is None:
        prefix = f"{NAME_ROOT}{os.getpid()}-{secrets.token_hex(3)}"
    elif not _PREFIX_RE.match(prefix):
        raise ValueError(f"bad namespace prefix {prefix!r}")
    existing = set(list_namespaces())
    wanted = [f"{prefix}-sw"] + [f"{prefix}-h{i}" for i in range(n_hosts)]
    clash = existing.intersection(wanted)
    if clash:
        raise NetnsError(f"namespaces already exist: {sorted(clash)}")

    lan = VirtualLan(prefix=prefix, subnet=net, switch_ns=wanted[0])
    try:
        sw = lan.switch_ns
        _ip("netns", "add", sw)
        lan.namespaces.append(sw)
        _ip("-n", sw, "link", "set", "lo", "up")
        # STP off and no forward delay: ports forward as soon as they are up.
        _ip(
            "-n", sw, "link", "add", "br0", "type", "bridge", "stp_state", "0", "forward_delay", "0"
        )
        _ip("-n", sw, "link", "set", "br0", "up")
        for i in range(n_hosts):
            ns = f"{prefix}-h{i}"
            _ip("netns", "add", ns)
            lan.namespaces.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            port = f"p{i}"
            # Created in the switch namespace, peer goes straight into the host
            # namespace: the root namespace never sees either end.
            _ip(
                "-n",
                sw,
                "link",
                "add",
                port,
                "type",
                "veth",
                "peer",
                "name",
                HOST_IFNAME,
                "netns",
                ns,
            )
            _ip("-n", sw, "link", "set", port, "master", "br0")
            _ip("-n", sw, "link", "set", port, "up")
            addr = net[i + 1]
            _ip("-n", ns, "addr", "add", f"{addr}/{net.prefixlen}", "dev", HOST_IFNAME)
            _ip("-n", ns, "link", "set", HOST_IFNAME, "up")
            lan.hosts.append(
                Host(name=ns, addr=str(addr), index=i, prefixlen=net.prefixlen, _lan=lan)
            )
        for h in lan.hosts:
            _wait_link_up(h.name, HOST_IFNAME)
        yield list(lan.hosts)
    finally:
        lan.teardown()


# --------------------------------------------------------------------------
# impairments


def netem(host: Host, *, loss_pct: float = 0, delay_ms: float = 0, jitter_ms: float = 0) -> None:
    """Impair ``host``'s egress on its LAN interface with ``tc netem``.

    Runs ``tc qdisc replace dev eth0 root netem loss X% delay Yms Zms`` inside
    the host's namespace.  With all arguments zero the root qdisc is deleted,
    restoring the default (unimpaired) one.  Raises :class:`NetnsError` if
    ``tc`` fails (e.g. no sch_netem: see :func:`netem_unavailable_reason`).
    """
    if not 0 <= loss_pct <= 100:
        raise ValueError("loss_pct must be in [0, 100]")
    if delay_ms < 0 or jitter_ms < 0:
        raise ValueError("delay_ms and jitter_ms must be >= 0")
    if jitter_ms and not delay_ms:
        raise ValueError("jitter_ms needs a non-zero delay_ms")
    tc = _tc_bin()
    if tc is None:
        raise NetnsError("tc not installed (it is part of iproute2)")
    base = [tc, "-n", host.name, "qdisc"]
    if not (loss_pct or delay_ms or jitter_ms):
        res = _cmd([*base, "del", "dev", host.ifname, "root"], check=False)
        if (
            res.returncode != 0
            and "No such file" not in res.stderr
            and "Cannot delete qdisc with handle of zero" not in res.stderr
        ):
            raise NetnsError(
                f"cannot clear qdisc on {host.name}/{host.ifname}: {res.stderr.strip()}"
            )
        return
    args = [*base, "replace", "dev", host.ifname, "root", "netem"]
    if loss_pct:
        args += ["loss", f"{loss_pct:g}%"]
    if delay_ms:
        args += ["delay", f"{delay_ms:g}ms"]
        if jitter_ms:
            args += [f"{jitter_ms:g}ms"]
    _cmd(args)


# --------------------------------------------------------------------------
# packet loss without netem: a random-drop firewall rule on the "wire"
#
# Where the kernel has no sch_netem, random loss can still be put on real packets with a
# firewall rule that drops each packet with probability p:
#
# * "nft" (preferred): an nftables table of the *bridge* family in the switch namespace, with
#   ``iifname "p<i>" numgen random mod 10000 < P drop`` (frames host i sends) and
#   ``oifname "p<i>" ...`` (frames sent to host i).  The hosts' own stacks are untouched: the
#   packets are lost between them, as on a lossy cable or radio link.
# * "iptables" (fallback, no ``nft`` binary): ``-m statistic --mode random --probability p -j
#   DROP`` in each receiving host's INPUT chain (ingress of host i: its own INPUT; egress of
#   host i: every other host's INPUT, ``-s <addr of i>``), in a chain ``SSK_LOSS``.
#
# Both need root and the netfilter parts of the kernel (nf_tables with numgen, or xt_statistic)
# and the userspace tool (``apt-get install -y nftables`` or ``iptables``).

LOSS_TABLE = "ssk_loss"  #: nft table (bridge family) in the switch namespace
LOSS_CHAIN = "SSK_LOSS"  #: iptables chain in the host namespaces (fallback)
_LOSS_SCALE = 10000  #: nft numgen resolution: 0.01 %


def _tool_bin(name: str) -> str | None:
    return shutil.which(name) or next(
        (
            p
            for p in (f"/usr/sbin/{name}", f"/sbin/{name}", f"/usr/bin/{name}")
            if os.access(p, os.X_OK)
        ),
        None,
    )


def _nft_script(losses: dict) -> str:
    """The bridge-family nft table for ``{port: (egress_pct, ingress_pct)}``."""
    lines = [
        f"table bridge {LOSS_TABLE} {{",
        "  chain lossy {",
        "    type filter hook forward priority 0; policy accept;",
    ]
    for port, (egress, ingress) in sorted(losses.items()):
        for match, pct, what in (("iifname", egress, "egress"), ("oifname", ingress, "ingress")):
            if pct > 0:
                lines.append(
                    f'    {match} "{port}" numgen random mod {_LOSS_SCALE} < '
                    f"{int(round(pct * _LOSS_SCALE / 100))} counter drop "
                    f'comment "{port} {what}"'
                )
    lines += ["  }", "}"]
    return "\n".join(lines) + "\n"


def _nft_apply(ns: str, losses: dict) -> None:
    nft = _tool_bin("nft")
    if nft is None:
        raise NetnsError("nft not installed (apt-get install -y nftables)")
    ip = _ip_bin()
    # one transaction: (re)create the table, delete it, write it afresh
    script = f"table bridge {LOSS_TABLE}\ndelete table bridge {LOSS_TABLE}\n" + (
        _nft_script(losses) if losses else ""
    )
    res = subprocess.run(
        [ip, "netns", "exec", ns, nft, "-f", "-"],
        input=script,
        capture_output=True,
        text=True,
        timeout=_CMD_TIMEOUT,
    )
    if res.returncode != 0:
        raise NetnsError(f"nft in {ns} failed (rc={res.returncode}): {res.stderr.strip()}")


def _iptables(ns: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    ipt = _tool_bin("iptables")
    if ipt is None:
        raise NetnsError("iptables not installed (apt-get install -y iptables)")
    return _cmd([_ip_bin(), "netns", "exec", ns, ipt, "-w", "5", *args], check=check)


def _iptables_apply(lan: VirtualLan) -> None:
    for h in lan.hosts:
        if _iptables(h.name, "-n", "-L", LOSS_CHAIN, check=False).returncode != 0:
            _iptables(h.name, "-N", LOSS_CHAIN)
            _iptables(h.name, "-I", "INPUT", "1", "-j", LOSS_CHAIN)
        _iptables(h.name, "-F", LOSS_CHAIN)
        for other in lan.hosts:
            egress, ingress = lan.losses.get(f"p{other.index}", (0.0, 0.0))
            if other is h and ingress > 0:
                _iptables(
                    h.name,
                    "-A",
                    LOSS_CHAIN,
                    "-i",
                    h.ifname,
                    "-m",
                    "statistic",
                    "--mode",
                    "random",
                    "--probability",
                    f"{ingress / 100:.4f}",
                    "-j",
                    "DROP",
                )
            if other is not h and egress > 0:
                _iptables(
                    h.name,
                    "-A",
                    LOSS_CHAIN,
                    "-i",
                    h.ifname,
                    "-s",
                    other.addr,
                    "-m",
                    "statistic",
                    "--mode",
                    "random",
                    "--probability",
                    f"{egress / 100:.4f}",
                    "-j",
                    "DROP",
                )


def packet_loss_method() -> str | None:
    """``"nft"`` or ``"iptables"``: how :func:`packet_loss` drops packets here (None: it cannot)."""
    return _probe_packet_loss()[0]


def packet_loss_unavailable_reason() -> str | None:
    """``None`` if :func:`packet_loss` works here, else why not (both methods tried)."""
    return _probe_packet_loss()[1]


@functools.cache
def _probe_packet_loss() -> tuple:
    """(method, None) for the first method that works in a throwaway namespace, else
    (None, reason)."""
    reason = netns_unavailable_reason()
    if reason is not None:
        return None, reason
    errors = []
    probe = f"{NAME_ROOT}probe-{os.getpid()}-{secrets.token_hex(3)}"
    try:
        _ip("netns", "add", probe)
        _ip("-n", probe, "link", "set", "lo", "up")
        _ip("-n", probe, "link", "add", "br0", "type", "bridge")
        if _tool_bin("nft") is None:
            errors.append("nft not installed (apt-get install -y nftables)")
        else:
            try:
                _nft_apply(probe, {"p0": (10.0, 10.0)})
                _nft_apply(probe, {})
                return "nft", None
            except NetnsError as exc:
                errors.append(f"nft bridge numgen drop: {exc}")
        if _tool_bin("iptables") is None:
            errors.append("iptables not installed (apt-get install -y iptables)")
        else:
            res = _iptables(
                probe,
                "-A",
                "INPUT",
                "-i",
                "lo",
                "-m",
                "statistic",
                "--mode",
                "random",
                "--probability",
                "0.1",
                "-j",
                "DROP",
                check=False,
            )
            if res.returncode == 0:
                return "iptables", None
            errors.append(f"iptables -m statistic: {res.stderr.strip() or res.stdout.strip()}")
    except (OSError, subprocess.SubprocessError, NetnsError) as exc:
        errors.append(str(exc))
    finally:
        with contextlib.suppress(Exception):
            _ip("netns", "delete", probe, check=False)
    return None, "no random packet drop here: " + "; ".join(errors)


def packet_loss(host: Host, loss_pct: float = 0, *, ingress_pct: float | None = None) -> None:
    """Drop ``loss_pct`` % of the packets on ``host``'s link, at random, independently.

    ``loss_pct`` applies to what the host sends (egress) and, unless ``ingress_pct`` is given,
    also to what it receives.  Zero on both removes the host's rules.  Every call replaces the
    host's previous setting; other hosts keep theirs.  Raises :class:`NetnsError` when no
    method works (see :func:`packet_loss_unavailable_reason`).
    """
    ingress = loss_pct if ingress_pct is None else ingress_pct
    for v in (loss_pct, ingress):
        if not 0 <= v <= 100:
            raise ValueError("loss percentages must be in [0, 100]")
    lan = host._lan
    if lan is None:
        raise ValueError("packet_loss needs a host of a virtual_lan")
    reason = packet_loss_unavailable_reason()
    if reason is not None:
        raise NetnsError(reason)
    port = f"p{host.index}"
    if loss_pct or ingress:
        lan.losses[port] = (float(loss_pct), float(ingress))
    else:
        lan.losses.pop(port, None)
    if packet_loss_method() == "nft":
        _nft_apply(lan.switch_ns, lan.losses)
    else:
        _iptables_apply(lan)


def packets_dropped(host: Host) -> dict:
    """``{"egress": n, "ingress": n}``: packets :func:`packet_loss` has dropped on ``host``'s link."""
    lan = host._lan
    out = {"egress": 0, "ingress": 0}
    if lan is None or not lan.losses:
        return out
    port = f"p{host.index}"
    if packet_loss_method() == "nft":
        res = _cmd(
            [
                _ip_bin(),
                "netns",
                "exec",
                lan.switch_ns,
                _tool_bin("nft"),
                "-j",
                "list",
                "table",
                "bridge",
                LOSS_TABLE,
            ],
            check=False,
        )
        if res.returncode != 0:
            return out
        for item in json.loads(res.stdout).get("nftables", []):
            rule = item.get("rule")
            if not rule or not str(rule.get("comment", "")).startswith(port + " "):
                continue
            what = rule["comment"].split()[1]
            for expr in rule.get("expr", []):
                if "counter" in expr:
                    out[what] += int(expr["counter"]["packets"])
        return out
    for h in lan.hosts:
        res = _iptables(h.name, "-n", "-v", "-x", "-L", LOSS_CHAIN, check=False)
        for line in res.stdout.splitlines()[2:]:
            f = line.split()
            if len(f) < 8 or f[2] != "DROP":
                continue
            src = f[7]
            if h is host and src == "0.0.0.0/0":
                out["ingress"] += int(f[0])
            elif h is not host and src == host.addr:
                out["egress"] += int(f[0])
    return out


def tcp_rto_min(host: Host, rto_min_ms: float | None) -> None:
    """Set (or with None reset) TCP's minimum retransmission timeout on ``host``'s LAN route.

    Linux waits at least 200 ms before it retransmits a lost segment (and a tail-loss probe
    with a single segment in flight waits about as long), whatever the round-trip time; on a
    LAN with a sub-millisecond RTT that makes every lost packet a stall of 200 ms or more.  ``ip route change ...
    rto_min 10ms`` is the per-route knob for it.
    """
    lan = host._lan
    net = (
        lan.subnet
        if lan is not None
        else ipaddress.ip_network(f"{host.addr}/{host.prefixlen}", strict=False)
    )
    args = [
        "-n",
        host.name,
        "route",
        "change",
        str(net),
        "dev",
        host.ifname,
        "proto",
        "kernel",
        "scope",
        "link",
        "src",
        host.addr,
    ]
    if rto_min_ms is not None:
        if not rto_min_ms > 0:
            raise ValueError("rto_min_ms must be positive")
        args += ["rto_min", f"{rto_min_ms:g}ms"]
    _ip(*args)


def tcp_counters(host: Host) -> dict:
    """The host namespace's TCP counters (``/proc/net/snmp`` Tcp and ``/proc/net/netstat``
    TcpExt, e.g. ``OutSegs``, ``RetransSegs``, ``TCPTimeouts``, ``TCPLossProbes``)."""
    out: dict = {}
    for path in ("/proc/net/snmp", "/proc/net/netstat"):
        res = host.run(["cat", path], timeout=5)
        lines = res.stdout.splitlines()
        for head, vals in zip(lines[::2], lines[1::2]):
            names, values = head.split(), vals.split()
            if names and names[0] in ("Tcp:", "TcpExt:"):
                out.update(
                    {k: int(v) for k, v in zip(names[1:], values[1:]) if v.lstrip("-").isdigit()}
                )
    return out


# --------------------------------------------------------------------------
# delay without netem: NFQUEUE and a verdict-delaying process
#
# Where the kernel has no sch_netem (and so no qdisc that holds packets for a time), an iptables
# rule ``-j NFQUEUE`` hands every packet of the host's eth0 to a queue in the kernel, and a small
# process in the host's namespace (this file, run as ``python netns.py --nfqueue-delay ...``)
# gives each one its ACCEPT verdict ``delay`` (± ``jitter``, uniform) milliseconds after it was
# queued.  The packet itself never leaves the kernel (only its metadata is copied), so this is
# real delay on real packets: TCP sees the longer RTT, and with jitter, reordering.  Needs the
# kernel's nfnetlink_queue and xt_NFQUEUE, and iptables.

DELAY_CHAIN = "SSK_DELAY"  #: iptables chain (filter table) in the delayed host's namespace
_NFQ_BASE = 7100  #: queue numbers used: _NFQ_BASE + host index
_NETLINK_NETFILTER = 12
_NFNL_SUBSYS_QUEUE = 3
_NFQNL_MSG_PACKET, _NFQNL_MSG_VERDICT, _NFQNL_MSG_CONFIG = 0, 1, 2
_NFQA_PACKET_HDR, _NFQA_VERDICT_HDR = 1, 2
_NFQA_CFG_CMD, _NFQA_CFG_PARAMS, _NFQA_CFG_QUEUE_MAXLEN = 1, 2, 3
_NFQNL_CFG_CMD_BIND, _NFQNL_COPY_META, _NF_ACCEPT = 1, 1, 1
_NLMSG_ERROR, _NLM_F_REQUEST, _NLM_F_ACK = 2, 1, 4


def _nlattr(kind: int, payload: bytes) -> bytes:
    n = 4 + len(payload)
    return struct.pack("=HH", n, kind) + payload + b"\0" * (-n % 4)


def _nfq_message(msg_type: int, queue: int, attrs: Sequence[bytes], seq: int, flags: int) -> bytes:
    body = struct.pack("=BB", socket.AF_UNSPEC, 0) + struct.pack("!H", queue) + b"".join(attrs)
    return (
        struct.pack("=IHHII", 16 + len(body), (_NFNL_SUBSYS_QUEUE << 8) | msg_type, flags, seq, 0)
        + body
    )


def _nl_messages(data: bytes):
    """(type, payload after the nlmsghdr) of each netlink message in ``data``."""
    off = 0
    while off + 16 <= len(data):
        length, kind = struct.unpack_from("=IH", data, off)
        if length < 16:
            break
        yield kind, data[off + 16 : off + length]
        off += (length + 3) & ~3


def _nfqueue_delay_main(queue: int, delay_ms: float, jitter_ms: float, seed: int) -> int:
    """The verdict delayer: bind NFQUEUE ``queue``, accept each packet after its delay."""
    import heapq
    import random

    rng = random.Random(seed)
    sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, _NETLINK_NETFILTER)
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, 33, 16 << 20)  # SO_RCVBUFFORCE (root)
    sock.bind((0, 0))
    for seq, attrs in enumerate(
        (
            [
                _nlattr(
                    _NFQA_CFG_CMD,
                    struct.pack("=BB", _NFQNL_CFG_CMD_BIND, 0) + struct.pack("!H", socket.AF_INET),
                )
            ],
            [
                _nlattr(_NFQA_CFG_PARAMS, struct.pack("!IB", 0, _NFQNL_COPY_META)),
                _nlattr(_NFQA_CFG_QUEUE_MAXLEN, struct.pack("!I", 65536)),
            ],
        ),
        start=1,
    ):
        sock.send(_nfq_message(_NFQNL_MSG_CONFIG, queue, attrs, seq, _NLM_F_REQUEST | _NLM_F_ACK))
        for kind, payload in _nl_messages(sock.recv(65536)):
            if kind == _NLMSG_ERROR and struct.unpack_from("=i", payload)[0] != 0:
                err = -struct.unpack_from("=i", payload)[0]
                print(
                    f"nfqueue {queue}: config failed: {os.strerror(err)}",
                    file=sys.stderr,
                    flush=True,
                )
                return 2
    print("READY", flush=True)
    held: list = []
    n = errors = 0
    packet_type = (_NFNL_SUBSYS_QUEUE << 8) | _NFQNL_MSG_PACKET
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    while not stop:
        timeout = max(0.0, held[0][0] - time.monotonic()) if held else 0.5
        ready, _, _ = select.select([sock], [], [], timeout)
        now = time.monotonic()
        if ready:
            try:
                data = sock.recv(1 << 20)
            except OSError as exc:  # e.g. ENOBUFS: the socket overran
                errors += 1
                if errors <= 10:  # (nobody reads the pipe after READY)
                    print(f"nfqueue {queue}: {exc}", file=sys.stderr, flush=True)
                continue
            for kind, payload in _nl_messages(data):
                if kind != packet_type:
                    continue
                off = 4
                while off + 4 <= len(payload):
                    alen, atype = struct.unpack_from("=HH", payload, off)
                    if alen < 4:
                        break
                    if atype & 0x7FFF == _NFQA_PACKET_HDR:
                        packet_id = struct.unpack_from("!I", payload, off + 4)[0]
                        d = delay_ms + (rng.uniform(-jitter_ms, jitter_ms) if jitter_ms else 0.0)
                        n += 1
                        heapq.heappush(held, (now + max(0.0, d) / 1000.0, n, packet_id))
                        break
                    off += (alen + 3) & ~3
        out = []
        while held and (held[0][0] <= now or stop):  # stopping: let the rest go at once
            _, _, packet_id = heapq.heappop(held)
            out.append(
                _nfq_message(
                    _NFQNL_MSG_VERDICT,
                    queue,
                    [_nlattr(_NFQA_VERDICT_HDR, struct.pack("!II", _NF_ACCEPT, packet_id))],
                    0,
                    _NLM_F_REQUEST,
                )
            )
        if out:
            sock.send(b"".join(out))
    return 0


def link_delay_unavailable_reason() -> str | None:
    """``None`` if :func:`link_delay` works here, else why not."""
    return _probe_link_delay()


@functools.cache
def _probe_link_delay() -> str | None:
    reason = netns_unavailable_reason()
    if reason is not None:
        return reason
    if _tool_bin("iptables") is None:
        return "iptables not installed (apt-get install -y iptables)"
    probe = f"{NAME_ROOT}probe-{os.getpid()}-{secrets.token_hex(3)}"
    proc = None
    try:
        _ip("netns", "add", probe)
        _ip("-n", probe, "link", "set", "lo", "up")
        proc = subprocess.Popen(
            [
                _ip_bin(),
                "netns",
                "exec",
                probe,
                sys.executable,
                os.path.abspath(__file__),
                "--nfqueue-delay",
                str(_NFQ_BASE),
                "30",
                "0",
                "0",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            wait_for_output(proc, "READY", timeout=10.0)
        except (TimeoutError, EOFError) as exc:
            err = (
                proc.stderr.read().decode(errors="replace").strip()
                if proc.poll() is not None
                else ""
            )
            return f"cannot bind an NFQUEUE (nfnetlink_queue): {err or exc}"
        res = _iptables(
            probe,
            "-A",
            "OUTPUT",
            "-o",
            "lo",
            "-p",
            "udp",
            "--dport",
            "9",
            "-j",
            "NFQUEUE",
            "--queue-num",
            str(_NFQ_BASE),
            check=False,
        )
        if res.returncode != 0:
            return f"iptables -j NFQUEUE: {res.stderr.strip() or res.stdout.strip()}"
        script = (
            "import socket,time\n"
            "r=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);r.bind(('127.0.0.1',9))\n"
            "r.settimeout(3);s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n"
            "t=time.monotonic();s.sendto(b'x',('127.0.0.1',9));r.recv(8)\n"
            "print(round((time.monotonic()-t)*1000,1))\n"
        )
        res = _cmd([_ip_bin(), "netns", "exec", probe, sys.executable, "-c", script], check=False)
        if res.returncode != 0:
            return f"a queued packet was not delivered: {res.stderr.strip()[-300:]}"
        if float(res.stdout.strip() or 0) < 25.0:
            return f"a queued packet was not delayed ({res.stdout.strip()} ms for 30 ms)"
    except (OSError, subprocess.SubprocessError, NetnsError) as exc:
        return f"NFQUEUE delay unavailable: {exc}"
    finally:
        if proc is not None:
            _kill_group(proc)
            with contextlib.suppress(Exception):
                proc.wait(timeout=5)
            for stream in (proc.stdout, proc.stderr):
                with contextlib.suppress(Exception):
                    stream.close()
        with contextlib.suppress(Exception):
            _ip("netns", "delete", probe, check=False)
    return None


def link_delay(
    host: Host, delay_ms: float = 0, jitter_ms: float = 0, *, ingress: bool = True, seed: int = 0
) -> None:
    """Delay every packet ``host`` sends on its LAN interface (and, with ``ingress``, every one
    it receives) by ``delay_ms`` ± ``jitter_ms`` (uniform), without netem: NFQUEUE rules and a
    verdict-delaying process in the host's namespace (see above).  ``delay_ms=0`` removes the
    delay.  Raises :class:`NetnsError` when it cannot work (:func:`link_delay_unavailable_reason`).
    """
    if delay_ms < 0 or jitter_ms < 0 or jitter_ms > delay_ms:
        raise ValueError("need 0 <= jitter_ms <= delay_ms")
    lan = host._lan
    if lan is None:
        raise ValueError("link_delay needs a host of a virtual_lan")
    old = lan.delayers.pop(host.index, None)
    if _iptables(host.name, "-n", "-L", DELAY_CHAIN, check=False).returncode == 0:
        _iptables(host.name, "-F", DELAY_CHAIN)  # first the rules, then the process
    if old is not None:
        _kill_group(old, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            old.wait(timeout=5)
    if not delay_ms:
        return
    reason = link_delay_unavailable_reason()
    if reason is not None:
        raise NetnsError(reason)
    queue = _NFQ_BASE + host.index
    proc = host.popen(
        [
            sys.executable,
            os.path.abspath(__file__),
            "--nfqueue-delay",
            str(queue),
            f"{delay_ms:g}",
            f"{jitter_ms:g}",
            str(seed),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    wait_for_output(proc, "READY", timeout=10.0)
    lan.delayers[host.index] = proc
    if _iptables(host.name, "-n", "-L", DELAY_CHAIN, check=False).returncode != 0:
        _iptables(host.name, "-N", DELAY_CHAIN)
        _iptables(host.name, "-A", "OUTPUT", "-j", DELAY_CHAIN)
        _iptables(host.name, "-A", "INPUT", "-j", DELAY_CHAIN)
    _iptables(
        host.name, "-A", DELAY_CHAIN, "-o", host.ifname, "-j", "NFQUEUE", "--queue-num", str(queue)
    )
    if ingress:
        _iptables(
            host.name,
            "-A",
            DELAY_CHAIN,
            "-i",
            host.ifname,
            "-j",
            "NFQUEUE",
            "--queue-num",
            str(queue),
        )


# --------------------------------------------------------------------------
# waiting on real output


def wait_for_output(proc: subprocess.Popen, needle: str, timeout: float) -> str:
    """Read ``proc.stdout`` until ``needle`` appears or ``timeout`` elapses.

    ``proc`` must have been started with ``stdout=subprocess.PIPE`` (text or
    binary).  Output is accumulated on ``proc`` across calls, and the search
    covers only what came after the previous call's match, so successive
    calls can wait for successive markers.  Returns everything read so far
    (all calls) once ``needle`` is found.  Raises ``TimeoutError`` (with the output so far) on the deadline, or
    ``EOFError`` if the process closed stdout first.
    """
    if proc.stdout is None:
        raise ValueError("proc was not started with stdout=PIPE")
    fd = proc.stdout.fileno()
    buf: bytearray = proc.__dict__.setdefault("_netns_out", bytearray())
    start = proc.__dict__.get("_netns_pos", 0)
    want = needle.encode()
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        while (hit := buf.find(want, start)) < 0:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"no {needle!r} within {timeout}s; output so far: {buf.decode(errors='replace')!r}"
                )
            if not sel.select(timeout=left):
                continue
            chunk = os.read(fd, 65536)  # bypass the file object's buffer
            if not chunk:
                raise EOFError(
                    f"stdout closed before {needle!r}; output: {buf.decode(errors='replace')!r}"
                )
            buf += chunk
    proc.__dict__["_netns_pos"] = hit + len(want)
    return buf.decode(errors="replace")


if __name__ == "__main__":  # the NFQUEUE delayer of link_delay, run inside a host namespace
    if len(sys.argv) == 6 and sys.argv[1] == "--nfqueue-delay":
        sys.exit(
            _nfqueue_delay_main(
                int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
            )
        )
    sys.exit("usage: python netns.py --nfqueue-delay QUEUE DELAY_MS JITTER_MS SEED")


# A Zenoh client (on one of the hosts) that follows world/state (every 100 ms of sim time) and
# prints "REACHED <tick>" once the world is at each of the ticks given (comma-separated),
# "SILENT <id>" / "BACK <id>" when an agent is braked / driven again (as the snapshots show it:
# a silence shorter than 100 ms may not show), "END" at world/end. Its session rides out a
# router restart too.
OBSERVER = textwrap.dedent("""
    import sys
    from soundseek.core import wire
    from soundseek.runtime.transport import zconfig
    from soundseek.runtime.transport.zenoh_bus import ZenohBus
    endpoint, run = sys.argv[1], sys.argv[2]
    until = sorted(int(x) for x in sys.argv[3].split(","))
    with ZenohBus(zconfig.make_config("client", endpoint)) as bus:
        bus.subscribe(wire.key_world_state(run))
        bus.subscribe(wire.key_world_end(run))
        print("READY", flush=True)
        silent = set()
        while True:
            d = bus.recv(1.0)
            if d is None:
                continue
            msg = wire.decode(d.payload)
            if msg.kind == "world_end":
                print("END", flush=True)
                break
            now = set(msg.silent)
            for a in sorted(now - silent):
                print(f"SILENT {a} at tick {msg.tick}", flush=True)
            for a in sorted(silent - now):
                print(f"BACK {a} at tick {msg.tick}", flush=True)
            silent = now
            while until and msg.tick >= until[0]:
                print(f"REACHED {until.pop(0)} at tick {msg.tick}", flush=True)
""")


class Deployment:
    """One run's processes on a virtual LAN, the router on ``hosts[0]`` (port ``port``).

    Each process is ``python -m soundseek …`` started on the host it is given, writing to
    ``tmp/logs/<name>.log``; the ground station writes to ``tmp/gs``. ``client_config`` (json5
    text) is given to every world, agent and ground-station process as ``--config``.
    """

    CLI = (sys.executable, "-m", "soundseek")

    def __init__(
        self,
        hosts,
        tmp,
        scenario,
        run: str,
        *,
        client_config: str | None = None,
        port: int = 7447,
        timeout: float = 60.0,
    ) -> None:
        self.hosts = hosts
        self.tmp = Path(tmp)
        self.run = run
        self.timeout = timeout
        self.root = Path(__file__).resolve().parents[1]
        self.endpoint = f"tcp/{hosts[0].addr}:{port}"
        self.scenario_file = self.tmp / "scenario.json"
        self.scenario_file.write_text(json.dumps(scenario.to_dict(), indent=1))
        self.client_config = None
        if client_config is not None:
            self.client_config = self.tmp / "client.json5"
            self.client_config.write_text(client_config)
        self.out = self.tmp / "gs"
        self.logs = self.tmp / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict = {}
        self.router = None
        self.start_router()

    def start_router(self) -> float:
        """Start the router on hosts[0]; returns the wall time (time.time()) it listened at."""
        self.router = self.hosts[0].popen(
            [*self.CLI, "router", "--listen", self.endpoint],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=self.root,
        )
        wait_for_output(self.router, "listening on", timeout=15.0)
        return time.time()

    def kill_router(self) -> float:
        """SIGKILL the router (our own process, by pid); returns the wall time of the kill."""
        t = time.time()
        os.kill(self.router.pid, signal.SIGKILL)
        self.router.wait(5.0)
        return t

    def common(self) -> list:
        cfg = ["--config", str(self.client_config)] if self.client_config else []
        return [
            *cfg,
            "--mode",
            "client",
            "--connect",
            self.endpoint,
            "--run",
            self.run,
            "--scenario-file",
            str(self.scenario_file),
        ]

    def start(self, name: str, host, *argv: str) -> subprocess.Popen:
        with open(self.logs / f"{name}.log", "ab") as fh:
            proc = host.popen(
                [*self.CLI, *argv], stdout=fh, stderr=subprocess.STDOUT, cwd=self.root
            )
        self.procs[name] = proc
        return proc

    def world(self, host, *extra: str) -> subprocess.Popen:
        return self.start("world", host, "world", *self.common(), *extra)

    def ground_station(self, host) -> subprocess.Popen:
        return self.start("gs", host, "ground-station", *self.common(), "--out", str(self.out))

    def agent(self, host, ident: int, name: str | None = None) -> subprocess.Popen:
        return self.start(
            name or f"agent{ident}", host, "agent", *self.common(), "--id", str(ident)
        )

    def observer(self, host, *until: int) -> subprocess.Popen:
        """Start an :data:`OBSERVER` on ``host`` (reporting each tick of ``until``); read it
        with :func:`wait_for_output`."""
        obs = host.popen(
            [
                sys.executable,
                "-c",
                OBSERVER,
                self.endpoint,
                self.run,
                ",".join(map(str, until or (0,))),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=self.root,
        )
        wait_for_output(obs, "READY", timeout=15.0)
        return obs

    def wait_alive(self, host, alive: str, timeout: float = 120.0) -> str:
        """Ask ``soundseek status`` on ``host`` until its line for this run says ``alive``
        (e.g. ``"ground station, 4 agents"``): each of those processes has a Zenoh session
        open, its subscriptions declared. Returns the last status output; fails the test with
        every log at ``timeout``."""
        import pytest

        want = f"run {self.run}: alive: {alive}"
        cmd = [*self.CLI, "status", "--connect", self.endpoint, "--run", self.run]
        deadline = time.monotonic() + timeout
        out = ""
        while time.monotonic() < deadline:
            proc = host.popen(
                [*cmd, "--listen-time", "0.1"],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                cwd=self.root,
            )
            out = proc.communicate(timeout=60.0)[0]
            if want in out.splitlines():
                return out
            time.sleep(0.5)
        pytest.fail(f"not {want!r} after {timeout:.0f} s: {out}\n{self.all_logs()}")

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def wait(self, name: str, timeout: float | None = None) -> int:
        import pytest

        timeout = self.timeout if timeout is None else timeout
        try:
            return self.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{name} still running after {timeout:.0f} s; logs:\n{self.all_logs()}")

    def summary(self, timeout: float | None = None) -> dict:
        rc = self.wait("gs", timeout)
        assert rc == 0, f"ground station exited with {rc}:\n{self.all_logs()}"
        return json.loads((self.out / "summary.json").read_text())

    def all_logs(self, tail: int = 3000) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-tail:]}"
            for p in sorted(self.logs.glob("*.log"))
        )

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
    with virtual_lan(2) as hosts:            # list[Host]
        hosts[0].name, hosts[0].addr
        proc = hosts[0].popen([...], stdout=subprocess.PIPE)
        res = hosts[1].run([...], timeout=5)  # CompletedProcess (text)
        netem(hosts[0], loss_pct=100)         # tc netem on eth0 in the host ns
        netem(hosts[0])                       # all zero: back to the default qdisc
    wait_for_output(proc, "READY", timeout=5)
    list_namespaces(), remove_stale_namespaces()

Needs root and iproute2 (``ip``, ``tc``); :func:`netem` also needs the
``sch_netem`` qdisc in the kernel.  The ``*_unavailable_reason`` functions
detect what is missing so tests can skip with a clear reason.
"""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import os
import re
import secrets
import selectors
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Iterator, Sequence

__all__ = [
    "DEFAULT_SUBNET",
    "HOST_IFNAME",
    "Host",
    "VirtualLan",
    "list_namespaces",
    "netem",
    "netem_unavailable_reason",
    "netns_unavailable_reason",
    "remove_stale_namespaces",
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
        (p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip") if os.access(p, os.X_OK)),
        None,
    )


def _tc_bin() -> str | None:
    return shutil.which("tc") or next(
        (p for p in ("/usr/sbin/tc", "/sbin/tc", "/usr/bin/tc", "/bin/tc") if os.access(p, os.X_OK)),
        None,
    )


def _cmd(argv: Sequence[str], *, check: bool = True, timeout: float = _CMD_TIMEOUT) -> subprocess.CompletedProcess:
    """Run a short configuration command, capturing text output."""
    res = subprocess.run(
        list(argv),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and res.returncode != 0:
        raise NetnsError(f"{' '.join(argv)!r} failed (rc={res.returncode}): {res.stderr.strip() or res.stdout.strip()}")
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


@functools.lru_cache(maxsize=None)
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


@functools.lru_cache(maxsize=None)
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
        res = _cmd([tc, "-n", probe, "qdisc", "replace", "dev", "lo", "root", "netem",
                    "loss", "1%", "delay", "1ms", "1ms"], check=False)
        if res.returncode != 0:
            return ("netem unavailable: the kernel has no sch_netem qdisc (built in or as a module): "
                    f"{res.stderr.strip()}")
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

    name: str                       #: network namespace name
    addr: str                       #: IPv4 address of eth0 (no prefix length)
    index: int                      #: position in the LAN (0-based)
    ifname: str = HOST_IFNAME       #: LAN interface inside the namespace
    prefixlen: int = 24
    _lan: "VirtualLan | None" = field(default=None, repr=False, compare=False)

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

    def run(self, argv: Sequence[str], timeout: float = 10.0, *, input: str | None = None,
            check: bool = False) -> subprocess.CompletedProcess:
        """Run ``argv`` in this namespace to completion (text output captured).

        On timeout the process group is killed and ``subprocess.TimeoutExpired``
        is raised.  With ``check=True`` a non-zero exit raises
        ``subprocess.CalledProcessError``.
        """
        proc = self.popen(argv, stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(input=input, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            _kill_group(proc)
            out, err = exc.output, exc.stderr
            try:   # a detached grandchild may still hold the pipes open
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
    namespaces: list[str] = field(default_factory=list)   # created, in order
    procs: list[subprocess.Popen] = field(default_factory=list)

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
            for ns in left:   # one more try; e.g. a slow-dying process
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
            raise NetnsError(f"{ifname} in {ns} did not come up: {res.stdout.strip() or res.stderr.strip()}")
        time.sleep(0.01)


@contextlib.contextmanager
def virtual_lan(n_hosts: int, *, prefix: str | None = None,
                subnet: str = DEFAULT_SUBNET) -> Iterator[list[Host]]:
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
        _ip("-n", sw, "link", "add", "br0", "type", "bridge", "stp_state", "0", "forward_delay", "0")
        _ip("-n", sw, "link", "set", "br0", "up")
        for i in range(n_hosts):
            ns = f"{prefix}-h{i}"
            _ip("netns", "add", ns)
            lan.namespaces.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            port = f"p{i}"
            # Created in the switch namespace, peer goes straight into the host
            # namespace: the root namespace never sees either end.
            _ip("-n", sw, "link", "add", port, "type", "veth",
                "peer", "name", HOST_IFNAME, "netns", ns)
            _ip("-n", sw, "link", "set", port, "master", "br0")
            _ip("-n", sw, "link", "set", port, "up")
            addr = net[i + 1]
            _ip("-n", ns, "addr", "add", f"{addr}/{net.prefixlen}", "dev", HOST_IFNAME)
            _ip("-n", ns, "link", "set", HOST_IFNAME, "up")
            lan.hosts.append(Host(name=ns, addr=str(addr), index=i, prefixlen=net.prefixlen, _lan=lan))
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
        if res.returncode != 0 and "No such file" not in res.stderr and "Cannot delete qdisc with handle of zero" not in res.stderr:
            raise NetnsError(f"cannot clear qdisc on {host.name}/{host.ifname}: {res.stderr.strip()}")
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
                raise TimeoutError(f"no {needle!r} within {timeout}s; output so far: {buf.decode(errors='replace')!r}")
            if not sel.select(timeout=left):
                continue
            chunk = os.read(fd, 65536)   # bypass the file object's buffer
            if not chunk:
                raise EOFError(f"stdout closed before {needle!r}; output: {buf.decode(errors='replace')!r}")
            buf += chunk
    proc.__dict__["_netns_pos"] = hit + len(want)
    return buf.decode(errors="replace")

"""What the whole test run shares: captured runs, the command-line and wait helpers, and the
realism requirements (network namespaces, netem, packet loss, link delay).

* ``captured`` (session): ``captured(scenario, run)`` is ``replay.capture_run`` computed once per
  scenario and run name for the whole test run; modules that need the same run share it.
* ``soundseek`` (session): ``soundseek(*args)`` runs ``python -m soundseek ARGS`` from the
  checkout and returns the ``CompletedProcess`` (text, captured, never raising on status).
* ``wait_until`` (session): ``wait_until(pred, what, limit)`` polls ``pred`` until it is true and
  fails the test naming ``what`` after ``limit`` seconds (a generous limit: the condition, not
  the time, is what a test asserts).
* ``@pytest.mark.needs("netns", "packet_loss", ...)``: the probes run when such a test is set up,
  never at import (``pytest --collect-only`` builds no namespace), each once per test run. An
  unmet requirement skips the test with the probe's reason; with ``SOUNDSEEK_REQUIRE_NETNS=1`` in
  the environment it fails it instead (``=netns,packet_loss``: only those requirements fail, the
  others still skip; ``.ci/run`` sets it to what the machine's kernel offers). The terminal
  summary lists every realism test that ran and every one skipped this way.
"""

from __future__ import annotations

import functools
import json
import os

import pytest
from support import run_soundseek, wait_until

REQUIRE_ENV = "SOUNDSEEK_REQUIRE_NETNS"

#: requirement -> (probe in tests/netns.py, what to install)
REQUIREMENTS = {
    "netns": ("netns_unavailable_reason", "needs root and iproute2"),
    "netem": ("netem_unavailable_reason", "needs the kernel's sch_netem"),
    "packet_loss": (
        "packet_loss_unavailable_reason",
        "needs nftables or iptables: apt-get install -y nftables",
    ),
    "link_delay": (
        "link_delay_unavailable_reason",
        "needs iptables and the kernel's nfnetlink_queue",
    ),
    "private_mount": (
        "private_mount_unavailable_reason",
        "needs root and unshare (util-linux) to mount a small tmpfs",
    ),
}

_SKIPPED: list = []  # (nodeid, reason) of the tests skipped for want of a requirement
_RAN: list = []  # (nodeid, requirements) of the realism tests whose requirements were all met


def required_names() -> set[str]:
    """The requirements whose absence fails a test: SOUNDSEEK_REQUIRE_NETNS is unset or ``0``
    (none), ``1`` (all) or a comma-separated list of requirement names."""
    value = os.environ.get(REQUIRE_ENV, "").strip()
    if value in ("", "0"):
        return set()
    if value == "1":
        return set(REQUIREMENTS)
    names = {n.strip() for n in value.split(",") if n.strip()}
    unknown = names - set(REQUIREMENTS)
    if unknown:
        raise pytest.UsageError(
            f"{REQUIRE_ENV}={value!r}: unknown requirement(s) {', '.join(sorted(unknown))} "
            f"(known: {', '.join(REQUIREMENTS)}; or 1 for all)"
        )
    return names


@functools.cache
def probe(name: str) -> str | None:
    """The reason requirement ``name`` is unmet on this machine, or None (probed once)."""
    import netns

    fn, _hint = REQUIREMENTS[name]
    return getattr(netns, fn)()


def unmet(nodeid: str, name: str, reason: str):
    """Skip (or, when required, fail) the running test for want of realism requirement ``name``."""
    if name in required_names():
        pytest.fail(f"{REQUIRE_ENV} is set but {reason}", pytrace=False)
    _SKIPPED.append((nodeid, reason))
    pytest.skip(reason)


def pytest_configure(config):
    required_names()  # a misspelt switch stops the run before any test
    from soundseek.runtime.processes.kernel_cache import drop_stale_kernels

    drop_stale_kernels()  # the tests run the kernels as the sources are now, not as cached
    config.addinivalue_line(
        "markers",
        "needs(*names): realism requirements (netns, netem, packet_loss, link_delay) probed at "
        f"setup; unmet ones skip the test, or fail it with {REQUIRE_ENV}=1 (or =NAME,NAME)",
    )


@pytest.fixture(autouse=True)
def _realism_requirements(request):
    names = [name for mark in request.node.iter_markers("needs") for name in mark.args]
    for name in names:
        if name not in REQUIREMENTS:
            raise ValueError(f"unknown requirement {name!r}")
        reason = probe(name)
        if reason is not None:
            if "unavailable" not in reason:
                reason = f"{name} unavailable: {reason}"
            unmet(request.node.nodeid, name, f"{reason} ({REQUIREMENTS[name][1]})")
    if names:
        _RAN.append((request.node.nodeid, names))


@pytest.fixture
def realism_unmet(request):
    """``realism_unmet(reason, name="netem")``: skip, or fail when ``name`` is required, for a
    requirement found unmet only while the test runs (a kernel without sch_netem, say)."""

    return lambda reason, name="netem": unmet(request.node.nodeid, name, reason)


def pytest_terminal_summary(terminalreporter):
    tr = terminalreporter
    skipped = {nodeid for nodeid, _ in _SKIPPED}
    ran = [(nodeid, names) for nodeid, names in _RAN if nodeid not in skipped]
    if ran:
        tr.section(f"realism items run: {len(ran)}", sep="-", green=True)
        for nodeid, names in ran:
            tr.line(f"RAN {nodeid} (needs {', '.join(names)})")
    if not _SKIPPED:
        return
    tr.section(f"realism items skipped: {len(_SKIPPED)}", sep="-", yellow=True)
    for nodeid, reason in _SKIPPED:
        tr.line(f"SKIPPED {nodeid}: {reason}")
    tr.line(f"(set {REQUIRE_ENV}=1 on a machine that should run them: then they fail)")


# ---------------------------------------------------------------- captured runs
@pytest.fixture(scope="session")
def captured():
    """``captured(scenario, run="local")``: (messages, summary) of ``replay.capture_run``, computed
    once per scenario and run name in the whole test run. Callers must not mutate them."""
    from soundseek.runtime.engines.replay import capture_run

    cache: dict = {}

    def get(scenario, run: str = "local"):
        key = (json.dumps(scenario.to_dict(), sort_keys=True), run)
        if key not in cache:
            msgs, summary = capture_run(scenario, run)
            cache[key] = (tuple(msgs), summary)
        return cache[key]

    return get


# ---------------------------------------------------------------- the command line, waiting
@pytest.fixture(scope="session")
def soundseek():
    return run_soundseek


@pytest.fixture(scope="session", name="wait_until")
def wait_until_fixture():
    return wait_until

"""What the benchmark scripts share (this folder is on ``sys.path`` when one of them runs)."""

from __future__ import annotations

from pathlib import Path


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (printed with measurements: the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def inboxes(scenario, run: str = "local", agent: int = 0) -> tuple:
    """What the world and agent ``agent`` receive in an in-memory run of ``scenario``, in order:
    (the commands, the agent's deliveries), each [(key, payload), ...]."""
    from agent.node import agent_node
    from soundseek.core import wire
    from soundseek.core.bus import key_matches
    from soundseek.runtime.replay import capture_run

    msgs, _summary = capture_run(scenario, run=run)
    subs = agent_node(scenario, run, agent).subscriptions()
    cmds = [(k, p) for k, p in msgs if key_matches(f"{wire.prefix(run)}/agent/*/cmd", k)]
    mine = [(k, p) for k, p in msgs if any(key_matches(pat, k) for pat in subs)]
    return cmds, mine


def replay(node, inbox, run: str = "local", gap_s: float = 0.0) -> list:
    """Feed ``inbox`` to ``node`` through its own receive path (``soundseek.core.node.dispatch``:
    decode, guard, step, encode); the CPU seconds of each delivery (``gap_s`` of sleep after
    each). Raises if the node refused anything (the replay would not be the run)."""
    import time

    from soundseek.core.bus import PUT, Delivery
    from soundseek.core.node import Rejections, dispatch

    rej = Rejections("replay")
    costs = []
    for key, payload in inbox:
        t0 = time.thread_time()
        dispatch(node, run, Delivery(PUT, key, payload), rej)
        costs.append(time.thread_time() - t0)
        if gap_s:
            time.sleep(gap_s)
    if rej.total:
        raise RuntimeError(f"replay: the node refused {rej.total} messages")
    return costs

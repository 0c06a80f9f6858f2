"""Fault windows (:meth:`soundseek.core.faults.FaultPlan.windows`) as lines a person reads: in the
log's ``/log`` channel and at the end of ``soundseek run``."""

from __future__ import annotations


def _groups(groups) -> str:
    return " | ".join(",".join(str(a) for a in g) for g in groups)


def describe(e: dict) -> str:
    """One fault event as a line: what happens, to whom, when."""
    ev, t = e["event"], e["t"]
    if ev == "loss active":
        links = ", ".join(e["keys"])
        ends = ""
        if "from" in e:
            ends += f" from agents {','.join(map(str, e['from']))}"
        if "to" in e:
            ends += f" to agents {','.join(map(str, e['to']))}"
        burst = f", mean burst {e['burst']:g}" if e["burst"] > 1.0 else ""
        delay = f", delay {e['delay_ms']:g} ms" if e["delay_ms"] else ""
        return (
            f"fault: loss {e['loss']:.0%}{burst}{delay} on peer links {links}{ends}, "
            f"from t = {t:.3f} s to the end ({e['until']:.3f} s)"
        )
    if ev == "partition start":
        return (
            f"fault: partition {_groups(e['groups'])} starts at t = {t:.3f} s "
            f"(until {e['end']:.3f} s)"
        )
    if ev == "partition end":
        return f"fault: partition {_groups(e['groups'])} ends at t = {t:.3f} s"
    if ev == "kill":
        return f"fault: agent {e['agent']} killed at t = {t:.3f} s"
    if ev == "restart":
        return f"fault: agent {e['agent']} restarted at t = {t:.3f} s"
    return f"fault: {ev} at t = {t:.3f} s"

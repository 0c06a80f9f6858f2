"""The lines ``soundseek run`` prints about a run's faults (``summary["faults"]``), beside its
results: what was lost out of what was sent, per link class, and when each fault window acted."""

from __future__ import annotations

from ground_station.fault_events import describe


def fault_lines(faults: dict | None) -> list:
    """Readable lines of a summary's ``faults`` section (none without one)."""
    if not faults:
        return []
    lost, sent = faults.get("lost", {}), faults.get("sent", {})
    parts = []
    for cls in sorted(set(sent) | (set(lost) - {"partition"})):
        n, of = lost.get(cls, 0), sent.get(cls, 0)
        share = f" ({n / of:.1%})" if of else ""
        parts.append(f"{cls} {n} of {of}{share}")
    if "partition" in lost:
        parts.append(f"{lost['partition']} across the partition")
    lines = [
        f"faults: lost {', '.join(parts) if parts else 'nothing'} (peer messages, per receiver)"
    ]
    for e in faults.get("events", ()):
        lines.append(f"  {describe(e).removeprefix('fault: ')}")
    if faults.get("last_fault_end") is not None:
        conv = faults.get("map_converged_at")
        tail = ""
        if "map_converged_at" in faults:
            tail = (
                "; the maps never became equal again"
                if conv is None
                else f"; every map equal again at t = {conv:.3f} s"
            )
        lines.append(f"  last fault ended at t = {faults['last_fault_end']:.3f} s{tail}")
    if faults.get("replicas_equal") is False:
        lines.append("  the agents' maps differ at the end")
    return lines

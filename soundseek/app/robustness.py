"""What communication dropouts do to the multi-source search: a sweep of loss and partitions.

Peer links (explored-area changes between explorers) lose messages independently or in bursts
(Gilbert–Elliott, mean burst 4 messages) at 0, 10, 30, 50 and 80 %, or the team is split in two
halves for 30, 60 or 120 s; each configuration runs R seeds of the in-memory engine (the node
code itself, with its seeded receiver-side fault model). Reported: located targets (mean and
spread) and when the replicas of the map became equal again.
"""

from __future__ import annotations

import csv
import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from soundseek.app.progress import Progress
from soundseek.core.faults import parse_faults
from soundseek.core.params import Scenario

LOSSES = (0.0, 0.1, 0.3, 0.5, 0.8)
PARTITIONS = (30.0, 60.0, 120.0)
PARTITION_START = 300.0
BURST = 4.0
HEADER = [
    "config",
    "loss",
    "burst",
    "partition_s",
    "run",
    "seed",
    "located",
    "detections",
    "replicas_equal",
    "map_converged_at",
    "lost",
]


def configs() -> list:
    out = [("clean", 0.0, 1.0, 0.0)]
    for loss in LOSSES[1:]:
        out.append((f"loss {loss:g}", loss, 1.0, 0.0))
        out.append((f"bursty {loss:g}", loss, BURST, 0.0))
    for d in PARTITIONS:
        out.append((f"partition {d:g} s", 0.0, 1.0, d))
    return out


def _doc(loss: float, burst: float, part: float) -> dict:
    doc: dict = {}
    if loss > 0:
        rule = {"keys": ["map/**"], "loss": loss}
        if burst > 1:
            rule["burst"] = burst
        doc["link"] = [rule]
    if part > 0:
        doc["partition"] = [
            {"groups": [[0, 1], [2, 3]], "start": PARTITION_START, "end": PARTITION_START + part}
        ]
    return doc


def _job(args):
    from soundseek.runtime.engine import run_memory

    name, loss, burst, part, run, seed, targets = args
    s = Scenario(seed=seed).replace(multi__n_targets=targets)
    plan = parse_faults(_doc(loss, burst, part), s.n_agents, s.end_time)
    r = run_memory(s, run=f"rob{run}", faults=plan)
    f = r.get("faults", {})
    return [
        name,
        loss,
        burst,
        part,
        run,
        seed,
        r["located"],
        len(r["detections"]),
        int(bool(r["replicas_equal"])),
        "" if f.get("map_converged_at") is None else f"{f['map_converged_at']:.2f}",
        sum(f.get("lost", {}).values()),
    ]


def robustness(out_dir, runs: int = 10, targets: int = 5, jobs=None, seed: int = 0) -> list:
    work = [
        (name, loss, burst, part, r, seed + r, targets)
        for (name, loss, burst, part) in configs()
        for r in range(runs)
    ]
    prog = Progress(len(work), "robustness", lines_every=30.0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(work)))
    # every finished run is on disk at once (an interrupted sweep keeps what it did); the file
    # is rewritten in configuration order at the end
    with open(out / "robustness.csv", "w", newline="") as fh, ProcessPoolExecutor(n_jobs) as ex:
        w = csv.writer(fh)
        w.writerow(HEADER)
        fh.flush()
        futures = [ex.submit(_job, job) for job in work]
        for fut in as_completed(futures):
            row = fut.result()
            rows.append(row)
            w.writerow(row)
            fh.flush()
            prog.update(len(rows), None)
    prog.close()
    order = {(name, r): i for i, (name, *_x, r, _s, _t) in enumerate(work)}
    rows.sort(key=lambda row: order[(row[0], row[4])])
    with open(out / "robustness.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        w.writerows(rows)
    plot(rows, out / "robustness.png")
    return rows


def summarise(rows) -> list:
    """Per configuration: (name, runs, mean located, sd, replicas equal, mean convergence)."""
    out = []
    for name, *_ in configs():
        sel = [r for r in rows if r[0] == name]
        if not sel:
            continue
        loc = [r[6] for r in sel]
        mean = sum(loc) / len(loc)
        sd = math.sqrt(sum((x - mean) ** 2 for x in loc) / (len(loc) - 1)) if len(loc) > 1 else 0.0
        conv = [float(r[9]) - (PARTITION_START + r[3]) for r in sel if r[3] > 0 and r[9] != ""]
        out.append(
            (
                name,
                len(sel),
                mean,
                sd,
                sum(r[8] for r in sel),
                sum(conv) / len(conv) if conv else None,
            )
        )
    return out


def format_table(rows) -> str:
    lines = [
        "| configuration | runs | located (mean ± sd) | replicas equal at the end | "
        "map equal again after the partition [s] |",
        "|---|---|---|---|---|",
    ]
    for name, n, mean, sd, eq, conv in summarise(rows):
        c = "" if conv is None else f"{conv:.2f}"
        lines.append(f"| {name} | {n} | {mean:.2f} ± {sd:.2f} | {eq}/{n} | {c} |")
    return "\n".join(lines)


def plot(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = {name: (mean, sd) for name, _n, mean, sd, _e, _c in summarise(rows)}
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for label, prefix in (("independent", "loss"), ("bursty (mean burst 4)", "bursty")):
        xs, ys, es = [0.0], [stats["clean"][0]], [stats["clean"][1]]
        for loss in LOSSES[1:]:
            key = f"{prefix} {loss:g}"
            if key in stats:
                xs.append(loss)
                ys.append(stats[key][0])
                es.append(stats[key][1])
        a1.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=label)
    a1.set_xlabel("peer-link loss")
    a1.set_ylabel("located targets (mean ± sd)")
    a1.set_ylim(bottom=0)
    a1.legend()
    a1.grid(alpha=0.3)
    names = ["clean"] + [f"partition {d:g} s" for d in PARTITIONS]
    a2.bar(
        range(len(names)),
        [stats.get(n, (0, 0))[0] for n in names],
        yerr=[stats.get(n, (0, 0))[1] for n in names],
        capsize=3,
    )
    a2.set_xticks(range(len(names)), names, rotation=15)
    a2.set_ylabel("located targets (mean ± sd)")
    a2.grid(alpha=0.3, axis="y")
    fig.suptitle("Multi-source search under communication faults")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)

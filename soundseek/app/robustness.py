"""What communication dropouts cost the multi-source search: a paired sweep of loss, partitions
and the baselines that frame them.

Configurations: ``clean`` (4 explorers sharing explored areas), peer-link (``map/**``) loss at
10/30/50/80 %, independent and bursty (Gilbert–Elliott, mean burst 4 messages), partitions of the
team into two halves for 30/60/120 s (from t = 450 s in the dropout preset, when the first
sources are being found; 300 s in the paper preset), and the baselines ``no comm`` (every map
message lost) and ``team 1``/``team 2``/``team 8`` (clean; ``clean`` is team 4). Every
configuration runs the same seeds (run r has seed S + r), on the in-memory engine (the node code,
with its seeded receiver-side fault model), so differences to ``clean`` are paired.

Two presets: ``dropout`` (default: 5 sources, 700 s, 100 ms control period; a clean team locates
about 70 % of the sources, so the located count does not saturate) and ``paper`` (the paper's
1000 s with 3–8 sources, run r having 3 + r mod 6, 10 ms control period).

Each run is one task of a :mod:`~soundseek.runtime.pool` (local processes or a Dask cluster);
rows go to ``robustness.csv`` as the runs finish, and a sweep started again on the same
directory runs only what is missing. The metrics are the run summary's (``search`` section,
:mod:`soundseek.model.search`); the statistics and figures are in :mod:`soundseek.app.stats`.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from soundseek.app.progress import Progress
from soundseek.core.faults import parse_faults
from soundseek.core.params import Scenario

LOSSES = (0.1, 0.3, 0.5, 0.8)
PARTITIONS = (30.0, 60.0, 120.0)
PARTITION_START = 300.0
BURST = 4.0
TEAMS = (1, 2, 8)

#: name -> (sources (an int, or None for the paper's 3 + run mod 6), duration [s], control
#: period [ms], the largest number of sources a run has, when partitions start [s])
PRESETS = {
    "dropout": (5, 700.0, 100, 5, 450.0),
    "paper": (None, 1000.0, 10, 8, PARTITION_START),
}

BASE_HEADER = [
    "preset",
    "config",
    "agents",
    "loss",
    "burst",
    "partition_s",
    "run",
    "seed",
    "sources",
    "duration_s",
    "located",
    "located_mean",
    "detections",
    "redundant_detections",
    "spurious_detections",
    "listening_s",
    "redundant_listening_s",
    "distance_mean_m",
    "distance_m",
    "replicas_equal",
    "replicas_differ_fraction",
    "replicas_differ_longest_s",
    "map_converged_at",
    "map_equal_after_s",
    "lost",
]


class SweepError(Exception):
    """Bad input to the sweep (unknown configuration or preset, a CSV of another sweep)."""


def header(preset: str) -> list:
    """The CSV's columns: the run's numbers, then t_located_1 … t_located_K (empty: censored)."""
    return BASE_HEADER + [f"t_located_{j}" for j in range(1, PRESETS[preset][3] + 1)]


def configs() -> list:
    """(name, agents, loss, burst, partition [s]) of every configuration, in table order."""
    out = [("clean", 4, 0.0, 1.0, 0.0)]
    for loss in LOSSES:
        out.append((f"loss {loss:g}", 4, loss, 1.0, 0.0))
        out.append((f"bursty {loss:g}", 4, loss, BURST, 0.0))
    for d in PARTITIONS:
        out.append((f"partition {d:g} s", 4, 0.0, 1.0, d))
    out.append(("no comm", 4, 1.0, 1.0, 0.0))
    for n in TEAMS:
        out.append((f"team {n}", n, 0.0, 1.0, 0.0))
    return out


def select(names: str | None) -> list:
    """The configurations named in a comma-separated list (all when None), in table order."""
    every = configs()
    if not names:
        return every
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    known = {c[0] for c in every}
    for n in wanted:
        if n not in known:
            raise SweepError(
                f"unknown configuration {n!r}; known: " + ", ".join(c[0] for c in every)
            )
    if not wanted:
        raise SweepError("no configuration given")
    return [c for c in every if c[0] in wanted]


def partition_start(duration: float, start: float = PARTITION_START) -> float:
    """When partitions begin: at ``start`` (the preset's) if the longest partition ends before
    the run does, else a quarter into the run (runs cut short with ``--duration``)."""
    return start if start + max(PARTITIONS) < duration else duration / 4


def _doc(
    loss: float, burst: float, part: float, agents: int = 4, duration=1000.0, start=PARTITION_START
) -> dict:
    doc: dict = {}
    if loss > 0:
        rule = {"keys": ["map/**"], "loss": loss}
        if burst > 1:
            rule["burst"] = burst
        doc["link"] = [rule]
    if part > 0:
        half = agents // 2
        doc["partition"] = [
            {
                "groups": [list(range(half)), list(range(half, agents))],
                "start": partition_start(duration, start),
                "end": partition_start(duration, start) + part,
            }
        ]
    return doc


def scenario(preset: str, run: int, seed: int, agents: int = 4, duration=None) -> Scenario:
    """The scenario of run ``run`` (seed ``seed``) of a preset."""
    sources, dur, period, _k, _start = PRESETS[preset]
    n = sources if sources is not None else 3 + run % 6
    return Scenario(seed=seed).replace(
        multi__n_targets=n,
        multi__n_agents=agents,
        multi__duration=float(duration or dur),
        physics__control_period_ms=period,
    )


def _f(x, digits: int = 6) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def run_row(job) -> list:
    """One whole run of the sweep (a pool task): its CSV row."""
    from soundseek.runtime.engine import run_memory

    preset, name, run, seed, duration = job
    _name, agents, loss, burst, part = next(c for c in configs() if c[0] == name)
    s = scenario(preset, run, seed, agents, duration)
    doc = _doc(loss, burst, part, agents, s.end_time, PRESETS[preset][4])
    plan = parse_faults(doc, s.n_agents, s.end_time)
    r = run_memory(s, run=f"rob{run}", faults=plan)
    f = r.get("faults", {})
    sr = r["search"]
    conv = f.get("map_converged_at")
    fault_end = f.get("last_fault_end")
    dist = sr["distance_m"]
    times = sr["located_at"]
    located_mean = sum(s.end_time - t for t in times if t is not None) / s.end_time
    k = PRESETS[preset][3]
    return [
        preset,
        name,
        agents,
        loss,
        burst,
        part,
        run,
        seed,
        s.multi.n_targets,
        s.end_time,
        r["located"],
        _f(located_mean),
        len(r["detections"]),
        sr["redundant_detections"],
        sr["spurious_detections"],
        _f(sr["listening_s"], 3),
        _f(sr["redundant_listening_s"], 3),
        _f(sum(dist) / len(dist), 3),
        ";".join(f"{d:.3f}" for d in dist),
        int(bool(r["replicas_equal"])),
        _f(sr["replicas_differ_fraction"]),
        _f(sr["replicas_differ_longest_s"], 3),
        _f(conv, 2),
        _f(None if conv is None or not fault_end else conv - fault_end, 2),
        sum(f.get("lost", {}).values()),
    ] + [_f(t, 2) for t in (times + [None] * k)[:k]]


def _key(row) -> tuple:
    """What identifies a run in the CSV: (preset, config, run, seed)."""
    return (row[0], row[1], int(row[6]), int(row[7]))


def read_done(path: Path, head: list) -> list:
    """The complete rows already in ``path`` (a sweep that was stopped), each once; raises
    SweepError for a file of another sweep. A torn last line (the sweep killed mid-write) and
    repeated rows are dropped."""
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    if not rows:
        return []
    if rows[0] != head:
        raise SweepError(
            f"{path} holds another sweep (its columns differ): use another --out or remove it"
        )
    seen: set = set()
    out = []
    for row in rows[1:]:
        if len(row) != len(head):
            continue
        try:
            key = _key(row)
        except ValueError:
            continue
        if key not in seen:
            seen.add(key)
            out.append(row)
    return out


def _write(path: Path, head: list, rows) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(rows)
    os.replace(tmp, path)


def robustness(
    out_dir,
    seeds: int = 20,
    preset: str = "dropout",
    names: str | None = None,
    jobs=None,
    seed: int = 0,
    cluster: str | None = None,
    duration: float | None = None,
    figures: bool = True,
    stream=None,
) -> list:
    """Run (or finish) the sweep into ``out_dir``; returns every row (as CSV strings) in
    configuration order. ``duration`` overrides the preset's (short runs for tests)."""
    from soundseek.runtime.pool import open_pool

    if preset not in PRESETS:
        raise SweepError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    if seeds < 1:
        raise SweepError("--seeds must be at least 1")
    chosen = select(names)
    head = header(preset)
    out = Path(out_dir)
    path = out / "robustness.csv"
    work = [(preset, c[0], r, seed + r, duration) for c in chosen for r in range(seeds)]
    order = {(preset, name, r, s): i for i, (_p, name, r, s, _d) in enumerate(work)}
    done = read_done(path, head)
    stray = [row for row in done if _key(row) not in order]
    if stray:
        raise SweepError(
            f"{path} holds runs this sweep would not make (another --seed, --seeds or "
            f"--configs): use another --out or remove it"
        )
    have = {_key(row) for row in done}
    # seed-major: a sweep stopped early has every configuration at the seeds it did finish
    todo = sorted(
        (j for j in work if (j[0], j[1], j[2], j[3]) not in have),
        key=lambda j: (j[2], order[(j[0], j[1], j[2], j[3])]),
    )
    pool = open_pool(cluster, jobs)  # before any file is touched: a bad address changes nothing
    out.mkdir(parents=True, exist_ok=True)
    _write(path, head, done)  # drops a torn last line and repeats before appending
    rows = list(done)
    resumed = f", {len(done)} done before" if done else ""
    prog = Progress(
        len(todo),
        f"robustness [{pool.workers()} workers{resumed}]",
        stream=stream,
        lines_every=30.0,
    )
    prog.update(0)
    try:
        with open(path, "a", newline="") as fh:
            w = csv.writer(fh)
            for _job, row in pool.run(run_row, todo):
                row = [str(v) for v in row]
                if _key(row) in have:  # a task that ran twice: its row is written once
                    continue
                have.add(_key(row))
                rows.append(row)
                w.writerow(row)
                fh.flush()
                prog.label = f"robustness [{pool.workers()} workers{resumed}]"
                prog.update(len(rows) - len(done))
    finally:
        prog.close()
        pool.close()
    rows.sort(key=lambda row: order[_key(row)])
    _write(path, head, rows)
    if figures:
        from soundseek.app import stats

        stats.figures(rows, head, out)
    return rows


def report(out_dir, preset: str = "dropout") -> list:
    """The rows of the sweep already in ``out_dir`` (finished or stopped), its figures redrawn."""
    from soundseek.app import stats

    if preset not in PRESETS:
        raise SweepError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    path = Path(out_dir) / "robustness.csv"
    if not path.exists():
        raise SweepError(f"no sweep in {out_dir}: {path} does not exist")
    head = header(preset)
    rows = read_done(path, head)
    order = {c[0]: i for i, c in enumerate(configs())}
    rows.sort(key=lambda r: (order.get(r[1], len(order)), int(r[6])))
    stats.figures(rows, head, Path(out_dir))
    return rows

"""What communication is worth to the multi-source search: a paired sweep of loss, partitions
and the baselines that frame them, in settings where sharing can matter.

The dropout group (16 configurations, the setting of the first study): ``clean`` (4 explorers
starting at the corners, sharing explored areas), peer-link (``map/**``) loss at 10/30/50/80 %,
independent and bursty (Gilbert–Elliott, mean burst 4 messages), partitions of the team into two
halves for 30/60/120 s, and the baselines ``no comm`` (every map message lost) and ``team
1``/``team 2``/``team 8`` (clean; ``clean`` is team 4).

The sharing group (14 configurations, where sharing has more to act on): teams of 4 and 8 ×
{clean, loss 0.8, no comm} with a common start point (every explorer within 1 m of the origin,
so they search the same ground from t = 0) and with clustered sources (one cluster per run,
centre uniform in ±15 m, sources N(centre, 5 m) clipped to the 50 m square), plus team 8 at the
corners under loss 0.8 and no comm. Names: ``common 4: clean``, ``clustered 8: no comm``,
``team 8: loss 0.8``, ….

The avoid group (6 configurations, an extension beyond the paper): the clean teams of 4 and 8
at the corners, with a common start and with clustered sources, each with
``multi.avoid_explored`` (a moving explorer that enters an area another explorer created turns
out of it; docs/robustness.md, "The map while moving"). Names: ``avoid 4: clean``, ``avoid
common 8: clean``, …; each is compared with the paper's rule in its team and setting, clean and
with no communication.

A partition starts at the preset's time plus a phase drawn per seed (uniform over the control
periods of one whole-replica broadcast period), so its end is not aligned with the broadcasts
that repair it; the phase is in the CSV (``fault_phase_s``).

Presets: ``dropout`` (default: 5 sources, 700 s, 100 ms control period; a clean team of 4
locates about 70 % of the sources), ``paper`` (the paper's 1000 s with 3–8 sources, run r having
3 + r mod 6, 10 ms control period), ``paper100`` (the same at 100 ms, as the dropout preset:
about a quarter of the cost; see docs/robustness.md) and ``long`` (5 sources, 2000 s: robots
revisit found sources).

Every configuration runs the same seeds (run r has seed S + r), on the in-memory engine (the
node code, with its seeded receiver-side fault model), so differences are paired. Each run is
one task of a :mod:`~soundseek.runtime.engines.pool` (local processes or a Dask cluster); rows go to
``robustness.csv`` as the runs finish, and a sweep started again on the same directory runs only
what is missing. The statistics and figures are in :mod:`soundseek.app.stats`.
"""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import numpy as np

from soundseek.app.progress import Progress
from soundseek.core.faults import parse_faults
from soundseek.core.params import Scenario

LOSSES = (0.1, 0.3, 0.5, 0.8)
PARTITIONS = (30.0, 60.0, 120.0)
PARTITION_START = 300.0
BURST = 4.0
TEAMS = (1, 2, 8)
COMMON_HALF_SIDE = 1.0  #: a common start: explorers on the perimeter of a 2 m square [m]
CLUSTER_CENTRE = 15.0  #: cluster centres uniform in ±this [m]
CLUSTER_SD = 5.0  #: sources N(centre, this²) around it [m], clipped to the target square
PHASE_STREAM = 30_000  #: spawn key of the sweep's own stream (fault phase, clustered sources)
MEANINGFUL_S = 300.0  #: shorter runs locate almost nothing (a clean team of 4: 10 % by 300 s)

#: name -> (sources (an int, or None for the paper's 3 + run mod 6), duration [s], control
#: period [ms], the largest number of sources a run has, when partitions start [s])
PRESETS = {
    "dropout": (5, 700.0, 100, 5, 450.0),
    "paper": (None, 1000.0, 10, 8, PARTITION_START),
    "paper100": (None, 1000.0, 100, 8, PARTITION_START),
    "long": (5, 2000.0, 100, 5, 450.0),
}
SETTINGS = ("corners", "common", "clustered")
AVOID = "+avoid"  #: a setting's suffix: the explorers use ``multi.avoid_explored``
GROUPS = ("dropout", "sharing", "avoid")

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
    "setting",
    "period_s",
    "broadcast_s",
    "fault_phase_s",
    "moving_s",
    "redundant_moving_s",
]
#: columns the first sweep's CSV did not have (``--report`` fills period and broadcast in)
NEW_COLUMNS = BASE_HEADER[BASE_HEADER.index("setting") :]


class SweepError(Exception):
    """Bad input to the sweep (unknown configuration or preset, a CSV of another sweep)."""


def header(preset: str) -> list:
    """The CSV's columns: the run's numbers, then t_located_1 … t_located_K (empty: censored)."""
    return BASE_HEADER + [f"t_located_{j}" for j in range(1, PRESETS[preset][3] + 1)]


def header_of(rows) -> list:
    """The header of rows as :func:`robustness` and :func:`report` return them."""
    k = max((len(r) for r in rows), default=len(BASE_HEADER)) - len(BASE_HEADER)
    return BASE_HEADER + [f"t_located_{j}" for j in range(1, k + 1)]


def _comm(name: str) -> tuple:
    """(loss, burst) of a communication condition's name."""
    if name == "clean":
        return 0.0, 1.0
    if name == "no comm":
        return 1.0, 1.0
    kind, rate = name.split()
    return float(rate), BURST if kind == "bursty" else 1.0


def configs() -> list:
    """(name, agents, loss, burst, partition [s], setting, group) of every configuration, in
    table order."""
    out = [("clean", 4, 0.0, 1.0, 0.0, "corners", "dropout")]
    for loss in LOSSES:
        out.append((f"loss {loss:g}", 4, loss, 1.0, 0.0, "corners", "dropout"))
        out.append((f"bursty {loss:g}", 4, loss, BURST, 0.0, "corners", "dropout"))
    for d in PARTITIONS:
        out.append((f"partition {d:g} s", 4, 0.0, 1.0, d, "corners", "dropout"))
    out.append(("no comm", 4, 1.0, 1.0, 0.0, "corners", "dropout"))
    for n in TEAMS:
        out.append((f"team {n}", n, 0.0, 1.0, 0.0, "corners", "dropout"))
    for comm in ("loss 0.8", "no comm"):
        out.append((f"team 8: {comm}", 8, *_comm(comm), 0.0, "corners", "sharing"))
    for setting in ("common", "clustered"):
        for n in (4, 8):
            for comm in ("clean", "loss 0.8", "no comm"):
                out.append((f"{setting} {n}: {comm}", n, *_comm(comm), 0.0, setting, "sharing"))
    for setting in SETTINGS:
        for n in (4, 8):
            out.append((_avoid_name(setting, n), n, 0.0, 1.0, 0.0, setting + AVOID, "avoid"))
    return out


def _avoid_name(setting: str, n: int) -> str:
    """The avoid group's configuration of ``setting`` and team size ``n``: ``avoid 4: clean``
    (the corners), ``avoid common 8: clean``, …"""
    return f"avoid {n}: clean" if setting == "corners" else f"avoid {setting} {n}: clean"


def _paper_twin(name: str, comm: str) -> str:
    """The paper's-rule configuration of an ``avoid …`` one's team and setting, under ``comm``
    (clean or no comm)."""
    prefix = name.split(":")[0][len("avoid ") :]  # "4", "8", "common 4", ...
    if " " in prefix:
        return f"{prefix}: {comm}"
    if prefix == "4":
        return comm
    return f"team {prefix}" if comm == "clean" else f"team {prefix}: {comm}"


def base_of(name: str) -> str:
    """The configuration a configuration is compared with (same team and setting, clean; for
    ``avoid …``, the same team and setting under the paper's rule)."""
    if name.startswith("avoid "):
        return _paper_twin(name, "clean")
    if ":" in name:
        prefix = name.split(":")[0]
        return "team 8" if prefix == "team 8" else f"{prefix}: clean"
    return "clean"


def comparisons(names: list) -> list:
    """(configuration, base) of every paired comparison the report makes among ``names``:
    each against its clean base; bursty against independent loss at the same rate; each
    setting's clean team against the corners' team of that size; team 8 against team 4; the
    map while moving (``avoid …``) against the paper's rule with and without communication
    (with no map message, the two rules are the same: an explorer's replica then holds only
    its own areas, which it never turns out of)."""
    out = []
    for n in names:
        b = base_of(n)
        if n != b:
            out.append((n, b))
        if n.startswith("avoid "):
            out.append((n, _paper_twin(n, "no comm")))
            continue
        if n.startswith("bursty "):
            out.append((n, "loss " + n.split()[1]))
        if n.endswith(": clean"):
            agents = int(n.split(":")[0].split()[1])
            out.append((n, "clean" if agents == 4 else f"team {agents}"))
    return [(a, b) for a, b in out if a in names and b in names]


def panels(names: list) -> list:
    """The figures' panels: (title, configurations, base)."""
    c = [n for n in names]
    out = [
        ("independent loss", ["clean"] + [n for n in c if n.startswith("loss ")], "clean"),
        ("bursty loss (mean burst 4)", ["clean"] + [n for n in c if n.startswith("bursty ")],
         "clean"),
        ("partitions and no communication",
         ["clean"] + [n for n in c if n.startswith("partition") or n == "no comm"], "clean"),
        ("team size (clean, corners)", ["team 1", "team 2", "clean", "team 8"], "clean"),
        ("team 8 (corners)", ["team 8", "team 8: loss 0.8", "team 8: no comm"], "team 8"),
    ]  # fmt: skip
    for setting, what in (("common", "common start"), ("clustered", "clustered sources")):
        for n in (4, 8):
            names_ = [f"{setting} {n}: {x}" for x in ("clean", "loss 0.8", "no comm")]
            out.append((f"{what}, team {n}", names_, names_[0]))
    for setting, what in (
        ("corners", "corners"),
        ("common", "common start"),
        ("clustered", "clustered sources"),
    ):
        for n in (4, 8):
            avoid = _avoid_name(setting, n)
            if avoid not in names:  # (without it the panel would repeat the paper's rule's)
                continue
            names_ = [_paper_twin(avoid, "clean"), avoid, _paper_twin(avoid, "no comm")]
            out.append((f"the map while moving, {what}, team {n}", names_, names_[0]))
    out = [(t, [n for n in ns if n in names], b) for t, ns, b in out if b in names]
    return [p for p in out if len(p[1]) > 1]  # a base alone compares nothing


def select(names: str | None) -> list:
    """The configurations named in a comma-separated list (configuration or group names: all
    when None), with the base each is compared with (:func:`base_of`), in table order."""
    every = configs()
    if not names:
        return every
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    known = {c[0] for c in every}
    for n in wanted:
        if n not in known and n not in GROUPS:
            raise SweepError(
                f"unknown configuration {n!r}; known: "
                + ", ".join(list(GROUPS) + [c[0] for c in every])
            )
    if not wanted:
        raise SweepError("no configuration given")
    chosen = {c[0] for c in every if c[0] in wanted or c[6] in wanted}
    chosen |= {base_of(n) for n in chosen}
    chosen |= {_paper_twin(n, "no comm") for n in chosen if n.startswith("avoid ")}
    return [c for c in every if c[0] in chosen]


def partition_start(duration: float, start: float = PARTITION_START) -> float:
    """When partitions begin (before the phase): at ``start`` (the preset's) if the longest
    partition ends before the run does, else a quarter into the run (runs cut short)."""
    return start if start + max(PARTITIONS) + 1.0 < duration else duration / 4


def broadcast_period(agents: int, period_ms: int) -> float:
    """The whole-replica broadcast period of an explorer in a team of ``agents`` [s]."""
    from agent.node import anti_entropy_schedule

    every, _offset = anti_entropy_schedule(agents, 0, period_ms / 1000.0)
    return every * period_ms / 1000.0


def _stream(seed: int, key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(PHASE_STREAM, key)))


def fault_phase(seed: int, agents: int, period_ms: int) -> float:
    """The run's partition phase [s]: a whole number of control periods, uniform over one
    broadcast period (drawn from the sweep's own stream, so the run's other streams are
    untouched)."""
    steps = max(1, round(broadcast_period(agents, period_ms) * 1000 / period_ms))
    return int(_stream(seed, 1).integers(steps)) * period_ms / 1000.0


def clustered_sources(seed: int, n: int, half: float = 25.0) -> tuple:
    """n source positions around one centre (see the module's docstring)."""
    g = _stream(seed, 2)
    centre = g.uniform(-CLUSTER_CENTRE, CLUSTER_CENTRE, size=2)
    pts = np.clip(centre + g.normal(0.0, CLUSTER_SD, size=(n, 2)), -half, half)
    return tuple((float(x), float(y)) for x, y in pts)


def _doc(
    loss: float,
    burst: float,
    part: float,
    agents: int = 4,
    duration=1000.0,
    start=PARTITION_START,
    phase: float = 0.0,
) -> dict:
    doc: dict = {}
    if loss > 0:
        rule = {"keys": ["map/**"], "loss": loss}
        if burst > 1:
            rule["burst"] = burst
        doc["link"] = [rule]
    if part > 0:
        half = agents // 2
        t0 = partition_start(duration, start) + phase
        doc["partition"] = [
            {"groups": [list(range(half)), list(range(half, agents))], "start": t0,
             "end": t0 + part}
        ]  # fmt: skip
    return doc


def scenario(
    preset: str, run: int, seed: int, agents: int = 4, duration=None, setting: str = "corners"
) -> Scenario:
    """The scenario of run ``run`` (seed ``seed``) of a preset, in a setting (one of
    :data:`SETTINGS`, with :data:`AVOID` after it for ``multi.avoid_explored``)."""
    setting, avoid, _ = setting.partition(AVOID)
    sources, dur, period, _k, _start = PRESETS[preset]
    n = sources if sources is not None else 3 + run % 6
    changes = dict(
        multi__n_targets=n,
        multi__n_agents=agents,
        multi__duration=float(duration or dur),
        physics__control_period_ms=period,
    )
    if setting == "common":
        changes["multi__start_half_side"] = COMMON_HALF_SIDE
    elif setting == "clustered":
        changes["multi__targets"] = clustered_sources(seed, n)
    if avoid:
        changes["multi__avoid_explored"] = True
    return Scenario(seed=seed).replace(**changes)


def _f(x, digits: int = 6) -> str:
    return "" if x is None else f"{x:.{digits}f}"


class _Trace:
    """A ground-station recorder that keeps what the waste metrics need: every status sample and
    every explorer's own map change, folded into a :class:`~soundseek.model.search.StatusTrace`
    (the ground station's search metrics see the same)."""

    def __init__(self, multi) -> None:
        from soundseek.model.search import StatusTrace

        self.trace = StatusTrace(multi.kr, multi.r0)
        self.changes: set = set()

    def record(self, key, payload, msg) -> None:
        kind = msg.kind
        if kind == "status":
            self.trace.status(msg.t, msg.sender, msg.mode, msg.p[0], msg.p[1])
        elif kind == "map" and not msg.full and (msg.sender, msg.map_seq) not in self.changes:
            self.changes.add((msg.sender, msg.map_seq))
            self.trace.change(msg.t, msg.areas, msg.growths)

    def fault_event(self, *a) -> None:
        pass

    def rejected(self, *a) -> None:
        pass

    def log_line(self, *a) -> None:
        pass

    def finish(self, summary) -> None:
        pass


def moving_times(trace: _Trace, end: float) -> tuple:
    """(moving_s, redundant_moving_s): the team's time in movement mode, and the part of it an
    agent spent inside an explored area another agent had created before that time; the same
    definition as redundant listening (:class:`soundseek.model.search.StatusTrace`, for the
    other mode)."""
    from soundseek.model.modes import MOVEMENT

    trace.trace.finish(end)
    return trace.trace.time_in(MOVEMENT)


def run_row(job) -> list:
    """One whole run of the sweep (a pool task): its CSV row."""
    from soundseek.runtime.engines.memory import run_memory

    preset, name, run, seed, duration = job
    _n, agents, loss, burst, part, setting, _g = next(c for c in configs() if c[0] == name)
    s = scenario(preset, run, seed, agents, duration, setting)
    period_ms = PRESETS[preset][2]
    phase = fault_phase(seed, agents, period_ms) if part > 0 else None
    doc = _doc(loss, burst, part, agents, s.end_time, PRESETS[preset][4], phase or 0.0)
    plan = parse_faults(doc, s.n_agents, s.end_time)
    trace = _Trace(s.multi)
    r = run_memory(s, run=f"rob{run}", faults=plan, recorder=trace)
    moving, red_moving = moving_times(trace, s.end_time)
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
        setting,
        _f(period_ms / 1000.0, 3),
        _f(broadcast_period(agents, period_ms), 3),
        _f(phase, 3),
        _f(moving, 3),
        _f(red_moving, 3),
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


def _check(preset: str, seeds: int = 1) -> None:
    if preset not in PRESETS:
        raise SweepError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    if seeds < 1:
        raise SweepError("--seeds must be at least 1")


def warn_duration(preset: str, duration: float | None) -> str | None:
    """A warning when runs are too short for the metrics to mean anything (None otherwise)."""
    d = duration or PRESETS[preset][1]
    if d >= MEANINGFUL_S:
        return None
    return (
        f"warning: runs of {d:g} s are too short for these metrics: a clean team of 4 locates "
        f"about 10 % of the sources by {MEANINGFUL_S:g} s, so most differences will be 0 "
        f"(the {preset} preset runs {PRESETS[preset][1]:g} s)"
    )


def write_tables(rows, head, out_dir) -> Path:
    """The whole report (means, repair times, paired comparisons) to robustness_tables.md
    beside the CSV; its path."""
    from soundseek.app import stats

    names = stats.configurations(rows, head)
    path = Path(out_dir) / "robustness_tables.md"
    path.write_text(stats.format_tables(rows, head, comparisons(names)))
    return path


def draw(rows, head, out_dir) -> list:
    """The figures of the rows (colours fixed per configuration: :func:`stats.colour`)."""
    from soundseek.app import stats

    names = stats.configurations(rows, head)
    return stats.figures(rows, head, out_dir, panels(names), stats.palette(names))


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
    from soundseek.runtime.engines.pool import open_pool
    from soundseek.runtime.processes.kernel_cache import drop_stale_kernels

    _check(preset, seeds)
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
    drop_stale_kernels()  # (numba does not see a callee's edit in a cached caller)
    err = stream if stream is not None else sys.stderr
    warning = warn_duration(preset, duration)
    if warning:
        print(warning, file=err)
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
    sim = 0.0
    dcol = head.index("duration_s")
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
                sim += float(row[dcol])
                prog.label = f"robustness [{pool.workers()} workers{resumed}]"
                prog.update(len(rows) - len(done), sim_time=sim)
    finally:
        prog.close()
        pool.close()
    rows.sort(key=lambda row: order[_key(row)])
    _write(path, head, rows)
    located = head.index("located")
    if rows and not any(float(r[located]) > 0 for r in rows):
        print(
            "warning: no run located a source: every comparison is between zeros "
            "(give a longer --duration)",
            file=err,
        )
    write_tables(rows, head, out)
    if figures:
        draw(rows, head, out)
    return rows


def read_report(path: Path) -> tuple:
    """(header, rows) of a sweep's CSV as it stands, for ``--report``: a CSV written before the
    columns of :data:`NEW_COLUMNS` existed gets them, the control and broadcast periods filled
    in from its preset and team size, the rest empty."""
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    if not rows:
        raise SweepError(f"{path} is empty")
    old = rows[0]
    need = [c for c in BASE_HEADER if c not in NEW_COLUMNS]
    if old[: len(need)] != need:
        raise SweepError(f"{path} is not a robustness sweep's CSV (its columns differ)")
    times = [c for c in old if c.startswith("t_located_")]
    head = BASE_HEADER + times
    out, seen = [], set()
    for row in rows[1:]:
        if len(row) != len(old):
            continue
        r = dict(zip(old, row))
        if r["preset"] not in PRESETS:
            raise SweepError(f"{path}: unknown preset {r['preset']!r}")
        period = PRESETS[r["preset"]][2]
        r.setdefault("setting", "corners")
        r.setdefault("period_s", _f(period / 1000.0, 3))
        r.setdefault("broadcast_s", _f(broadcast_period(int(r["agents"]), period), 3))
        key = (r["preset"], r["config"], r["run"], r["seed"])
        if key not in seen:
            seen.add(key)
            out.append([r.get(c, "") for c in head])
    return head, out


def report(out_dir, preset: str | None = None, figures: bool = True) -> list:
    """The rows of the sweep already in ``out_dir`` (finished or stopped); its tables file
    and figures written again."""
    path = Path(out_dir) / "robustness.csv"
    if preset is not None:
        _check(preset)
    if not path.exists():
        raise SweepError(f"no sweep in {out_dir}: {path} does not exist")
    head, rows = read_report(path)
    order = {c[0]: i for i, c in enumerate(configs())}
    rows.sort(key=lambda r: (order.get(r[1], len(order)), int(r[6])))
    write_tables(rows, head, out_dir)
    if figures:
        draw(rows, head, out_dir)
    return rows

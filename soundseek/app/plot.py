"""The paper's three figures drawn from a run's MCAP log.

Figure 1: agents' trajectories (the formation moving towards the target); figure 2: the
centroid's distance to the target over time (flat while listening); figure 3: real targets
(black) and detected targets (blue). Single-source runs give 1 and 2, multi-source runs 1 and 3;
a log with DoA channels (an audio run's explorers) adds figure 4, the DoA estimate against truth
per agent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from soundseek.core import wire

_DOA_PREFIX = "/plot/doa"  #: the DoA channels of an audio run (ground_station.doa)


def load_run(mcap_path) -> dict:
    """World snapshots, the end message, the final agent states and (an audio run) the
    explorers' DoA estimates beside the truth (``doa``: agent -> rows) from a run.mcap, with the
    run's scenario kind (``kind``, from the ``soundseek`` metadata record the ground station
    writes at the start of every log) and whether the log is ``complete`` (closed) or cut short;
    a cut log gives its valid prefix (``valid_bytes`` of ``file_bytes``)."""
    import json

    from mcap.records import Channel, Message, Metadata

    from ground_station.mcap_log import TolerantReadResult, iter_records_tolerant
    from ground_station.wire_json import to_struct

    json_topics = set()  # wire channels written as JSON (older logs: msgpack)

    def decode(data, kind, topic):
        return to_struct(kind, data) if topic in json_topics else wire.decode(data, kind)

    t, pos, modes, silent = [], [], [], []
    end, finals, sources, summary, meta = None, {}, None, None, {}
    doa: dict = {}  # agent -> its /plot/doa<i> rows (audio runs)
    channels = {}
    n_messages, last_ns = 0, 0
    res = TolerantReadResult()
    for rec in iter_records_tolerant(mcap_path, result=res):
        if isinstance(rec, Metadata) and rec.name == "soundseek":
            meta = dict(rec.metadata)
        elif isinstance(rec, Channel):
            channels[rec.id] = rec.topic
            if rec.message_encoding == "json":
                json_topics.add(rec.topic)
        if not isinstance(rec, Message):
            continue
        n_messages += 1
        last_ns = max(last_ns, rec.log_time)
        topic = channels.get(rec.channel_id)
        if topic == "/world/state":
            doc = decode(rec.data, "world_state", topic)
            t.append(doc.t)
            pos.append(doc.pos)
            modes.append([np.nan if x is None else x for x in doc.modes])
            silent.append(frozenset(doc.silent))
            sources = doc.sources
        elif topic == "/world/end":
            end = decode(rec.data, "world_end", topic)
        elif topic is not None and topic.endswith("/final"):
            doc = decode(rec.data, "final", topic)
            finals[doc.sender] = doc
        elif topic == "/summary":
            summary = json.loads(rec.data)
        elif topic is not None and topic.startswith(_DOA_PREFIX):
            doa.setdefault(int(topic[len(_DOA_PREFIX) :]), []).append(json.loads(rec.data))
    if not t:
        raise ValueError(f"{mcap_path}: no /world/state messages; is it a soundseek run log?")
    kind = meta.get("scenario") or (summary or {}).get("scenario")
    if kind not in ("single", "multi"):
        raise ValueError(
            f"{mcap_path}: no scenario kind in its 'soundseek' metadata or its summary; "
            "is it a soundseek run log?"
        )
    return {
        "t": np.array(t),
        "pos": np.array(pos),
        "modes": np.array(modes, dtype=float),
        "silent": silent,
        "sources": np.array(sources),
        "end": end,
        "finals": finals,
        "doa": doa,
        "summary": summary,
        "kind": kind,
        "metadata": meta,
        "complete": res.complete,
        "messages": n_messages,
        "last_time": last_ns / 1e9,
        "valid_bytes": res.valid_bytes,
        "file_bytes": res.file_bytes,
        "error": res.error,
    }


def caption(run: dict) -> tuple[str, str | None]:
    """The line that says which run a figure is of, and the warning a cut-short or incomplete
    run gets (None for a complete one)."""
    meta, summary = run["metadata"], run["summary"] or {}
    duration = summary.get("sim_time")
    if duration is None:
        duration = float(run["t"][-1])
    line = (
        f"run '{meta.get('run', '?')}' · {run['kind']}-source scenario · seed "
        f"{meta.get('seed', summary.get('seed', '?'))} · {duration:.1f} s of sim time · "
        f"{meta.get('agents', run['pos'].shape[1])} agents · soundseek "
        f"{meta.get('version', summary.get('version', '?'))}"
    )
    if not run["complete"]:
        return line, (
            f"TRUNCATED LOG: drawn from its first {run['valid_bytes']} of {run['file_bytes']} "
            f"bytes, up to t = {run['last_time']:.1f} s; the run went on past what is drawn"
        )
    if summary.get("interrupted"):
        return line, f"INTERRUPTED RUN: stopped at t = {duration:.1f} s, before its end"
    if summary.get("incomplete"):
        missing = sorted(set(range(run["pos"].shape[1])) - set(summary.get("agents_reporting", [])))
        who = f" (no final state from agent {', '.join(map(str, missing))})" if missing else ""
        return line, f"INCOMPLETE RUN{who}"
    return line, None


def _stamp(fig, run: dict) -> None:
    line, warning = caption(run)
    fig.text(0.01, 0.005, line, fontsize=7, color="0.3", ha="left", va="bottom")
    if warning:
        fig.text(0.01, 0.03, warning, fontsize=8, color="tab:red", weight="bold", va="bottom")


def _silences(silent: list, n: int) -> list:
    """(agent, snapshot index where it went silent, still silent at the end) per silence."""
    out = []
    for a in range(n):
        was = False
        for k, s in enumerate(silent):
            now = a in s
            if now and not was:
                out.append([a, k, False])
            was = now
        if was:
            out[-1][2] = True
    return [tuple(x) for x in out]


def _parameters(run: dict) -> dict:
    import json

    try:
        return json.loads(run["metadata"].get("parameters", "{}"))
    except ValueError:
        return {}


def plot_run(mcap_path, out_dir, run: dict | None = None) -> list:
    """Write the figures as PNG files into out_dir (``run``: :func:`load_run` of the log, if
    already loaded); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if run is None:
        run = load_run(mcap_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in make_figures(run):
        p = out / name
        fig.savefig(p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)
    return paths


def make_figures(run: dict) -> list:
    """The figures of a :func:`load_run` result as [(file name, matplotlib Figure), ...].

    Agents are numbered 0 … N−1, as everywhere else; each figure carries the run's name,
    scenario, seed, duration and soundseek version (and says so when the log is truncated or the
    run incomplete); every drawn element is in a legend; an agent that went silent (the world
    braked it) is marked where it was then."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    figures = []
    single = run["kind"] == "single"
    params = _parameters(run)
    pos, t, src = run["pos"], run["t"], run["sources"]
    n = pos.shape[1]
    leaders = set((params.get("single") or {}).get("leaders", [0, 2])) if single else set()
    summary = run["summary"] or {}

    fig, ax = plt.subplots(figsize=(7, 7))
    for a in range(n):
        role = (" (leader)" if a in leaders else " (follower)") if single else ""
        (line,) = ax.plot(pos[:, a, 0], pos[:, a, 1], lw=1, label=f"agent {a}{role}")
        c = line.get_color()
        ax.plot(pos[0, a, 0], pos[0, a, 1], "o", ms=5, mfc="none", color=c)
        ax.plot(pos[-1, a, 0], pos[-1, a, 1], "o", ms=5, color=c)
    handles, _ = ax.get_legend_handles_labels()
    last = f"end (t = {t[-1]:.0f} s)" if run["complete"] else "last position in the log"
    handles += [
        Line2D([], [], ls="", marker="o", mfc="none", color="0.3", label="start"),
        Line2D([], [], ls="", marker="o", color="0.3", label=last),
    ]
    if single:
        instants = np.linspace(0, len(t) - 1, 6).astype(int)
        for k in instants:
            sq = pos[k][[0, 1, 2, 3, 0]]
            ax.plot(sq[:, 0], sq[:, 1], "k-", lw=0.6)
            ax.plot([pos[k, 0, 0], pos[k, 2, 0]], [pos[k, 0, 1], pos[k, 2, 1]], "k-", lw=0.4)
            ax.plot([pos[k, 1, 0], pos[k, 3, 0]], [pos[k, 1, 1], pos[k, 3, 1]], "k-", lw=0.4)
        when = ", ".join(f"{t[k]:.0f}" for k in instants)
        handles.append(Line2D([], [], color="k", lw=0.6, label=f"formation at t = {when} s"))
    stops = _silences(run["silent"], n)
    for a, k, to_end in stops:
        ax.plot(pos[k, a, 0], pos[k, a, 1], "x", ms=10, mew=2, color="tab:red")
        what = "lost: braked from" if to_end else "silent (braked) at"
        right = pos[k, a, 0] > np.median(pos[:, :, 0])  # write towards the middle
        ax.annotate(
            f"agent {a} {what} t = {t[k]:.1f} s",
            (pos[k, a, 0], pos[k, a, 1]),
            xytext=(-8 if right else 8, 6),
            textcoords="offset points",
            ha="right" if right else "left",
            fontsize=7,
            color="tab:red",
        )
    if stops:
        handles.append(
            Line2D([], [], ls="", marker="x", mew=2, color="tab:red", label="agent went silent")
        )
    (srcs,) = ax.plot(src[:, 0], src[:, 1], "k*", ms=12, label="source" if single else "sources")
    handles.append(srcs)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.2)
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Formation behaviour: the agents' paths" if single else "Explorers' paths")
    _stamp(fig, run)
    figures.append(("fig1_trajectories.png", fig))

    if single:
        c = pos.mean(axis=1)
        d = np.hypot(c[:, 0] - src[0, 0], c[:, 1] - src[0, 1])
        ball = float((params.get("single") or {}).get("ball", 0.05))
        lead = min(leaders) if leaders else 0
        listening = run["modes"][:, lead] == 0.0
        t_s = summary.get("t_s")
        fig, (ax, axl) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        for a_ in (ax, axl):
            a_.fill_between(
                t,
                0,
                1,
                where=listening,
                step="post",
                transform=a_.get_xaxis_transform(),
                color="tab:blue",
                alpha=0.12,
                lw=0,
                label="formation listening",
            )
            if t_s is not None:
                a_.axvline(t_s, color="tab:green", lw=1, label=f"t_s = {t_s:.1f} s")
        ax.plot(t, d, lw=1, color="k", label="centroid distance")
        ax.set_ylabel("distance [m]")
        ax.set_title("Centroid distance to the source (flat while listening)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        axl.semilogy(t, np.maximum(d, 1e-4), lw=1, color="k", label="centroid distance")
        axl.axhline(ball, color="tab:red", lw=0.8, ls="--", label=f"convergence ball, {ball:g} m")
        if t_s is None:
            axl.text(0.01, 0.05, "not converged: no t_s", transform=axl.transAxes, fontsize=8)
        axl.set_xlabel("t [s]")
        axl.set_ylabel("distance [m] (log)")
        axl.grid(alpha=0.3, which="both")
        axl.legend(fontsize=7, loc="upper right")
        fig.subplots_adjust(bottom=0.14)
        _stamp(fig, run)
        figures.append(("fig2_centroid_distance.png", fig))
    else:
        from soundseek.model.exploration import Replica

        rep = Replica(4096)
        for fin in run["finals"].values():
            rep.merge_rows(fin.areas or [], fin.growths or [])
        dets = np.array(rep.detections()).reshape(-1, 2)
        fig, ax = plt.subplots(figsize=(7, 7))
        ax.plot(src[:, 0], src[:, 1], "ko", ms=8, label="real targets (sources)")
        if dets.size:
            ax.plot(dets[:, 0], dets[:, 1], "b.", ms=8, label="detected targets (detections)")
        for a, k, to_end in stops:
            ax.plot(pos[k, a, 0], pos[k, a, 1], "x", ms=10, mew=2, color="tab:red")
        if stops:
            ax.plot([], [], "x", mew=2, color="tab:red", label="where an agent went silent")
        ax.set_xlim(-32, 32)
        ax.set_ylim(-32, 32)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.2)
        ax.legend(fontsize=8)
        located = summary.get("located")
        of = f": {located} of {len(src)} located" if located is not None else ""
        ax.set_title(f"Real (black) and detected (blue) targets{of}")
        _stamp(fig, run)
        figures.append(("fig3_targets.png", fig))
    if run.get("doa"):
        figures.append(("fig4_doa.png", doa_figure(run)))
    return figures


def doa_figure(run: dict):
    """DoA estimate against truth, per agent (an audio run's ``/plot/doa<i>``): left, the
    front end's estimate and the bearing to the nearest source over time; right, the error;
    the estimates the estimator took (listening) in colour, a moving explorer's in grey."""
    import matplotlib.pyplot as plt

    agents = sorted(run["doa"])
    fig, axes = plt.subplots(
        len(agents), 2, figsize=(11, 0.6 + 2.2 * len(agents)), sharex=True, squeeze=False
    )
    for (ax, axe), a in zip(axes, agents):
        rows = run["doa"][a]
        t = np.array([r["t"] for r in rows])
        est = np.array([r["estimate"] for r in rows])
        err = np.array([r["error"] for r in rows])
        truth = np.array([r["truth"] for r in rows])
        took = np.array([r.get("listening", True) for r in rows], dtype=bool)
        ax.plot(t, truth, ".", ms=3, color="k", label="truth (nearest source)")
        ax.plot(t[~took], est[~took], ".", ms=2, color="0.65", label="estimate, moving")
        ax.plot(t[took], est[took], ".", ms=2, color="tab:orange", label="estimate, listening")
        ax.set_ylim(-180, 180)
        ax.set_yticks([-180, -90, 0, 90, 180])
        ax.set_ylabel(f"agent {a}\nbearing [deg]")
        ax.grid(alpha=0.3)
        axe.plot(t[~took], err[~took], ".", ms=2, color="0.65")
        axe.plot(t[took], err[took], ".", ms=2, color="tab:red")
        axe.axhline(0.0, color="k", lw=0.6)
        rms = float(np.sqrt(np.mean(err**2)))
        axe.set_title(
            f"agent {a}: {len(rows)} estimates ({int(took.sum())} listening), RMS error "
            f"{rms:.2f} deg, median |error| {float(np.median(np.abs(err))):.2f} deg",
            fontsize=8,
        )
        axe.set_ylabel("error [deg]")
        axe.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right", markerscale=3)
    axes[-1, 0].set_xlim(0.0, max(float(run["t"][-1]), 1e-9))
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle("DoA estimate against truth, per agent (audio front end, every frame)")
    fig.subplots_adjust(bottom=0.06 + 0.1 / len(agents), hspace=0.45)
    _stamp(fig, run)
    return fig

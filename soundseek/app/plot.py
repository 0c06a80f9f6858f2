"""The paper's three figures drawn from a run's MCAP log.

Figure 1: agents' trajectories (the formation moving towards the target); figure 2: the
centroid's distance to the target over time (flat while listening); figure 3: real targets
(black) and detected targets (blue). Single-source runs give 1 and 2, multi-source runs 1 and 3.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from soundseek.core import wire


def load_run(mcap_path) -> dict:
    """World snapshots, the end message and the final agent states from a run.mcap, with the
    run's scenario kind (``kind``, from the ``soundseek`` metadata record the ground station
    writes at the start of every log) and whether the log is ``complete`` (closed) or cut short;
    a cut log gives its valid prefix (``valid_bytes`` of ``file_bytes``)."""
    import json

    from mcap.records import Channel, Message, Metadata

    from ground_station.mcap_log import TolerantReadResult, iter_records_tolerant

    t, pos, modes = [], [], []
    end, finals, sources, summary, meta = None, {}, None, None, {}
    channels = {}
    res = TolerantReadResult()
    for rec in iter_records_tolerant(mcap_path, result=res):
        if isinstance(rec, Metadata) and rec.name == "soundseek":
            meta = dict(rec.metadata)
        elif isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        if not isinstance(rec, Message):
            continue
        topic = channels.get(rec.channel_id)
        if topic == "/world/state":
            doc = wire.decode(rec.data, "world_state")
            t.append(doc.t)
            pos.append(doc.pos)
            modes.append([np.nan if x is None else x for x in doc.modes])
            sources = doc.sources
        elif topic == "/world/end":
            end = wire.decode(rec.data, "world_end")
        elif topic is not None and topic.endswith("/final"):
            doc = wire.decode(rec.data, "final")
            finals[doc.sender] = doc
        elif topic == "/summary":
            summary = json.loads(rec.data)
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
        "sources": np.array(sources),
        "end": end,
        "finals": finals,
        "summary": summary,
        "kind": kind,
        "metadata": meta,
        "complete": res.complete,
        "valid_bytes": res.valid_bytes,
        "file_bytes": res.file_bytes,
        "error": res.error,
    }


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
    single = run["kind"] == "single"
    paths = []
    pos, t, src = run["pos"], run["t"], run["sources"]

    fig, ax = plt.subplots(figsize=(6, 6))
    for a in range(pos.shape[1]):
        ax.plot(pos[:, a, 0], pos[:, a, 1], lw=1, label=f"agent {a + 1}")
        ax.plot(pos[0, a, 0], pos[0, a, 1], "o", ms=4, color=ax.lines[-1].get_color())
    if single:
        for k in np.linspace(0, len(t) - 1, 6).astype(int):
            sq = pos[k][[0, 1, 2, 3, 0]]
            ax.plot(sq[:, 0], sq[:, 1], "k-", lw=0.6)
            ax.plot([pos[k, 0, 0], pos[k, 2, 0]], [pos[k, 0, 1], pos[k, 2, 1]], "k-", lw=0.4)
            ax.plot([pos[k, 1, 0], pos[k, 3, 0]], [pos[k, 1, 1], pos[k, 3, 1]], "k-", lw=0.4)
    ax.plot(src[:, 0], src[:, 1], "k*", ms=12, label="source")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("Formation behaviour" if single else "Explorers' trajectories")
    p = out / "fig1_trajectories.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)

    if single:
        c = pos.mean(axis=1)
        d = np.hypot(c[:, 0] - src[0, 0], c[:, 1] - src[0, 1])
        fig, (ax, axl) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        ax.plot(t, d, lw=1)
        ax.set_ylabel("distance [m]")
        ax.set_title("Centroid distance to the target (flat while listening)")
        ax.grid(alpha=0.3)
        axl.semilogy(t, np.maximum(d, 1e-4), lw=1)
        axl.axhline(0.05, color="k", lw=0.6, ls="--")
        axl.set_xlabel("t [s]")
        axl.set_ylabel("distance [m] (log)")
        axl.grid(alpha=0.3, which="both")
        p = out / "fig2_centroid_distance.png"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)
    else:
        from soundseek.model.exploration import Replica

        rep = Replica(4096)
        for fin in run["finals"].values():
            rep.merge_rows(fin.areas or [], fin.growths or [])
        dets = np.array(rep.detections()).reshape(-1, 2)
        fig, ax = plt.subplots(figsize=(6, 6))
        ax.plot(src[:, 0], src[:, 1], "ko", ms=8, label="real targets")
        if dets.size:
            ax.plot(dets[:, 0], dets[:, 1], "b.", ms=8, label="detected targets")
        ax.set_xlim(-32, 32)
        ax.set_ylim(-32, 32)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8)
        ax.set_title("Real (black) and detected (blue) targets")
        p = out / "fig3_targets.png"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)
    return paths

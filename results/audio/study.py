"""A preliminary audio-versus-ideal study (issue 27): a few cells of the paper's two scenarios,
each run once in memory at a 64 ms control period with ideal sensing and with audio sensing.

    python results/audio/study.py --out results/audio [--single-limit 600] [--multi-duration 120]

Writes study.json (one row per run) and study.png. The ideal-1ms cells are the paper's own 1 ms
loop; ideal cells run on the batch engine, audio cells on the node engine (in memory). Every cell is one seed: a preliminary look,
not the paper's tables (those need many seeds per cell).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from soundseek.core.params import Scenario, paper_single
from soundseek.runtime.engines import batch, memory

#: (scenario, sensing, SNR dB at 1 m or None, estimation.k_theta): k_θ = 100 is the paper's
#: synthetic noise; audio runs use the calibrated k_θ of results/audio/calibration (40 dB)
CELLS = [
    ("single", "ideal", None, 100.0),
    ("single", "audio", 40.0, 100.0),
    ("single", "audio", 60.0, 100.0),
    ("multi", "ideal", None, 100.0),
    ("multi", "audio", 40.0, 17000.0),
    ("multi", "audio", 60.0, 17000.0),
    ("single", "ideal-1ms", None, 100.0),  # the paper's own discretisation (batch engine)
    ("multi", "ideal-1ms", None, 100.0),
]


def scenario(kind: str, mode: str, snr, k_theta: float, args) -> Scenario:
    if kind == "single":
        s = paper_single(seed=args.seed, time_limit=args.single_limit)
    else:
        s = Scenario(seed=args.seed).replace(multi__duration=args.multi_duration)
    period = 1 if mode == "ideal-1ms" else 64
    s = s.replace(physics__control_period_ms=period, estimation__k_theta=k_theta)
    if mode == "audio":
        s = s.replace(sensing__mode="audio", sensing__snr_db=snr)
    return s


def run(cell, args) -> dict:
    kind, mode, snr, k_theta = cell
    s = scenario(kind, mode, snr, k_theta, args)
    w0, c0 = time.perf_counter(), time.process_time()
    if mode != "audio":  # the batch engine (it agrees with the nodes: tests/test_pinned.py)
        out = batch.run_single(s) if kind == "single" else batch.run_multi(s)
    else:
        out = memory.run_memory(s)
    row = {k: out.get(k) for k in ("t_s", "converged", "final_distance", "switches", "located")}
    row.update(
        kind=kind,
        sensing=mode,
        snr_db=snr,
        k_theta=k_theta,
        seed=args.seed,
        sim_s=out.get("sim_time"),
        detections=len(out.get("detections") or []),
        digest=out["digest"],
        wall_s=round(time.perf_counter() - w0, 1),
        cpu_s=round(time.process_time() - c0, 1),
    )
    print(json.dumps(row), flush=True)
    return row


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    label = [f"{r['sensing']}" + (f" {r['snr_db']:g} dB" if r["snr_db"] else "") for r in rows]
    single = [(lbl, r) for lbl, r in zip(label, rows) if r["kind"] == "single"]
    multi = [(lbl, r) for lbl, r in zip(label, rows) if r["kind"] == "multi"]
    a1.bar([lbl for lbl, _ in single], [r["t_s"] or 0 for _, r in single], color="tab:blue")
    a1.set(ylabel="t_s [s] (0: not converged)", title="single source, seed 0")
    a2.bar([lbl for lbl, _ in multi], [r["located"] for _, r in multi], color="tab:green")
    a2.set(ylabel="sources located of 5", title="multi source, seed 0")
    for ax in (a1, a2):
        ax.tick_params(axis="x", labelsize=8)
    fig.suptitle(
        "PRELIMINARY: one seed per cell; 64 ms control period (ideal-1ms: 1 ms)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/audio")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--single-limit", type=float, default=600.0)
    ap.add_argument("--multi-duration", type=float, default=120.0)
    ap.add_argument("--cells", help="indices into CELLS, e.g. 0,1 (default all)")
    ap.add_argument("--name", default="study", help="output stem (default study)")
    args = ap.parse_args()
    cells = CELLS if not args.cells else [CELLS[int(i)] for i in args.cells.split(",")]
    rows = [run(c, args) for c in cells]
    out = Path(args.out)
    doc = {
        "preliminary": True,
        "note": "one seed per cell, in memory, 64 ms control period",
        "single_limit_s": args.single_limit,
        "multi_duration_s": args.multi_duration,
        "rows": rows,
    }
    (out / f"{args.name}.json").write_text(json.dumps(doc, indent=1) + "\n")
    plot(rows, out / f"{args.name}.png")


if __name__ == "__main__":
    main()

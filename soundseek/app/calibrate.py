"""``soundseek calibrate``: the audio front end's DoA error against the true bearing, over
distances and SNRs, and the k_θ and outlier rate the estimator should use for that front end.

For each (distance, SNR) cell, ``frames`` frames are synthesised with one source at that distance
and a seeded uniform bearing (:mod:`soundseek.model.audio`), and the front end
(:mod:`soundseek.model.frontend`) estimates the bearing. An estimate more than ``outlier_deg``
off is an outlier; k_θ is 1/mean(ε²) of the others (ε in rad: the wrapped-normal sampler's
k_θ = 1/σ², SPEC.md eq. 4). The step measurement's error against the ideal model's step at the
same place is recorded too (its variance is the σ_d² this front end gives). The summary k_θ and
outlier rate pool the cells at the scenario's own SNR over the distances asked for.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ground_station.doa import wrap_deg
from soundseek.core.params import Scenario

CALIBRATION_STREAM = 27_003  #: spawn key of the calibration's bearings


def cell(s: Scenario, distance: float, frames: int, outlier_deg: float) -> dict:
    """One (distance, SNR) cell of the calibration of scenario ``s``'s front end."""
    # (the model's modules load the compiled kernels: imported here, not by every command
    # line that only builds its parser)
    from soundseek.core import initial
    from soundseek.model.acoustics import agent_mics, mic_offsets
    from soundseek.model.audio import Synthesizer
    from soundseek.model.frontend import FrontEnd
    from soundseek.model.measurement import agent_measurement

    offsets = mic_offsets(s.physics.mic_radius)
    front = FrontEnd(s, offsets)
    rng = initial.stream(
        s.seed, CALIBRATION_STREAM, int(distance * 1000), int(s.sensing.snr_db * 100)
    )
    errors, steps = [], []
    for k in range(frames):
        deg = float(rng.uniform(-180.0, 180.0))
        src = np.array(
            [[distance * math.cos(math.radians(deg)), distance * math.sin(math.radians(deg))]]
        )
        # frame k: its own source signal and sensor noise (a seed of its own), heard at t = 0
        sk = s.replace(seed=s.seed * 1_000_003 + k)
        frame = Synthesizer(sk, src, offsets).frame([0.0, 0.0], 0, 0)
        step, theta = front.explorer_measurement(frame)
        errors.append(wrap_deg(math.degrees(theta) - deg))
        ideal = np.empty(6)
        agent_mics(0.0, 0.0, offsets, src, s.physics.w0, ideal)
        steps.append(step - float(agent_measurement(ideal, offsets, s.multi.beta)[0]))
    e = np.array(errors)
    inl = np.abs(e) <= outlier_deg
    mse = float(np.mean(np.radians(e[inl]) ** 2)) if inl.any() else math.nan
    return {
        "distance_m": distance,
        "snr_db": s.sensing.snr_db,
        "frames": frames,
        "rms_deg": float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else math.nan,
        "bias_deg": float(np.mean(e[inl])) if inl.any() else math.nan,
        "outlier_rate": float(1.0 - inl.mean()),
        "k_theta": 1.0 / max(mse, 1e-12) if inl.any() else math.nan,
        "step_error_sd_m": float(np.std(steps)),
        "step_error_mean_m": float(np.mean(steps)),
        "mse_rad2": mse,
        "inliers": int(inl.sum()),
    }


def calibrate(s: Scenario, distances, snrs, frames: int, outlier_deg: float) -> dict:
    """Every cell, and the k_θ and outlier rate pooled over the distances at ``s``'s SNR."""
    cells = [
        cell(s.replace(sensing__snr_db=float(snr)), float(d), frames, outlier_deg)
        for snr in snrs
        for d in distances
    ]
    # pooled at the scenario's SNR when it was measured, over every measured SNR otherwise
    own = [c for c in cells if c["snr_db"] == s.sensing.snr_db] or cells
    pooled = sorted({c["snr_db"] for c in own})
    inliers = sum(c["inliers"] for c in own)
    total = sum(c["frames"] for c in own)
    mse = sum(c["mse_rad2"] * c["inliers"] for c in own if c["inliers"]) / max(inliers, 1)
    return {
        "front_end": {
            "doa": s.sensing.doa,
            "sample_rate": s.sensing.sample_rate,
            "frame_len": s.sensing.frame_len,
            "nfft": s.sensing.nfft,
            "band_hz": [s.sensing.fmin, s.sensing.fmax],
            "grid_deg": s.sensing.grid_deg,
            "snr_db": s.sensing.snr_db,
            "snr_ref_m": s.sensing.snr_ref_m,
            "signal": s.sensing.signal,
            "mic_radius": s.physics.mic_radius,
            "seed": s.seed,
        },
        "outlier_deg": outlier_deg,
        "pooled_snr_db": pooled,  #: the SNRs whose cells k_theta and outlier_rate pool
        "k_theta": 1.0 / max(mse, 1e-12),
        "outlier_rate": 1.0 - inliers / max(total, 1),
        "cells": cells,
    }


def snr_text(doc: dict) -> str:
    """The SNRs a calibration's k_θ pools, as said beside it ("40 dB", "20, 60 dB")."""
    snrs = doc.get("pooled_snr_db") or [doc["front_end"]["snr_db"]]
    return ", ".join(f"{v:g}" for v in snrs) + " dB"


def plot(doc: dict, path: Path) -> None:
    """The calibration curves against distance, per SNR: the RMS DoA error of the inliers, the
    outlier rate and the step measurement's error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    ref = doc["front_end"]["snr_ref_m"]
    dists = sorted({c["distance_m"] for c in doc["cells"]})
    for snr in sorted({c["snr_db"] for c in doc["cells"]}):
        cs = sorted((c for c in doc["cells"] if c["snr_db"] == snr), key=lambda c: c["distance_m"])
        d = [c["distance_m"] for c in cs]
        axes[0].plot(d, [c["rms_deg"] for c in cs], "o-", label=f"{snr:g} dB at {ref:g} m")
        axes[1].plot(d, [100 * c["outlier_rate"] for c in cs], "o-")
        axes[2].plot(d, [c["step_error_sd_m"] for c in cs], "o-")
    axes[0].set(ylabel="RMS DoA error of the inliers [deg]")
    axes[1].set(ylabel=f"outliers (> {doc['outlier_deg']:g}°) [%]")
    axes[2].set(ylabel="step measurement error, sd [m]", yscale="log")
    for ax in axes:
        ax.set(xlabel="distance to the source [m]", xscale="log")
        ax.set_xticks(dists, [f"{x:g}" for x in dists])
        ax.minorticks_off()
    axes[0].legend(fontsize=8)
    fe = doc["front_end"]
    fig.suptitle(
        f"{fe['doa']}, {fe['frame_len']} samples at {fe['sample_rate']} Hz, {fe['signal']} "
        f"noise: k_θ = {doc['k_theta']:.0f} at {snr_text(doc)}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _floats(text: str) -> list:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"soundseek calibrate: not a list of numbers: {text!r}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise SystemExit(f"soundseek calibrate: not a list of numbers: {text!r}")
    return vals


def command(s: Scenario, args) -> int:
    """Calibrate scenario ``s``'s front end as ``args`` ask; write and print the result."""
    distances, snrs = _floats(args.distances), _floats(args.snrs)
    if min(distances) <= 0:
        raise SystemExit("soundseek calibrate: distances must be positive")
    if args.frames < 2:
        raise SystemExit("soundseek calibrate: --frames must be at least 2")
    try:
        if args.doa:
            s = s.replace(sensing__doa=args.doa)
        s.replace(sensing__snr_db=min(snrs)), s.replace(sensing__snr_db=max(snrs))  # in range
        doc = calibrate(s, distances, snrs, args.frames, args.outlier_deg)
    except ValueError as exc:
        raise SystemExit(f"soundseek calibrate: {exc}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(doc, indent=1) + "\n")
    plot(doc, out / "calibration.png")
    print(f"k_theta = {doc['k_theta']:.1f}, outlier rate = {doc['outlier_rate']:.4f} "
          f"(> {args.outlier_deg:g}°) at {snr_text(doc)}")  # fmt: skip
    for c in doc["cells"]:
        print(
            f"  {c['distance_m']:6.1f} m {c['snr_db']:5.1f} dB: rms {c['rms_deg']:6.2f}°, "
            f"outliers {c['outlier_rate']:.3f}, k_θ {c['k_theta']:9.1f}, "
            f"step error sd {c['step_error_sd_m']:.3g} m"
        )
    print(out / "calibration.json")
    print(out / "calibration.png")
    print(f"use it: --k-theta {doc['k_theta']:.0f} (or estimation.k_theta in the scenario file)")
    return 0


def add_arguments(p) -> None:
    """``soundseek calibrate``'s own options (the scenario's come from the command line)."""
    from soundseek.core.params import DOA_ALGORITHMS

    p.add_argument("--out", required=True, help="directory for calibration.json and .png")
    p.add_argument("--distances", default="2,5,10,20,40", help="metres (default 2,5,10,20,40)")
    p.add_argument("--snrs", default="20,40,60", help="dB at sensing.snr_ref_m (default 20,40,60)")
    p.add_argument("--frames", type=int, default=100, help="frames per cell (default 100)")
    p.add_argument("--doa", choices=DOA_ALGORITHMS, help="DoA algorithm (default the scenario's)")
    p.add_argument(
        "--outlier-deg", type=float, default=15.0, help="an outlier is off by more (default 15)"
    )

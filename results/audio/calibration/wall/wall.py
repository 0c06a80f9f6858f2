"""The DoA near a wall: the explorers' room (62 x 62 m, RT60 2 s, 40 dB at 1 m) shifted so that
the agent stands ``WALL`` m from its west wall (x = -WALL), one source at each distance on a
grid of bearings (those inside the room by 0.5 m), anechoic beside it; the signed error per
bearing shows the bias the strongest reflection (the west wall's image of the source) adds.

    python results/audio/calibration/wall/wall.py      # writes wall.json and wall.png here
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from soundseek.core.params import SINGLE, Physics, Scenario, Sensing, SingleSource
from soundseek.model.acoustics import mic_offsets
from soundseek.model.audio import Synthesizer
from soundseek.model.frontend import FrontEnd

HERE = Path(__file__).resolve().parent
WALL = 2.0
ROOM = (-WALL, -31.0, 62.0 - WALL, 31.0)
DISTANCES = (3.0, 6.0, 12.0, 24.0)
BEARINGS = np.arange(-180.0, 180.0, 15.0)
FRAMES = 4  #: frames per (distance, bearing), each its own signal and noise seed


def errors(room: bool) -> dict:
    s = Scenario(  # (a single-source scenario: its room need only hold the formation's square)
        kind=SINGLE,
        single=SingleSource(target=(10.0, 0.0)),
        physics=Physics(control_period_ms=64),
        sensing=Sensing(mode="audio", snr_db=40.0, room=ROOM if room else (), rt60=2.0),
    )
    offsets = mic_offsets(s.physics.mic_radius)
    front = FrontEnd(s, offsets)
    out = {}
    for d in DISTANCES:
        rows = []
        for deg in BEARINGS:
            x, y = d * math.cos(math.radians(deg)), d * math.sin(math.radians(deg))
            if not (ROOM[0] + 0.5 < x < ROOM[2] - 0.5 and ROOM[1] + 0.5 < y < ROOM[3] - 0.5):
                continue
            e = []
            for k in range(FRAMES):
                sk = s.replace(seed=int(d * 1000) * 1000 + int(deg + 180) * 10 + k)
                frame = Synthesizer(sk, np.array([[x, y]]), offsets).frame([0.0, 0.0], 0, 0)
                _, theta = front.explorer_measurement(frame)
                e.append(((math.degrees(theta) - deg) + 180.0) % 360.0 - 180.0)
            rows.append([float(deg), float(np.mean(e)), float(np.max(np.abs(e)))])
        out[str(d)] = rows
    return out


def main() -> None:
    doc = {"wall_m": WALL, "room": ROOM, "rt60": 2.0, "snr_db": 40.0, "frames": FRAMES,
           "room_errors": errors(True), "anechoic_errors": errors(False)}  # fmt: skip
    (HERE / "wall.json").write_text(json.dumps(doc, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.4))
    for d in DISTANCES:
        r = np.array(doc["room_errors"][str(d)])
        a = np.array(doc["anechoic_errors"][str(d)])
        (line,) = ax.plot(r[:, 0], r[:, 1], "o-", ms=3, label=f"room, {d:g} m")
        ax.plot(a[:, 0], a[:, 1], ":", color=line.get_color(), lw=1)
    ax.set(xlabel="true bearing [deg] (0 = away from the wall)",
           ylabel="mean DoA error [deg]")  # fmt: skip
    ax.set_title(f"agent {WALL:g} m from a wall of a 62 m room, RT60 2 s, 40 dB "
                 "(dotted: anechoic)", fontsize=9)  # fmt: skip
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "wall.png", dpi=120)
    for d in DISTANCES:
        r = np.array(doc["room_errors"][str(d)])
        a = np.array(doc["anechoic_errors"][str(d)])
        print(f"{d:5.1f} m: room mean |bias| {np.mean(np.abs(r[:, 1])):.2f}°, max "
              f"{np.max(np.abs(r[:, 1])):.2f}°; anechoic {np.mean(np.abs(a[:, 1])):.2f}°, "
              f"max {np.max(np.abs(a[:, 1])):.2f}°")  # fmt: skip


if __name__ == "__main__":
    main()

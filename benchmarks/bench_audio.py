"""Audio sensing's speed (issue 27): one DoA estimate plus intensities against the audio it
covers, the world's synthesis for 4 agents and 5 sources (free field, and in a reverberant room
sample by sample and by FFT), and an in-memory lockstep run.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_audio.py [--frames 200] [--sim 10]

Prints a Markdown table (wall and CPU time per call, medians, with the load average); one
thread, so the figures are one core's. The goal: front end ≤ half the frame's duration.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np


def _timed(fn, n):
    wall, cpu = [], []
    fn()  # warm (compilation, caches)
    for _ in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--sim", type=float, default=10.0, help="sim seconds of the lockstep run")
    args = ap.parse_args()

    from soundseek.core.initial import sources
    from soundseek.core.params import Scenario
    from soundseek.model import audio
    from soundseek.model.acoustics import mic_offsets
    from soundseek.model.audio import Synthesizer
    from soundseek.model.frontend import FrontEnd
    from soundseek.runtime.engines import memory

    base = Scenario(seed=1).replace(physics__control_period_ms=64, sensing__mode="audio")
    offsets = mic_offsets(base.physics.mic_radius)
    src = sources(base)
    pos = np.array([[30.0, 30.0], [30.0, -30.0], [-30.0, -30.0], [-30.0, 30.0]])
    syn = Synthesizer(base, src, offsets)
    frame = syn.frame(pos[0], 0, 1)
    frame_s = base.sensing.frame_len / base.sensing.sample_rate
    rows = []
    print(f"load average at start: {os.getloadavg()}")
    for doa in ("srp-fast", "srp", "normmusic"):
        fe = FrontEnd(base.replace(sensing__doa=doa), offsets)
        n = args.frames if doa == "srp-fast" else max(10, args.frames // 10)
        wall, cpu = _timed(lambda fe=fe: fe.explorer_measurement(frame), n)
        rows.append((f"front end {doa}: DoA + intensities, 1 frame", n, wall, cpu, frame_s))
    tick = [2]

    def period():
        syn.frames(pos, tick[0])
        tick[0] += 1

    wall, cpu = _timed(period, max(10, args.frames // 4))
    rows.append(
        ("world synthesis, 4 agents x 5 sources, 1 period", args.frames // 4, wall, cpu, frame_s)
    )
    # the explorers' room of results/audio (62 x 62 m, RT60 2 s): 64 images a source
    room = base.replace(sensing__room=(-31.0, -31.0, 31.0, 31.0), sensing__rt60=2.0)
    wet = Synthesizer(room, src, offsets)
    paths = wet.virt.shape[0]
    for how in ("sample by sample (mix_frame)", "by FFT (mix_frame_fft)"):
        if how.startswith("sample"):  # the free field's route, forced on the room
            fast = audio.mix_frame_fft
            audio.mix_frame_fft = lambda *args, work=None: audio.mix_frame(*args)
        tick = [2]

        def wet_period():
            wet.frames(pos, tick[0])
            tick[0] += 1

        n = max(6, args.frames // 20)
        wall, cpu = _timed(wet_period, n)
        if how.startswith("sample"):
            audio.mix_frame_fft = fast
        name = f"world synthesis in a room, 4 agents x {paths} paths, 1 period, {how}"
        rows.append((name, n, wall, cpu, frame_s))
    s = base.replace(multi__duration=args.sim)
    memory.run_memory(s.replace(multi__duration=1.0))  # warm
    w0, c0 = time.perf_counter(), time.process_time()
    memory.run_memory(s)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    rows.append((f"lockstep in memory, N = 4, {args.sim:g} s sim", 1, wall, cpu, args.sim))
    print(f"load average at end: {os.getloadavg()}")
    print()
    print(
        "| measurement | n | wall (median) | CPU (median) | audio / sim time covered | CPU / covered |"
    )
    print("|---|---|---|---|---|---|")
    for name, n, wall, cpu, covered in rows:
        print(
            f"| {name} | {n} | {wall * 1e3:.2f} ms | {cpu * 1e3:.2f} ms | {covered * 1e3:.0f} ms | {cpu / covered:.3f} |"
        )


if __name__ == "__main__":
    main()

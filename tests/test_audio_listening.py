"""The audio explorer's tick is the ideal one with the measurement swapped: fed the very (s, θ)
the ideal path computes from its readings (with zero synthetic noise), it makes the same
switches, detections, map changes and commands, tick by tick."""

import math

import numpy as np

from soundseek.core.params import Scenario, kernel_params
from soundseek.model.acoustics import agent_mics, mic_offsets
from soundseek.model.audio_listening import audio_explorer_tick
from soundseek.model.exploration import (
    Escapes,
    Maps,
    Noise,
    Replica,
    Senses,
    explorer_tick,
    new_explorer_state,
)
from soundseek.model.measurement import agent_measurement, noisy
from soundseek.model.modes import LISTENING, TO_LISTENING


class Given:
    """A front end that returns the (s, θ) the ideal path folds in for the readings it is
    handed (its measurement with zero noise, θ wrapped as :func:`noisy` wraps it)."""

    def __init__(self, offsets, beta):
        self.offsets, self.beta = offsets, beta
        self.calls = 0

    def explorer_measurement(self, mics):
        self.calls += 1
        s, th = noisy(*agent_measurement(mics, self.offsets, self.beta), 0.0, 0.0, 0.1)
        return float(s), float(th)


def test_fed_the_ideal_measurement_the_audio_tick_is_the_ideal_tick():
    s = Scenario().replace(physics__control_period_ms=10, multi__mu_s_thresh=0.5)
    prm = kernel_params(s)
    offsets = mic_offsets(s.physics.mic_radius)
    sources = np.array([[4.0, 3.0]])
    ideal, audio = new_explorer_state((0.0, 0.0), 0), new_explorer_state((0.0, 0.0), 0)
    r_i, r_a = Replica(64), Replica(64)
    front = Given(offsets, s.multi.beta)
    zeros = np.zeros((1, 8))
    escape = np.zeros((1, 64), dtype=np.int64)
    p = np.zeros((1, 2))
    v = np.zeros((1, 2))
    dt = prm[0]["dt"]
    switches = listened = 0
    for _ in range(6000):
        mics = np.empty((1, 1, 6))
        agent_mics(p[0, 0], p[0, 1], offsets, sources, s.physics.w0, mics[0, 0])
        w = Senses(mics, np.ones(1, dtype=np.bool_), p, v, offsets)
        npos = np.zeros(1, dtype=np.int64)
        noise = Noise(zeros, zeros, npos, npos)
        esc_i = Escapes(escape, np.zeros(1, dtype=np.int64), npos)
        esc_a = Escapes(escape, np.zeros(1, dtype=np.int64), npos)
        maps_i = Maps(r_i.areas[None], r_i.growths[None], r_i.counts[None])
        maps_a = Maps(r_a.areas[None], r_a.growths[None], r_a.counts[None])
        u_i = explorer_tick(ideal, 0, 1, w, noise, esc_i, maps_i, prm)
        calls, before = front.calls, audio[0]["mode"]
        *u_a, measured, listening = audio_explorer_tick(
            front, mics[0, 0], audio, w, esc_a, maps_a, prm
        )
        assert u_i == tuple(u_a)
        # the front end measures every frame; the estimator took it when the explorer listened
        # or began to
        assert measured is not None and front.calls == calls + 1
        assert listening == (before == LISTENING or audio[0]["just"] == TO_LISTENING)
        listened += listening
        assert ideal.tobytes() == audio.tobytes()
        switches = ideal[0]["switches"]
        v += np.array([u_i]) * dt
        p += v * dt
    assert switches >= 3 and ideal[0]["detections"] >= 1  # it went through every branch
    assert r_i.key() == r_a.key()
    # the estimator took a measurement only when it needed one (not while coasting)
    assert 0 < listened < 6000
    assert math.isfinite(ideal[0]["mu_s"])

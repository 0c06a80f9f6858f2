"""The world's side of audio sensing: each period, every agent's microphone frames as the wire
fields of its sense (:class:`soundseek.core.wire.Audio`), from :mod:`soundseek.model.audio`.

Under audio sensing a sense carries no ideal intensities: ``mics`` is one row of zeros and
``track`` the period's last position (the frame is heard from there).
"""

from __future__ import annotations

import numpy as np

from soundseek.core import wire
from soundseek.model.audio import Synthesizer


class AudioSensing:
    """Every agent's frames for the world node of scenario ``s``."""

    def __init__(self, s, sources: np.ndarray, offsets: np.ndarray) -> None:
        self.synth = Synthesizer(s, sources, offsets)
        self.rate = s.sensing.sample_rate
        self.n = s.sensing.frame_len

    def fields(self, pos: np.ndarray, tick: int) -> tuple:
        """(mics, track, audio): per agent, its sense's rows and its :class:`wire.Audio`."""
        n_agents = pos.shape[0]
        mics = wire.packed_rows(np.zeros((n_agents, 1, 6)))
        track = wire.packed_rows(pos[:, None, :])
        frames = self.synth.frames(pos, tick).astype("<f4")
        audio = [
            wire.Audio(rate=self.rate, n=self.n, pcm=frames[a].tobytes()) for a in range(n_agents)
        ]
        return mics, track, audio


def audio_sensing(s, sources: np.ndarray, offsets: np.ndarray):
    """The world's :class:`AudioSensing` under audio sensing, None under the ideal model."""
    return AudioSensing(s, sources, offsets) if s.sensing.audio else None

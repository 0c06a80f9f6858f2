"""An agent's audio front end: the DoA and the six intensities from one frame of its microphones.

The DoA is a standard far-field estimator of ``pyroomacoustics.doa`` (SRP-PHAT or NormMUSIC,
``sensing.doa``) on the frame's STFT (``frame_len / nfft`` Hann-windowed snapshots, the band
``fmin``–``fmax``, a ``grid_deg`` azimuth grid). The intensity of microphone h is the frame's
mean square less the known sensor noise power (clamped above zero): it estimates the ideal
model's W_0/(4π d²). The measurement handed to the estimator is then the paper's: for an
explorer, the step s = β (1/I_min − 1/I_max) from those intensities (eq. 6) and θ the DoA
estimate; for a formation member, the mean of its six intensities.
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.model.audio import noise_power
from soundseek.model.measurement import agent_measurement

_ALGORITHMS = {"srp": "SRP", "normmusic": "NormMUSIC"}


def pcm_frame(pcm: bytes, n: int) -> np.ndarray:
    """The (6, n) float64 frame of a wire :class:`~soundseek.core.wire.Audio` payload."""
    return np.frombuffer(pcm, dtype="<f4").reshape(6, n).astype(np.float64)


class FrontEnd:
    """The DoA and intensity estimator of one agent (its array: ``offsets``, 6 × 2 [m])."""

    def __init__(self, s, offsets: np.ndarray) -> None:
        import pyroomacoustics as pra

        a = s.sensing
        self.nfft = a.nfft
        self.snapshots = a.frame_len // a.nfft
        self.band = [a.fmin, a.fmax]
        self.noise = noise_power(s)
        self.offsets = np.ascontiguousarray(offsets, dtype=np.float64)
        self.beta = s.multi.beta
        grid = np.deg2rad(np.arange(0.0, 360.0, a.grid_deg))
        self.doa = pra.doa.algorithms[_ALGORITHMS[a.doa]](
            self.offsets.T, a.sample_rate, a.nfft, c=a.speed_of_sound, num_src=1, azimuth=grid
        )
        self.window = np.hanning(a.nfft)

    def stft(self, frame: np.ndarray) -> np.ndarray:
        """The frame's snapshots as pyroomacoustics takes them: (6, nfft/2 + 1, snapshots)."""
        used = frame[:, : self.snapshots * self.nfft].reshape(6, self.snapshots, self.nfft)
        return np.fft.rfft(used * self.window, axis=2).transpose(0, 2, 1)

    def bearing(self, frame: np.ndarray) -> float:
        """The DoA estimate [rad, (−π, π]] of the loudest source in ``frame`` (6 × frame_len)."""
        self.doa.locate_sources(self.stft(frame), num_src=1, freq_range=self.band)
        th = float(self.doa.azimuth_recon[0])
        return math.atan2(math.sin(th), math.cos(th))

    def intensities(self, frame: np.ndarray) -> np.ndarray:
        """Each microphone's intensity estimate: mean square less the noise floor (> 0)."""
        power = np.mean(frame * frame, axis=1) - self.noise
        return np.maximum(power, 1e-9 * self.noise + 1e-300)

    def explorer_measurement(self, frame: np.ndarray) -> tuple:
        """(s, θ) of an explorer: the step from the intensities, the DoA from the array."""
        s, _th = agent_measurement(self.intensities(frame), self.offsets, self.beta)
        return float(s), self.bearing(frame)

    def mean_intensity(self, frame: np.ndarray, cap: float = math.inf) -> float:
        """A formation member's reading: its mean intensity (at most ``cap``)."""
        return float(min(np.mean(self.intensities(frame)), cap))


class SilentNoise:
    """A noise stream of zeros, for the formation's estimator under audio sensing: its readings
    carry the frames' own noise, so no synthetic noise (eq. 4) is added."""

    BLOCK = 4096

    def block(self) -> tuple:
        return np.zeros(self.BLOCK), np.zeros(self.BLOCK)


def front_end(s, offsets: np.ndarray):
    """An agent's :class:`FrontEnd` under audio sensing, None under the ideal model."""
    return FrontEnd(s, offsets) if s.sensing.audio else None


def sense_frame(sense):
    """The (6, n) frame of a sense message, None if it carries none."""
    audio = getattr(sense, "audio", None)
    if not audio:
        return None
    return pcm_frame(audio.pcm, audio.n)

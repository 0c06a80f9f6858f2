"""An agent's audio front end: the DoA and the six intensities from one frame of its microphones.

The DoA is a standard far-field estimator (``sensing.doa``): SRP-PHAT or NormMUSIC of
``pyroomacoustics.doa``, or the same SRP-PHAT cost evaluated as one matrix product
(:class:`SrpPhat`, ``srp-fast``), on the frame's STFT (``frame_len / nfft`` Hann-windowed snapshots, the band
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

_ALGORITHMS = {"srp": "SRP", "normmusic": "NormMUSIC"}  #: names in pyroomacoustics.doa


class SrpPhat:
    """SRP-PHAT as one batched matrix product (``sensing.doa = "srp-fast"``): the cost that
    ``pyroomacoustics.doa.SRP`` evaluates grid point by grid point, Σ_k Σ_snapshots
    |a_k(θ)^H X̂_k|² with X̂ = X/|X| (the phase transform) and a_k(θ) the far-field steering
    vector of bin k; ``tests/test_audio_frontend.py`` checks both give the same bearings.
    """

    def __init__(self, offsets, fs, nfft, c, grid, band) -> None:
        lo = max(0, int(round(band[0] / fs * nfft)))  # the bins pyroomacoustics takes: [lo, hi)
        hi = min(nfft // 2 + 1, int(round(band[1] / fs * nfft)))
        self.bins = np.arange(lo, hi)
        omega = 2.0 * np.pi * self.bins * fs / nfft  # (K,)
        u = np.stack([np.cos(grid), np.sin(grid)])  # (2, G)
        lead = offsets @ u / c  # (M, G): how early the wave from θ reaches each mic
        # a^H row per (bin, grid point): the conjugate of exp(jω lead), (K, G, M)
        self.steer_h = np.exp(-1j * omega[:, None, None] * lead.T[None, :, :])
        self.grid = grid

    def locate(self, X: np.ndarray) -> float:
        """The grid azimuth of the highest steered response power of X (M, F, snapshots)."""
        x = X[:, self.bins, :].transpose(1, 0, 2)  # (K, M, S)
        mag = np.abs(x)
        x = x / np.maximum(mag, 1e-12)
        beams = np.matmul(self.steer_h, x)  # (K, G, S)
        power = (beams.real**2 + beams.imag**2).sum(axis=(0, 2))
        return float(self.grid[int(np.argmax(power))])


def pcm_frame(pcm: bytes, n: int) -> np.ndarray:
    """The (6, n) float64 frame of a wire :class:`~soundseek.core.wire.Audio` payload."""
    return np.frombuffer(pcm, dtype="<f4").reshape(6, n).astype(np.float64)


class FrontEnd:
    """The DoA and intensity estimator of one agent (its array: ``offsets``, 6 × 2 [m])."""

    def __init__(self, s, offsets: np.ndarray) -> None:
        a = s.sensing
        self.nfft = a.nfft
        self.snapshots = a.frame_len // a.nfft
        self.band = [a.fmin, a.fmax]
        self.noise = noise_power(s)
        self.offsets = np.ascontiguousarray(offsets, dtype=np.float64)
        self.beta = s.multi.beta
        grid = np.deg2rad(np.arange(0.0, 360.0, a.grid_deg))
        if a.doa == "srp-fast":
            self.fast = SrpPhat(
                self.offsets, a.sample_rate, a.nfft, a.speed_of_sound, grid, self.band
            )
        else:
            import pyroomacoustics as pra

            self.fast = None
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
        if self.fast is not None:
            th = self.fast.locate(self.stft(frame))
        else:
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

"""What an agent computes from its microphones: the step length s and DoA θ, with the paper's noise.

Formation (scenario 1): each agent's intensity is the mean of its six mics;
θ = atan2(ν) with ν = ΔI_21 b_21 + ΔI_41 b_41 and s = α max(|1/I_1 − 1/I_3|, |1/I_2 − 1/I_4|).
Single agent (scenario 2): ν = p(I_max) − p(I_min) over the mics (tied mics by their centroid),
s = β (1/I_min − 1/I_max).
Noise (eq. 4): s̃ = s + σ_d z, θ̃ = θ + ε wrapped to (−π, π], ε von Mises or wrapped normal; the
noise comes from seeded streams drawn in fixed blocks, read through a :class:`Window`, so every
engine sees the same samples in the same order (:func:`noise_window`, :func:`escape_window`).
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core import initial
from soundseek.core.jit import kernel


@kernel
def mean_intensity(mics):
    """The omnidirectional intensity of one agent: the mean of its six mic readings."""
    total = 0.0
    for h in range(mics.shape[0]):
        total += mics[h]
    return total / mics.shape[0]


@kernel
def formation_measurement(intens, pos, alpha):
    """(s, θ) of the square formation from intensities I_1..I_4 and positions (rows 0..3)."""
    i1, i2, i3, i4 = intens[0], intens[1], intens[2], intens[3]
    s = max(alpha * abs(1.0 / i1 - 1.0 / i3), alpha * abs(1.0 / i2 - 1.0 / i4))
    bx21 = pos[0, 0] - pos[1, 0]
    by21 = pos[0, 1] - pos[1, 1]
    n21 = math.sqrt(bx21 * bx21 + by21 * by21)
    bx41 = pos[0, 0] - pos[3, 0]
    by41 = pos[0, 1] - pos[3, 1]
    n41 = math.sqrt(bx41 * bx41 + by41 * by41)
    d21 = i1 - i2
    d41 = i1 - i4
    nux = d21 * bx21 / n21 + d41 * bx41 / n41
    nuy = d21 * by21 / n21 + d41 * by41 / n41
    return s, math.atan2(nuy, nux)


@kernel
def agent_measurement(mics, offsets, beta):
    """(s, θ) of one agent from its six mic readings.

    ν runs from the loudest to the quietest microphone; where several mics tie (near a source,
    inside the 1 m clamp), the centroid of the tied mics stands for them, so the DoA still
    points at the source (or is 0 when all six read the same).
    """
    imax = 0
    imin = 0
    for h in range(1, mics.shape[0]):
        if mics[h] > mics[imax]:
            imax = h
        if mics[h] < mics[imin]:
            imin = h
    s = beta * (1.0 / mics[imin] - 1.0 / mics[imax])
    hi_x = 0.0
    hi_y = 0.0
    lo_x = 0.0
    lo_y = 0.0
    n_hi = 0
    n_lo = 0
    for h in range(mics.shape[0]):
        if mics[h] == mics[imax]:
            hi_x += offsets[h, 0]
            hi_y += offsets[h, 1]
            n_hi += 1
        if mics[h] == mics[imin]:
            lo_x += offsets[h, 0]
            lo_y += offsets[h, 1]
            n_lo += 1
    nux = hi_x / n_hi - lo_x / n_lo
    nuy = hi_y / n_hi - lo_y / n_lo
    return s, math.atan2(nuy, nux)


@kernel
def wrap_angle(a):
    """a wrapped to (−π, π]."""
    two_pi = 2.0 * math.pi
    x = a + math.pi
    x = x - two_pi * math.floor(x / two_pi)
    r = x - math.pi
    if r <= -math.pi:
        r += two_pi
    return r


@kernel
def noisy(s, theta, z, eps, sigma):
    """(s̃, θ̃) from the true (s, θ) and one noise sample (z ~ N(0,1), ε the DoA error)."""
    return s + sigma * z, wrap_angle(theta + eps)


class NoiseStream:
    """Seeded measurement noise of one estimator: z for the step, ε for the DoA, in blocks of
    :attr:`BLOCK` from two independent generators."""

    BLOCK = 4096

    def __init__(self, seedseq: np.random.SeedSequence, sampler: str, k_theta: float) -> None:
        ss_z, ss_e = seedseq.spawn(2)
        self._gz = np.random.Generator(np.random.PCG64(ss_z))
        self._ge = np.random.Generator(np.random.PCG64(ss_e))
        if sampler == "wrapped-normal":
            sd = math.sqrt(1.0 / k_theta)
            self._draw_eps = lambda n: self._ge.normal(0.0, sd, n)
        elif sampler == "von-mises":
            self._draw_eps = lambda n: self._ge.vonmises(0.0, k_theta, n)
        else:
            raise ValueError(f"unknown DoA sampler {sampler!r}")

    def block(self) -> tuple:
        """The next BLOCK samples of (z, ε); each stream is only ever consumed through here."""
        return self._gz.standard_normal(self.BLOCK), self._draw_eps(self.BLOCK)


class EscapeStream:
    """Seeded random escape directions θ_rd ∈ {0, π/4, …, 7π/4}, as indices 0..7, in blocks."""

    BLOCK = 256

    def __init__(self, seedseq: np.random.SeedSequence) -> None:
        self._g = np.random.Generator(np.random.PCG64(seedseq))

    def block(self) -> tuple:
        return (self._g.integers(0, 8, size=self.BLOCK).astype(np.int64),)


class Window:
    """The unused samples of several block streams, one row per stream, as the kernels read them.

    ``columns`` name the arrays of a block (name=dtype, in order); row a's unused samples are
    ``<name>[a, pos[a]:fill[a]]`` and the kernels advance ``pos``. :meth:`refill` slides a row that
    has fewer than ``need`` left: it keeps the unused tail and appends the stream's next block, so
    a row's sequence is the same however it is consumed.
    """

    def __init__(self, streams: list, **columns) -> None:
        self.streams = streams
        self.block = streams[0].BLOCK
        n = len(streams)
        for name, dtype in columns.items():
            setattr(self, name, np.zeros((n, 2 * self.block), dtype=dtype))
        self.columns = tuple(getattr(self, name) for name in columns)
        self.pos = np.zeros(n, dtype=np.int64)
        self.fill = np.zeros(n, dtype=np.int64)  #: samples in each row
        self.before = np.zeros(n, dtype=np.int64)  #: samples consumed before each row's window

    def refill(self, need: int) -> None:
        """Make at least ``need`` (≤ one block) unused samples available in every row."""
        pos, fill = self.pos, self.fill
        for a in range(pos.shape[0]):
            if fill[a] - pos[a] < need:
                if need > self.block:
                    raise ValueError(f"a window serves at most {self.block} samples at once")
                self._slide(a, int(pos[a]), int(fill[a] - pos[a]))

    def _slide(self, a: int, p: int, keep: int) -> None:
        """Row a: keep its ``keep`` unused samples from ``p`` on, append the stream's next block."""
        self.before[a] += p
        for col, blk in zip(self.columns, self.streams[a].block()):
            col[a, :keep] = col[a, p : p + keep]
            col[a, keep : keep + blk.shape[0]] = blk
        self.fill[a] = keep + blk.shape[0]
        self.pos[a] = 0

    def consumed(self, a: int = 0) -> int:
        """Samples row a has consumed since the start of its stream."""
        return int(self.before[a] + self.pos[a])

    def skip(self, n: int, a: int = 0) -> None:
        """Discard n samples of row a (a restarted replica catching up with its stream)."""
        while n > 0:
            self.refill(1)
            take = min(n, int(self.fill[a] - self.pos[a]))
            self.pos[a] += take
            n -= take


def noise_window(s, estimators) -> Window:
    """The measurement noise (z, ε) of ``estimators`` (agent ids, or ``initial.FORMATION_STREAM``)
    in scenario ``s``: one row each, seeded from the run's seed."""
    e = s.estimation
    return Window(
        [
            NoiseStream(
                initial.seed_sequence(s.seed, initial.STREAM_NOISE, a), e.doa_noise, e.k_theta
            )
            for a in estimators
        ],
        z=np.float64,
        eps=np.float64,
    )


def escape_window(s, explorers) -> Window:
    """The escape directions of ``explorers`` in scenario ``s``: one row each."""
    return Window(
        [EscapeStream(initial.seed_sequence(s.seed, initial.STREAM_ESCAPE, a)) for a in explorers],
        values=np.int64,
    )

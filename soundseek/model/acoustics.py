"""Acoustics of the simulated world: incoherent point sources heard by 6-microphone circular arrays.

Intensity at distance d from a source of power W_0 is W_0/(4π) inside 1 m and W_0/(4π d²)
beyond; the sources are incoherent, so intensities add (paper eq. 3).
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core.jit import kernel

N_MICS = 6


def mic_offsets(radius: float) -> np.ndarray:
    """Positions of the six microphones relative to the agent: mic h at angle (h−1)·π/3 (eq. 2)."""
    out = np.empty((N_MICS, 2))
    for h in range(N_MICS):
        ang = math.pi / 3.0 * h
        out[h, 0] = radius * math.cos(ang)
        out[h, 1] = radius * math.sin(ang)
    return out


@kernel
def intensity_at(x, y, sources, w0):
    """Summed intensity at the point (x, y) from every source (rows of ``sources``)."""
    total = 0.0
    near = w0 / (4.0 * math.pi)
    for j in range(sources.shape[0]):
        dx = x - sources[j, 0]
        dy = y - sources[j, 1]
        d2 = dx * dx + dy * dy
        if d2 <= 1.0:
            total += near
        else:
            total += near / d2
    return total


@kernel
def agent_mics(px, py, offsets, sources, w0, out):
    """Fill ``out[h]`` with the intensity mic h of an agent at (px, py) hears."""
    for h in range(offsets.shape[0]):
        out[h] = intensity_at(px + offsets[h, 0], py + offsets[h, 1], sources, w0)


@kernel
def mic_intensities(pos, offsets, sources, w0, out):
    """Fill ``out[i, h]`` with the intensity mic h of agent i hears (agents at rows of ``pos``)."""
    for i in range(pos.shape[0]):
        agent_mics(pos[i, 0], pos[i, 1], offsets, sources, w0, out[i])

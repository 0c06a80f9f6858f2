"""What the microphones record under audio sensing: every source's signal, delayed and attenuated
to every microphone, summed, plus sensor noise.

Each source emits a seeded signal of unit mean square (white or pink noise, or a looped mono WAV
file), scaled so that its power at distance d is the acoustics model's intensity
W_0/(4π max(d, 1)²) (:mod:`soundseek.model.acoustics`): a frame's mean square estimates the
intensity the ideal model gives, and a source twice as far gives a quarter of the power. In a room
(``sensing.room``) every source also sounds from its image sources (:func:`room_images`), and
the frames are mixed by fast convolution (:func:`mix_frame_fft`, the same samples). The
delay d/c is applied exactly (fractional, by a Hann-windowed sinc interpolator of
:data:`TAPS` taps on the source's sampled signal). Sensor noise is white, independent per
microphone, of the power that gives ``snr_db`` for one source heard at ``snr_ref_m`` (a fixed
noise floor: farther sources are heard at a lower SNR). A frame is the ``frame_len`` samples that
end at the period's end, heard from the agent's position then.

Randomness: source j's signal comes from the stream (:data:`SOURCE_STREAM`, j), drawn forward in
time; agent a's sensor noise in frame k from (:data:`SENSOR_STREAM`, a, k). A run's audio is
thus a pure function of the scenario and its seed, whichever agents are live.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from soundseek.core import initial
from soundseek.core.jit import kernel
from soundseek.model.acoustics import N_MICS

SOURCE_STREAM = 27_001  #: spawn key of the source signals (distinct from core.initial's streams)
SENSOR_STREAM = 27_002  #: spawn key of the sensor noise
TAPS = 32  #: taps of the fractional-delay interpolator
MAX_RANGE_M = 600.0  #: sources farther than this from a microphone are not heard
_BLOCK = 4096  #: source samples drawn at once

# Paul Kellett's "economy" pink filter: three one-pole sections plus a direct path
_PINK_A = np.array([0.99765, 0.96300, 0.57000])
_PINK_G = np.array([0.0990460, 0.2965164, 1.0526913])
_PINK_C = 0.1848


def _pink_scale() -> float:
    """1/std of the pink filter's output for unit white input (its exact stationary variance)."""
    a, g, c = _PINK_A, _PINK_G, _PINK_C
    var = float(np.sum(np.outer(g, g) / (1.0 - np.outer(a, a)))) + 2.0 * c * float(g.sum()) + c * c
    return 1.0 / math.sqrt(var)


@kernel
def pink_filter(white, state, out):
    """Filter ``white`` into ``out`` (same length), carrying the three sections in ``state``."""
    b0, b1, b2 = state[0], state[1], state[2]
    for i in range(white.shape[0]):
        w = white[i]
        b0 = 0.99765 * b0 + w * 0.0990460
        b1 = 0.96300 * b1 + w * 0.2965164
        b2 = 0.57000 * b2 + w * 1.0526913
        out[i] = b0 + b1 + b2 + w * 0.1848
    state[0], state[1], state[2] = b0, b1, b2


@kernel(inline=True)
def _path(mics, h, sources, j, fs_over_c):
    """(d, ⌊D⌋, D − ⌊D⌋): mic h's distance to path j and its delay D = d·fs/c in samples."""
    dx = mics[h, 0] - sources[j, 0]
    dy = mics[h, 1] - sources[j, 1]
    d = math.sqrt(dx * dx + dy * dy)
    delay = d * fs_over_c
    di = int(math.floor(delay))
    return d, di, delay - di


@kernel
def mix_frame(buf, buf_start, n0, mics, sources, amp, which, near_power, fs_over_c, out):
    """``out[h, i]``: what mic h (at ``mics[h]``) records at sample n0 + i from every source.

    ``sources[j]`` emits the signal ``buf[which[j]]`` (``buf[w, m - buf_start]``, unit power, at
    sample m) scaled by ``amp[j]`` (1 for a real source; an image source of a room: its
    reflections' damping); it reaches mic h delayed by D = d·fs/c samples with amplitude
    amp[j]·sqrt(near_power / max(d, 1)²). The delayed
    sample is s(n − D) = Σ_k s[n − ⌊D⌋ − k] sinc(k − f) w(k − f), f = D − ⌊D⌋, over the taps
    k = −TAPS/2 + 1 … TAPS/2 with a Hann window w. A source too far for ``buf`` is not heard.
    """
    half = TAPS // 2
    n_out = out.shape[1]
    wts = np.empty(TAPS)
    for h in range(mics.shape[0]):
        for i in range(n_out):
            out[h, i] = 0.0
        for j in range(sources.shape[0]):
            d, di, f = _path(mics, h, sources, j, fs_over_c)
            first = n0 - di - half - buf_start  # buffer index of the oldest sample needed
            if first < 0:
                continue
            gain = amp[j] * math.sqrt(near_power / max(d * d, 1.0))
            for t in range(TAPS):
                x = (t - half + 1) - f
                sinc = 1.0 if x == 0.0 else math.sin(math.pi * x) / (math.pi * x)
                wts[t] = gain * sinc * 0.5 * (1.0 + math.cos(math.pi * x / half))
            base = n0 - di - buf_start
            w = which[j]
            for i in range(n_out):
                acc = 0.0
                m = base + i
                for t in range(TAPS):
                    acc += buf[w, m - (t - half + 1)] * wts[t]
                out[h, i] += acc


@kernel
def path_lags(buf_start, n0, mics, sources, amp, near_power, fs_over_c, lag, frac, gain):
    """Each path's whole delay ``lag[h, j]`` (−1: too far for the buffer, not heard, as in
    :func:`mix_frame`), its fraction ``frac`` and its gain, from mic h to path j; returns the
    range (lo, hi) of the sample lags its taps reach (hi < lo: nothing is heard)."""
    half = TAPS // 2
    lo, hi = np.iinfo(np.int64).max, np.iinfo(np.int64).min
    for h in range(mics.shape[0]):
        for j in range(sources.shape[0]):
            d, di, f = _path(mics, h, sources, j, fs_over_c)
            if n0 - di - half - buf_start < 0:
                lag[h, j] = -1
                continue
            lag[h, j] = di
            frac[h, j] = f
            gain[h, j] = amp[j] * math.sqrt(near_power / max(d * d, 1.0))
            lo = min(lo, di - half + 1)
            hi = max(hi, di + half)
    return lo, hi


@kernel
def fill_responses(lag, frac, gain, which, lo, r):
    """``r[h, w, k]``: the weight of sample n − lo − k of signal w in mic h's output at n, the
    taps of :func:`mix_frame`'s interpolator summed over signal w's paths (a room's images).

    The taps' sin and cos come by recurrence from one sin and one rotation a path: sin π(m − f)
    is −(−1)^m sin πf at the whole offsets m, and the Hann window's cos π(m − f)/(TAPS/2) turns
    by π/(TAPS/2) a tap."""
    half = TAPS // 2
    step = math.pi / half
    cs, sn = math.cos(step), math.sin(step)
    for h in range(lag.shape[0]):
        for j in range(lag.shape[1]):
            di = lag[h, j]
            if di < 0:
                continue
            f = frac[h, j]
            g = gain[h, j]
            w = which[j]
            s_pf = math.sin(math.pi * f)
            m0 = 1 - half
            a = (m0 - f) * step  # the window's angle at the first tap
            c, s = math.cos(a), math.sin(a)
            sign = -1.0 if m0 % 2 == 0 else 1.0  # −(−1)^m
            base = di + m0 - lo
            for t in range(TAPS):
                x = (m0 + t) - f
                sinc = 1.0 if x == 0.0 else sign * s_pf / (math.pi * x)
                r[h, w, base + t] += g * sinc * 0.5 * (1.0 + c)
                c, s = c * cs - s * sn, s * cs + c * sn
                sign = -sign


def mix_frame_fft(
    buf, buf_start, n0, mics, sources, amp, which, near_power, fs_over_c, out, work=None
):
    """:func:`mix_frame` by fast convolution, for many paths per signal (a room's images).

    The paths of each signal become one impulse response per microphone
    (:func:`fill_responses`); each microphone's output is the sum over the signals of the
    signal's stretch convolved with its response, in the frequency domain, in single precision
    (the frames are float32), overlap-save: the FFT is at least as long as the stretch, so the
    outputs kept are not wrapped. The same samples as mix_frame's to float32's rounding, for
    one FFT per microphone and signal instead of TAPS products per path and output sample.
    ``work``: float32 (mics, signals, ≥ the FFT's length) to build the responses in, reused
    from frame to frame (a fresh one each frame costs about as much as the FFTs).
    """
    from scipy import fft

    n_mics, n_paths = mics.shape[0], sources.shape[0]
    n_out = out.shape[1]
    lag = np.empty((n_mics, n_paths), dtype=np.int64)
    frac = np.empty((n_mics, n_paths))
    gain = np.empty((n_mics, n_paths))
    lo, hi = path_lags(buf_start, n0, mics, sources, amp, near_power, fs_over_c, lag, frac, gain)
    if hi < lo:
        out[:] = 0.0
        return
    length = hi - lo + 1
    span = n_out + length - 1  # the stretch of each signal the outputs read
    size = fft.next_fast_len(span, real=True)
    if work is None or work.shape[2] < size:
        r = np.zeros((n_mics, buf.shape[0], size), dtype=np.float32)
    else:
        r = work[:, :, :size]
        r[...] = 0.0
    fill_responses(lag, frac, gain, which, lo, r)
    x = np.zeros((buf.shape[0], size), dtype=np.float32)
    first = n0 - lo - (length - 1) - buf_start  # buffer index of the stretch's first sample
    x[:, :span] = buf[:, first : first + span]
    spec = fft.rfft(r, axis=-1)
    spec *= fft.rfft(x, axis=-1)[None, :, :]
    out[:] = fft.irfft(spec.sum(axis=1), size, axis=-1)[:, length - 1 : length - 1 + n_out]


def load_wav(path: str, sample_rate: int) -> np.ndarray:
    """A mono WAV file at ``sample_rate`` as float samples of unit mean square; anything else
    (missing, unreadable, not mono, another rate, silent) is a ValueError saying so."""
    from scipy.io import wavfile

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"sensing.wav: no such file: {path}")
    try:
        rate, data = wavfile.read(p)
    except Exception as exc:  # scipy raises ValueError or struct errors on a bad file
        raise ValueError(f"sensing.wav: {path} is not a readable WAV file ({exc})") from None
    if data.ndim != 1:
        raise ValueError(f"sensing.wav: {path} has {data.shape[1]} channels; give a mono file")
    if rate != sample_rate:
        raise ValueError(
            f"sensing.wav: {path} is sampled at {rate} Hz, the scenario at {sample_rate} Hz: "
            "resample the file or set sensing.sample_rate"
        )
    x = data.astype(np.float64)
    if np.issubdtype(data.dtype, np.integer):
        x /= float(np.iinfo(data.dtype).max)
    x -= x.mean()
    ms = float(np.mean(x * x)) if x.size else 0.0
    if not x.size or not math.isfinite(ms) or ms <= 0.0:
        raise ValueError(f"sensing.wav: {path} is silent")
    return x / math.sqrt(ms)


def check_inputs(s) -> None:
    """What audio sensing needs beyond the scenario (its WAV files, pyroomacoustics for its
    DoA algorithm), checked before a run starts; a ValueError says what is wrong."""
    if not s.sensing.audio:
        return
    for path in s.sensing.wav:
        load_wav(path, s.sensing.sample_rate)
    room_images(s, initial.sources(s))
    if s.sensing.doa != "srp-fast":
        try:
            import pyroomacoustics  # noqa: F401
        except ImportError:
            raise ValueError(
                f"sensing.doa = {s.sensing.doa!r} needs pyroomacoustics: "
                "pip install 'soundseek[audio]' (or use sensing.doa = 'srp-fast')"
            ) from None


def noise_power(s) -> float:
    """The sensor noise power: ``snr_db`` below one source's power at ``snr_ref_m``."""
    a = s.sensing
    near = s.physics.w0 / (4.0 * math.pi)
    return near / max(a.snr_ref_m**2, 1.0) / 10.0 ** (a.snr_db / 10.0)


MAX_IMAGES = 64  #: image sources kept per source in a room (the strongest)
MIN_DAMPING = 1e-3  #: images damped more (−60 dB, the RT60's decay) are dropped


def room_images(s, sources: np.ndarray) -> tuple:
    """(positions (n, 2), amplitudes (n,), source index (n,)) of every source and, in a room
    (``sensing.room``), its image sources by pyroomacoustics' image-source method: a 2-D
    shoebox whose wall absorption and reflection order give ``sensing.rt60`` by Sabine's
    formula (``pyroomacoustics.inverse_sabine``). Per source the :data:`MAX_IMAGES` strongest
    images with damping ≥ :data:`MIN_DAMPING` are kept (ranked by damping over the distance
    to the room's centre). A room and RT60 that Sabine's formula cannot join is a ValueError.
    """
    a = s.sensing
    n = sources.shape[0]
    if not a.room:
        return sources.copy(), np.ones(n), np.arange(n, dtype=np.int64)
    try:
        import pyroomacoustics as pra
    except ImportError:
        raise ValueError(
            "sensing.room needs pyroomacoustics: pip install 'soundseek[audio]'"
        ) from None
    x0, y0, x1, y1 = a.room
    dim = [x1 - x0, y1 - y0]
    try:
        absorption, order = pra.inverse_sabine(a.rt60, dim, c=a.speed_of_sound)
    except ValueError:
        raise ValueError(
            f"sensing.rt60 = {a.rt60:g} s is too short for a {dim[0]:g} x {dim[1]:g} m room "
            "(its walls would absorb more than all the sound): raise sensing.rt60"
        ) from None
    room = pra.ShoeBox(dim, fs=a.sample_rate, materials=pra.Material(absorption), max_order=order)
    for p in sources:
        room.add_source([p[0] - x0, p[1] - y0])
    room.add_microphone([dim[0] / 2.0, dim[1] / 2.0])
    room.image_source_model()
    pos, amp, which = [], [], []
    centre = np.array([[dim[0] / 2.0], [dim[1] / 2.0]])
    for j, src in enumerate(room.sources):
        damp = np.asarray(src.damping)[0]
        dist = np.maximum(np.hypot(*(src.images - centre)), 1.0)
        keep = np.flatnonzero(damp >= MIN_DAMPING)
        keep = keep[np.argsort(-(damp[keep] / dist[keep]), kind="stable")][:MAX_IMAGES]
        pos.append(src.images[:, keep].T + np.array([x0, y0]))
        amp.append(damp[keep])
        which.append(np.full(keep.shape[0], j, dtype=np.int64))
    return np.concatenate(pos), np.concatenate(amp), np.concatenate(which)


class SourceSignals:
    """Every source's signal, drawn forward in time and kept for the longest delay heard."""

    def __init__(self, s, n_sources: int) -> None:
        a = s.sensing
        self.kind = a.signal
        self.wavs = [load_wav(w, a.sample_rate) for w in a.wav]
        self.gens = [initial.stream(s.seed, SOURCE_STREAM, j) for j in range(n_sources)]
        self.pink = np.zeros((n_sources, 3))
        self.scale = _pink_scale()
        keep = int(math.ceil(MAX_RANGE_M / a.speed_of_sound * a.sample_rate))
        self.size = keep + a.frame_len + 2 * TAPS
        self.buf = np.zeros((n_sources, self.size))
        self.start = -self.size  #: the sample index of buf[:, 0]; the sources sound before t = 0
        self.end = -self.size
        self.advance_to(0)

    def advance_to(self, n_end: int) -> None:
        """Draw the signals up to (not including) sample ``n_end``, dropping the oldest."""
        while self.end < n_end:
            take = min(_BLOCK, n_end - self.end, self.size)
            new = np.empty((self.buf.shape[0], take))
            for j in range(new.shape[0]):
                new[j] = self._draw(j, self.end, take)
            self.buf[:, :-take] = self.buf[:, take:]
            self.buf[:, -take:] = new
            self.end += take
            self.start = self.end - self.size

    def _draw(self, j: int, n0: int, take: int) -> np.ndarray:
        if self.wavs:
            w = self.wavs[j]
            return w[np.arange(n0, n0 + take) % w.shape[0]]
        white = self.gens[j].standard_normal(take)
        if self.kind == "white":
            return white
        out = np.empty(take)
        pink_filter(white, self.pink[j], out)
        return out * self.scale


class Synthesizer:
    """The world's audio: each control period, every agent's six frames.

    ``frames(pos, tick)`` returns float32 ``(n_agents, 6, frame_len)``: the frame ending at the
    period's end time, each array centred at ``pos[a]`` (the microphones of
    :func:`soundseek.model.acoustics.mic_offsets` around it).
    """

    def __init__(self, s, sources: np.ndarray, offsets: np.ndarray) -> None:
        a = s.sensing
        self.s = s
        self.sources = np.ascontiguousarray(sources, dtype=np.float64)
        self.offsets = offsets
        self.rate = a.sample_rate
        self.n = a.frame_len
        self.dt = s.physics.steps_per_period * s.physics.ts
        self.near = s.physics.w0 / (4.0 * math.pi)
        self.fs_over_c = a.sample_rate / a.speed_of_sound
        self.sigma = math.sqrt(noise_power(s))
        self.signals = SourceSignals(s, self.sources.shape[0])
        self.virt, self.amp, self.which = room_images(s, self.sources)
        #: a room's images (up to 65 paths a source) are mixed by fast convolution, a free
        #: field's one path a source sample by sample
        self.room = bool(a.room)
        self._out = np.empty((N_MICS, self.n))
        if self.room:  # room for the longest response the signals' buffer can hold
            from scipy import fft

            size = fft.next_fast_len(self.signals.size + self.n, real=True)
            self._work = np.zeros((N_MICS, self.sources.shape[0], size), dtype=np.float32)

    def end_sample(self, tick: int) -> int:
        """The sample index at the end of period ``tick``."""
        return int(round(tick * self.dt * self.rate))

    def frame(self, p, agent: int, tick: int) -> np.ndarray:
        """Agent ``agent``'s six frames (float64, 6 × frame_len) at position p, period ``tick``."""
        n_end = self.end_sample(tick)
        sig = self.signals
        # the fractional delay's taps read up to TAPS/2 − 1 samples after the frame's last one
        # (a microphone within (TAPS/2 − 1)·c/fs ≈ 0.3 m of a source): draw them too
        sig.advance_to(n_end + TAPS // 2)
        mics = np.ascontiguousarray(self.offsets + np.asarray(p, dtype=np.float64)[None, :])
        out = self._out
        args = (sig.buf, sig.start, n_end - self.n, mics, self.virt, self.amp, self.which,
                self.near, self.fs_over_c, out)  # fmt: skip
        if self.room:
            mix_frame_fft(*args, work=self._work)
        else:
            mix_frame(*args)
        noise = initial.stream(self.s.seed, SENSOR_STREAM, agent, tick)
        return out + self.sigma * noise.standard_normal(out.shape)

    def frames(self, pos: np.ndarray, tick: int) -> np.ndarray:
        """Every agent's frames at the period's end, float32 (n_agents, 6, frame_len)."""
        return np.stack([self.frame(pos[a], a, tick) for a in range(pos.shape[0])]).astype(
            np.float32
        )

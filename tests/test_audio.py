"""Audio sensing against known geometry (issue 27): the synthesised frames carry the true delays
and the 1/d² power, the front end finds a source at a known bearing, the fast SRP-PHAT gives
pyroomacoustics' bearings, bad input is one clear error, and runs are pure functions of the
scenario and seed."""

import math

import msgspec
import numpy as np
import pytest

from soundseek.core import wire
from soundseek.core.params import Physics, Scenario, Sensing, paper_single
from soundseek.model.acoustics import mic_offsets
from soundseek.model.audio import Synthesizer, check_inputs
from soundseek.model.frontend import FrontEnd

OFFSETS = mic_offsets(0.0463)
C = 343.0
FS = 16000


def audio_scenario(**sensing) -> Scenario:
    period = math.ceil(sensing.get("frame_len", 1024) / FS * 1000)
    return Scenario(
        physics=Physics(control_period_ms=period), sensing=Sensing(mode="audio", **sensing)
    )


def synth(sources, **sensing) -> Synthesizer:
    return Synthesizer(audio_scenario(**sensing), np.asarray(sources, dtype=float), OFFSETS)


def at(d, deg):
    return [d * math.cos(math.radians(deg)), d * math.sin(math.radians(deg))]


def gcc_delay(x, y, up=32):
    """The delay of y behind x [samples], by GCC-PHAT upsampled ``up`` times."""
    n = x.shape[0]
    g = np.fft.rfft(y) * np.conj(np.fft.rfft(x))
    cc = np.fft.irfft(g / np.maximum(np.abs(g), 1e-12), n=n * up)
    lag = int(np.argmax(np.concatenate([cc[-8 * up :], cc[: 8 * up + 1]]))) - 8 * up
    return lag / up


@pytest.mark.parametrize("deg", [0.0, 37.0, 150.0, -100.0])
def test_delays_between_microphones_match_the_distances(deg):
    src = np.array([at(7.0, deg)])
    frame = synth(src, snr_db=120.0, frame_len=4096).frame([0.0, 0.0], 0, 20)
    dist = np.hypot(*(OFFSETS - src[0]).T)
    for h in range(1, 6):
        expected = (dist[h] - dist[0]) / C * FS
        assert gcc_delay(frame[0], frame[h]) == pytest.approx(expected, abs=0.06)


def test_a_source_twice_as_far_gives_a_quarter_of_the_power():
    near, far = synth([at(6.0, 20.0)], snr_db=120.0), synth([at(12.0, 20.0)], snr_db=120.0)
    p_near = np.mean([np.mean(near.frame([0, 0], 0, k) ** 2) for k in range(30)])
    p_far = np.mean([np.mean(far.frame([0, 0], 0, k) ** 2) for k in range(30)])
    assert p_near / p_far == pytest.approx(4.0, rel=0.03)
    # and the power is the ideal model's intensity W_0/(4π d²)
    assert p_near == pytest.approx(1e8 / (4 * math.pi * 36.0), rel=0.03)


def test_sensor_noise_has_the_power_the_snr_gives():
    quiet = synth([at(200.0, 0.0)], snr_db=30.0, snr_ref_m=2.0)  # the source barely heard
    frame = quiet.frame([0.0, 0.0], 0, 3)
    signal_at_ref = 1e8 / (4 * math.pi * 4.0)
    noise = np.mean(frame**2) - 1e8 / (4 * math.pi * 200.0**2)
    assert noise == pytest.approx(signal_at_ref / 1e3, rel=0.05)


@pytest.mark.parametrize("doa", ["srp-fast", "normmusic"])
def test_a_source_at_a_known_bearing_gives_that_bearing(doa):
    s = audio_scenario(doa=doa)
    front = FrontEnd(s, OFFSETS)
    errors = []
    for deg in range(-170, 180, 25):
        syn = Synthesizer(s, np.array([at(10.0, deg + 0.3)]), OFFSETS)
        est = math.degrees(front.bearing(syn.frame([0.0, 0.0], 0, 4)))
        errors.append((est - deg - 0.3 + 180.0) % 360.0 - 180.0)
    # at 12 m and 40 dB SNR at 1 m the calibration gives an RMS error of 0.36°
    # (results/audio/calibration.json); a 1° grid adds ±0.5°
    assert max(abs(e) for e in errors) <= 3.0
    assert abs(np.mean(errors)) <= 1.0


def test_fast_srp_phat_gives_pyroomacoustics_bearings():
    fast = FrontEnd(audio_scenario(doa="srp-fast", snr_db=15.0), OFFSETS)
    ref = FrontEnd(audio_scenario(doa="srp", snr_db=15.0), OFFSETS)
    rng = np.random.default_rng(5)
    for _ in range(12):
        syn = synth([at(rng.uniform(2.0, 40.0), rng.uniform(-180.0, 180.0))], snr_db=15.0)
        frame = syn.frame([0.0, 0.0], 0, int(rng.integers(0, 100)))
        assert fast.bearing(frame) == pytest.approx(ref.bearing(frame), abs=1e-9)


def test_intensities_estimate_the_ideal_model_and_the_step_points_right():
    s = audio_scenario(snr_db=60.0)
    front = FrontEnd(s, OFFSETS)
    syn = Synthesizer(s, np.array(at(5.0, 90.0), ndmin=2), OFFSETS)
    frame = syn.frame([0.0, 0.0], 0, 7)
    intens = front.intensities(frame)
    ideal = 1e8 / (4 * math.pi * np.sum((OFFSETS - at(5.0, 90.0)) ** 2, axis=1))
    assert np.allclose(intens, ideal, rtol=0.06)
    step, theta = front.explorer_measurement(frame)
    assert step > 0 and abs(math.degrees(theta) - 90.0) <= 2.0


def test_frames_are_a_pure_function_of_the_seed():
    a = synth([at(5.0, 10.0), at(20.0, -60.0)], signal="pink").frame([1.0, 2.0], 2, 9)
    b = synth([at(5.0, 10.0), at(20.0, -60.0)], signal="pink").frame([1.0, 2.0], 2, 9)
    c = synth([at(5.0, 10.0), at(20.0, -60.0)], signal="pink").frame([1.0, 2.0], 3, 9)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("room", [False, True])
@pytest.mark.parametrize("d", [0.0, 0.1, 0.28])
def test_a_microphone_near_a_source_hears_only_drawn_samples(d, room):
    """The fractional delay's taps reach TAPS/2 − 1 samples past the frame's end: within about
    0.3 m of a source the frame needs source samples after it, which must have been drawn (not
    read past the signal buffer: a formation member passing over its source in a room once read
    a non-finite sample there). The frame is the one heard with the signals drawn far ahead."""
    src = [[0.0, 0.0], at(12.0, 40.0)]
    rooms = {"room": ROOM, "rt60": 2.0} if room else {}
    a = synth(src, **rooms)
    b = synth(src, **rooms)
    b.signals.advance_to(b.end_sample(9) + 5000)
    fa, fb = a.frame([d, 0.0], 0, 9), b.frame([d, 0.0], 0, 9)
    assert np.isfinite(fa).all() and np.allclose(fa, fb, rtol=0, atol=1e-9 * np.abs(fb).max())


# ------------------------------------------------------------------ the wire
def test_audio_frames_cross_the_wire_and_bad_ones_are_refused():
    pcm = np.arange(6 * 8, dtype="<f4").tobytes()
    ok = wire.Audio(rate=FS, n=8, pcm=pcm)
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(ok), type=wire.Audio) == ok
    with pytest.raises(msgspec.ValidationError, match="not 6 x 9 float32"):
        msgspec.msgpack.decode(msgspec.msgpack.encode({"rate": FS, "n": 9, "pcm": pcm}),
                               type=wire.Audio)  # fmt: skip
    nan = np.full(48, np.nan, dtype="<f4").tobytes()
    with pytest.raises(msgspec.ValidationError, match="not finite"):
        msgspec.msgpack.decode(msgspec.msgpack.encode({"rate": FS, "n": 8, "pcm": nan}),
                               type=wire.Audio)  # fmt: skip


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "changes, message",
    [
        ({"physics__control_period_ms": 10}, r"control period \(10 ms\) is shorter than a frame"),
        ({"sensing__snr_db": 500.0}, "sensing.snr_db must be a number in"),
        ({"sensing__rt60": 20.0}, "sensing.rt60 must be a number in"),
        ({"sensing__room": (-20.0, -20.0, 20.0, 20.0)}, "smaller than the search area"),
        ({"sensing__doa": "beamformer"}, "sensing.doa must be one of"),
        ({"sensing__wav": ("a.wav",)}, "1 files for 5 sources"),
    ],
)
def test_bad_audio_scenarios_are_one_clear_error(changes, message):
    with pytest.raises(ValueError, match=message):
        audio_scenario().replace(**changes)


def _wav(path, rate=FS, channels=1):
    from scipy.io import wavfile

    x = np.random.default_rng(0).standard_normal((4000, channels)).squeeze()
    wavfile.write(path, rate, (x * 3000).astype(np.int16))
    return str(path)


def test_bad_wav_files_are_one_clear_error(tmp_path):
    s = paper_single().replace(physics__control_period_ms=64, sensing__mode="audio")
    with pytest.raises(ValueError, match="no such file"):
        check_inputs(s.replace(sensing__wav=(str(tmp_path / "none.wav"),)))
    with pytest.raises(ValueError, match="2 channels; give a mono file"):
        check_inputs(s.replace(sensing__wav=(_wav(tmp_path / "st.wav", channels=2),)))
    with pytest.raises(ValueError, match="sampled at 8000 Hz, the scenario at 16000 Hz"):
        check_inputs(s.replace(sensing__wav=(_wav(tmp_path / "r.wav", rate=8000),)))
    (tmp_path / "junk.wav").write_bytes(b"not a wav")
    with pytest.raises(ValueError, match="not a readable WAV file"):
        check_inputs(s.replace(sensing__wav=(str(tmp_path / "junk.wav"),)))
    good = s.replace(sensing__wav=(_wav(tmp_path / "ok.wav"),))
    check_inputs(good)
    syn = Synthesizer(good, np.array([[3.0, 4.0]]), OFFSETS)
    assert np.mean(syn.frame([0, 0], 0, 10) ** 2) == pytest.approx(
        1e8 / (4 * math.pi * 25), rel=0.1
    )


def test_the_cli_refuses_bad_audio_input_before_the_run_starts(tmp_path, capsys):
    from soundseek.app import cli

    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--sensing", "audio", "--bus", "memory", "--out", str(tmp_path)])
    assert exc.value.code == 2  # bad input: one line, as for a bad scenario file
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "set physics.control_period_ms (--control-period) to at least 64" in line
    assert not (tmp_path / "summary.json").exists()


def test_ideal_scenarios_serialise_as_before():
    s = Scenario()
    assert "sensing" not in s.to_dict()
    assert Scenario.from_dict(s.to_dict()) == s
    a = audio_scenario(snr_db=20.0)
    assert a.to_dict()["sensing"]["mode"] == "audio"
    assert Scenario.from_dict(a.to_dict()) == a and a.fingerprint() != s.fingerprint()


# ------------------------------------------------------------------ a reverberant room
ROOM = (-31.0, -31.0, 31.0, 31.0)


def test_a_room_adds_the_image_sources_energy_and_keeps_the_direct_bearing():
    from soundseek.model.audio import MAX_IMAGES, room_images

    s = audio_scenario(room=ROOM, rt60=2.0)
    pos, amp, which = room_images(s, np.array([at(25.0, 170.0)]))
    assert 10 < amp.shape[0] <= MAX_IMAGES and set(which) == {0}
    assert np.allclose(pos[np.argmax(amp)], at(25.0, 170.0)) and amp.max() == 1.0  # direct path
    dry = synth([at(25.0, 170.0)])
    wet = Synthesizer(s, np.array([at(25.0, 170.0)]), OFFSETS)
    p_dry = np.mean([np.mean(dry.frame([0, 0], 0, k) ** 2) for k in range(8)])
    p_wet = np.mean([np.mean(wet.frame([0, 0], 0, k) ** 2) for k in range(8)])
    assert p_wet > 1.2 * p_dry
    front = FrontEnd(s, OFFSETS)
    near = Synthesizer(s, np.array([at(3.0, 40.0)]), OFFSETS)
    assert math.degrees(front.bearing(near.frame([0, 0], 0, 3))) == pytest.approx(40.0, abs=3.0)


@pytest.mark.parametrize("where", [(0.0, 0.0), (28.5, -29.0), (-12.0, 7.0), (4.0, 4.1)])
def test_a_room_mixed_by_fast_convolution_is_the_direct_mix(where):
    """A room's frames come by FFT in single precision (``mix_frame_fft``); they are the
    sample-by-sample mix's (``mix_frame``) to float32's rounding, at the room's centre, in a
    corner, anywhere, and 0.1 m from a source (taps reaching past the frame's end)."""
    from soundseek.model.audio import TAPS, mix_frame, mix_frame_fft

    syn = synth([at(25.0, 170.0), at(12.0, -35.0), [4.0, 4.0]], room=ROOM, rt60=2.0)
    for tick in (3, 40):
        n_end = syn.end_sample(tick)
        syn.signals.advance_to(n_end + TAPS // 2)
        sig = syn.signals
        mics = np.ascontiguousarray(OFFSETS + np.array(where))
        direct, fast = np.empty((6, syn.n)), np.empty((6, syn.n))
        for mix, out in ((mix_frame, direct), (mix_frame_fft, fast)):
            mix(sig.buf, sig.start, n_end - syn.n, mics, syn.virt, syn.amp, syn.which,
                syn.near, syn.fs_over_c, out)  # fmt: skip
        peak = np.abs(direct).max()
        assert peak > 0 and np.abs(fast - direct).max() <= 2e-6 * peak  # float32: eps 6e-8


def test_a_room_too_large_for_its_rt60_is_one_clear_error():
    s = audio_scenario(room=ROOM, rt60=0.5)
    with pytest.raises(ValueError, match="too short for a 62 x 62 m room"):
        check_inputs(s)

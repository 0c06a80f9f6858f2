"""Scenario parameters: frozen dataclasses whose defaults are the paper's values and SPEC.md's choices.

A run is a pure function of a :class:`Scenario` and its seed. Scenarios serialise to plain dicts
(JSON/TOML) so that every process of a distributed run gets exactly the same numbers; the
kernels read them as one named record, packed by :func:`kernel_params`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from soundseek.core.declared import FINITE, InputError, convert, decode, fail
from soundseek.core.declared import toml_loads as toml_loads  # (scenario files: TOML)

SINGLE = "single"
MULTI = "multi"
SAMPLERS = ("wrapped-normal", "von-mises")
IDEAL = "ideal"
AUDIO = "audio"
SENSINGS = (IDEAL, AUDIO)  #: the paper's idealised readings, or microphones that hear
SIGNALS = ("white", "pink")  #: what a source emits when no WAV file is given
#: SRP-PHAT vectorised here (checked against pyroomacoustics'), pyroomacoustics.doa's SRP-PHAT
#: and NormMUSIC
DOA_ALGORITHMS = ("srp-fast", "srp", "normmusic")


@dataclass(frozen=True)
class Physics:
    """The simulated world: discretisation, sources, microphones."""

    ts: float = 1e-3  #: physics step T_s [s] (forward Euler)
    w0: float = 1e8  #: source emission power W_0 [W]
    mic_radius: float = 0.0463  #: radius r of the 6-mic circular array [m] (paper silent)
    control_period_ms: int = 10  #: control period; a multiple of T_s (1 = paper's exact loop)

    @property
    def steps_per_period(self) -> int:
        return int(round(self.control_period_ms * 1e-3 / self.ts))


@dataclass(frozen=True)
class Estimation:
    """Measurement noise (paper eq. 4) and the listening→movement thresholds."""

    sigma_d2: float = 0.01  #: step-length measurement variance σ_d² [m²]
    k_theta: float = 100.0  #: DoA concentration k_θ
    doa_noise: str = (
        "wrapped-normal"  #: DoA sampler: 'wrapped-normal' (paper preset) or 'von-mises'
    )
    p_thresh: float = 1e-4  #: P_thresh: step variance to reach before moving
    k_thresh: float = 1e-4  #: K_thresh: bound on 1/K before moving


@dataclass(frozen=True)
class Control:
    """Reference speed and PD / bearing-formation gains."""

    c: float = 0.2  #: reference speed c [m/s]
    kp: float = 10.0  #: K_p (leaders, explorers)
    kd: float = 10.0  #: K_d
    kp_f: float = 10.0  #: k_p (bearing followers)
    kd_f: float = 10.0  #: k_d
    brake_gain: float = 10.0  #: the world's failsafe: u = -brake_gain * v for a silent agent


@dataclass(frozen=True)
class Actuator:
    """What a body's drive can do, and how long the world acts on a command (docs/parameters.md
    gives the sources). At the paper's defaults no limit binds."""

    max_speed: float = 1.0  #: top speed |v| [m/s] (Clearpath Husky's datasheet)
    max_accel: float = 3.0  #: |u| bound [m/s²] (Husky's diff-drive controller limit)
    max_command_age_ms: float = 100.0  #: a command older than this (since its sense) brakes


@dataclass(frozen=True)
class SingleSource:
    """Scenario 1: a bearing-rigid square of four agents seeks one source."""

    target: tuple = (30.0, 40.0)  #: p_T [m]
    starts: tuple = ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))  #: p_1..p_4 at t = 0
    alpha: float = 1e6  #: step scaling α
    leaders: tuple = (0, 2)  #: agents 0 and 2 (the paper, counting from 1, says 1 and 3)
    ball: float = 0.05  #: convergence radius [m]
    dwell: float = 60.0  #: the run ends after this long inside the ball [s]
    time_limit: float = 2e4  #: ... or at this sim time ("not converged") [s]


@dataclass(frozen=True)
class MultiSource:
    """Scenario 2: independent explorers share explored areas while seeking many sources."""

    n_agents: int = 4
    n_targets: int = 5
    start_half_side: float = 30.0  #: agents start on the 60 m square's perimeter (corners for 4)
    target_half_side: float = 25.0  #: targets uniform in the 50 m square
    beta: float = 4.0 * math.sqrt(1e13)  #: step scaling β
    kv: float = 0.9  #: virtual-velocity decay k_v
    kr: float = 1.2  #: explored-area growth k_r
    kr_prime: float = 1.1  #: escape scaling k_r'
    r0: float = 3.1  #: new explored area radius r_0 [m]
    mu_s_thresh: float = 0.1  #: detection when μ_s ≤ this [m] (paper silent)
    gamma: float = 1.0  #: γ [s] in ‖p − p_meas‖ ≥ γ‖v̄‖
    r_tt: float = 1.5  #: a target is located if within r_tt of a detection [m]
    duration: float = 1000.0  #: run length [s]
    targets: tuple | None = None  #: explicit target positions; None = drawn from the seed
    max_areas: int = 4096  #: capacity of the explored-area replica
    #: an extension beyond the paper, off by default: a moving explorer that enters an area
    #: another explorer created (in its replica) turns out of it (docs/robustness.md)
    avoid_explored: bool = False


@dataclass(frozen=True)
class Sensing:
    """What an agent's microphones give: the paper's ideal intensities and noisy DoA, or audio.

    With ``mode = "audio"`` the world synthesises every agent's six microphone frames (each
    source a seeded noise signal or a WAV file, true fractional delays, spherical attenuation,
    sensor noise) and the agent estimates the DoA and the intensities from them
    (:mod:`soundseek.model.audio`, :mod:`soundseek.model.frontend`).
    """

    mode: str = IDEAL  #: 'ideal' (the paper's model, the default) or 'audio'
    sample_rate: int = 16000  #: [Hz]
    frame_len: int = 1024  #: samples per frame; one frame (one DoA estimate) per control period
    signal: str = "white"  #: 'white' or 'pink' seeded noise per source
    wav: tuple = ()  #: one mono WAV file per source at sample_rate (overrides ``signal``)
    snr_db: float = 40.0  #: sensor SNR [dB] for one source heard at ``snr_ref_m``
    snr_ref_m: float = 1.0  #: the distance at which ``snr_db`` holds [m] (a fixed noise floor)
    speed_of_sound: float = 343.0  #: [m/s]
    doa: str = "srp-fast"  #: DoA algorithm: 'srp-fast', 'srp' (SRP-PHAT) or 'normmusic'
    nfft: int = 256  #: STFT length of the DoA front end (frame_len / nfft snapshots)
    fmin: float = 300.0  #: band of the DoA front end [Hz] ...
    fmax: float = 3500.0  #: ... (below the array's spatial aliasing, c / (2 r))
    grid_deg: float = 1.0  #: DoA search grid [deg]
    room: tuple = ()  #: () anechoic, or (x_min, y_min, x_max, y_max) of a shoebox room [m]
    rt60: float = 2.0  #: reverberation time of the room [s] (Sabine: a 62 m room needs ≥ 1.8 s)

    @property
    def audio(self) -> bool:
        return self.mode == AUDIO


@dataclass(frozen=True)
class Scenario:
    kind: str = MULTI
    seed: int = 0
    physics: Physics = field(default_factory=Physics)
    estimation: Estimation = field(default_factory=Estimation)
    control: Control = field(default_factory=Control)
    single: SingleSource = field(default_factory=SingleSource)
    multi: MultiSource = field(default_factory=MultiSource)
    actuator: Actuator = field(default_factory=Actuator)
    sensing: Sensing = field(default_factory=Sensing)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def n_agents(self) -> int:
        return 4 if self.kind == SINGLE else self.multi.n_agents

    @property
    def end_time(self) -> float:
        return self.single.time_limit if self.kind == SINGLE else self.multi.duration

    def replace(self, **sections) -> Scenario:
        """A copy with whole sections or top-level fields replaced; ``section__field=v`` too."""
        top, nested = {}, {}
        for key, value in sections.items():
            if "__" in key:
                sec, name = key.split("__", 1)
                nested.setdefault(sec, {})[name] = value
            else:
                top[key] = value
        for sec, changes in nested.items():
            top[sec] = dataclasses.replace(top.get(sec, getattr(self, sec)), **changes)
        return dataclasses.replace(self, **top)

    def to_dict(self) -> dict:
        """The scenario as plain data; the default (ideal) sensing and the paper's moving rule
        are left out, so such a scenario reads, and fingerprints, as it did before audio
        sensing and ``multi.avoid_explored`` existed."""
        d = _plain(dataclasses.asdict(self))
        if self.sensing == Sensing():
            del d["sensing"]
        if not self.multi.avoid_explored:  # (so is the paper's moving rule)
            del d["multi"]["avoid_explored"]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def fingerprint(self) -> str:
        """16 hex digits that differ when two processes were given different scenarios."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, data: dict, source: str = "") -> Scenario:
        """A scenario from a parsed document (``source`` names it in errors); any problem with it
        is an :class:`~soundseek.core.declared.InputError` (a ValueError)."""
        if not isinstance(data, dict):
            raise InputError(f"{source or 'a scenario'} must be a table, not {type(data).__name__}")
        return from_file(convert(data, ScenarioFile, source=source), source)


def end_tick(s: Scenario) -> int:
    """The tick at which the run ends (its duration or time limit over the control period)."""
    return int(round(s.end_time / (s.physics.steps_per_period * s.physics.ts)))


def log_every(s: Scenario) -> int:
    """Ticks between world-state snapshots (100 ms of sim time)."""
    return max(1, int(round(0.1 / (s.physics.steps_per_period * s.physics.ts))))


#: the scenario's numbers as the kernels read them (one record: :func:`kernel_params`)
KERNEL_PARAMS = np.dtype(
    [
        (name, np.float64)
        for name in (
            "sigma",
            "sigma2",
            "k_theta",
            "p_thresh",
            "k_thresh",  # σ_d, σ_d², k_θ, P_thresh, K_thresh
            "c",
            "kp",
            "kd",
            "kp_f",
            "kd_f",  # reference speed, PD, bearing gains
            "alpha",
            "ball",
            "dwell",  # scenario 1
            "beta",
            "gamma",
            "kv",
            "kr",
            "kr_prime",
            "r0",
            "mu_s_thresh",
            "avoid",  # scenario 2 (avoid: 1.0 with multi.avoid_explored)
            "ts",
            "dt",
            "w0",
        )  # T_s, control period, W_0
    ]
    + [("spp", np.int64)],
    align=True,
)  # physics steps per period


def kernel_params(s: Scenario) -> np.ndarray:
    """The kernels' parameters of a scenario: a one-element array of :data:`KERNEL_PARAMS`, each
    field filled by its name (a field left out or misspelt is an error, not a shifted value)."""
    e, c, one, m, ph = s.estimation, s.control, s.single, s.multi, s.physics
    values = dict(
        sigma=math.sqrt(e.sigma_d2),
        sigma2=e.sigma_d2,
        k_theta=e.k_theta,
        p_thresh=e.p_thresh,
        k_thresh=e.k_thresh,
        c=c.c,
        kp=c.kp,
        kd=c.kd,
        kp_f=c.kp_f,
        kd_f=c.kd_f,
        alpha=one.alpha,
        ball=one.ball,
        dwell=one.dwell,
        beta=m.beta,
        gamma=m.gamma,
        kv=m.kv,
        kr=m.kr,
        kr_prime=m.kr_prime,
        r0=m.r0,
        mu_s_thresh=m.mu_s_thresh,
        avoid=1.0 if m.avoid_explored else 0.0,
        ts=ph.ts,
        dt=ph.steps_per_period * ph.ts,
        w0=ph.w0,
        spp=ph.steps_per_period,
    )
    if values.keys() != set(KERNEL_PARAMS.names):
        raise KeyError(f"kernel_params: fields {sorted(values.keys() ^ set(KERNEL_PARAMS.names))}")
    prm = np.zeros(1, dtype=KERNEL_PARAMS)
    for name, value in values.items():
        prm[name] = value
    return prm


# ------------------------------------------------------------------ the scenario file, declared
#: a number > 0 that is finite; a finite number; a pair of coordinates [m]
Positive = Annotated[float, msgspec.Meta(gt=0, le=FINITE)]
Finite = Annotated[float, msgspec.Meta(ge=-FINITE, le=FINITE)]
Point = Annotated[tuple[Finite, Finite], msgspec.Meta(description="[x, y] in metres")]


def _range(lo, hi, kind=float, description=None):
    return Annotated[kind, msgspec.Meta(ge=lo, le=hi, description=description)]


class _File(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A table of a scenario file: unknown keys are refused, absent ones take the defaults."""


class PhysicsFile(_File):
    """[physics]: the discretisation, the sources' power, the microphones."""

    ts: Positive = Physics.ts
    w0: Positive = Physics.w0
    mic_radius: Positive = Physics.mic_radius
    control_period_ms: Annotated[int, msgspec.Meta(ge=1)] = Physics.control_period_ms


class EstimationFile(_File):
    """[estimation]: measurement noise (eq. 4) and the listening→movement thresholds."""

    sigma_d2: Positive = Estimation.sigma_d2
    k_theta: Positive = Estimation.k_theta
    doa_noise: Literal[SAMPLERS] = Estimation.doa_noise
    p_thresh: Positive = Estimation.p_thresh
    k_thresh: Positive = Estimation.k_thresh


class ControlFile(_File):
    """[control]: reference speed, PD and bearing gains, the failsafe's brake."""

    c: Positive = Control.c
    kp: Positive = Control.kp
    kd: Positive = Control.kd
    kp_f: Positive = Control.kp_f
    kd_f: Positive = Control.kd_f
    brake_gain: Positive = Control.brake_gain


class ActuatorFile(_File):
    """[actuator]: what a body's drive can do, and how long a command is acted on."""

    max_speed: Positive = Actuator.max_speed
    max_accel: Positive = Actuator.max_accel
    max_command_age_ms: Positive = Actuator.max_command_age_ms


class SingleFile(_File):
    """[single]: scenario 1, a bearing-rigid square of four agents seeks one source."""

    target: Point = SingleSource.target
    starts: tuple[Point, Point, Point, Point] = SingleSource.starts
    alpha: Positive = SingleSource.alpha
    leaders: tuple[int, int] = SingleSource.leaders
    ball: Positive = SingleSource.ball
    dwell: Positive = SingleSource.dwell
    time_limit: Positive = SingleSource.time_limit


class MultiFile(_File):
    """[multi]: scenario 2, independent explorers share explored areas."""

    n_agents: _range(1, 1024, int) = MultiSource.n_agents
    n_targets: _range(
        1,
        1000,
        int,
        "with no source every microphone hears silence, and the step length 1/I is undefined",
    ) = MultiSource.n_targets
    start_half_side: Positive = MultiSource.start_half_side
    target_half_side: Positive = MultiSource.target_half_side
    beta: Positive = MultiSource.beta
    kv: Annotated[float, msgspec.Meta(gt=0, lt=1)] = MultiSource.kv
    kr: Positive = MultiSource.kr
    kr_prime: Positive = MultiSource.kr_prime
    r0: Positive = MultiSource.r0
    mu_s_thresh: Positive = MultiSource.mu_s_thresh
    gamma: Positive = MultiSource.gamma
    r_tt: Positive = MultiSource.r_tt
    duration: Positive = MultiSource.duration
    targets: tuple[Point, ...] | None = MultiSource.targets
    max_areas: Annotated[int, msgspec.Meta(ge=16)] = MultiSource.max_areas
    avoid_explored: Annotated[
        bool,
        msgspec.Meta(
            description="an extension beyond the paper (off by default): while moving, an "
            "explorer that enters an area another explorer created turns out of it"
        ),
    ] = MultiSource.avoid_explored


class SensingFile(_File):
    """[sensing]: the paper's ideal readings, or microphones that hear (docs/audio.md)."""

    mode: Literal[SENSINGS] = Sensing.mode
    sample_rate: _range(4000, 192000, int) = Sensing.sample_rate
    frame_len: _range(64, 16384, int) = Sensing.frame_len
    signal: Literal[SIGNALS] = Sensing.signal
    wav: tuple[Annotated[str, msgspec.Meta(min_length=1)], ...] = Sensing.wav
    snr_db: _range(-20.0, 120.0) = Sensing.snr_db
    snr_ref_m: _range(0.01, 1000.0) = Sensing.snr_ref_m
    speed_of_sound: _range(100.0, 2000.0) = Sensing.speed_of_sound
    doa: Literal[DOA_ALGORITHMS] = Sensing.doa
    nfft: _range(16, 16384, int) = Sensing.nfft
    fmin: _range(1.0, FINITE) = Sensing.fmin
    fmax: _range(1.0, FINITE) = Sensing.fmax
    grid_deg: _range(0.05, 30.0) = Sensing.grid_deg
    room: tuple[Finite, ...] = Sensing.room
    rt60: _range(0.05, 10.0) = Sensing.rt60


class ScenarioFile(_File):
    """A soundseek scenario (``--scenario-file``, a plan's ``scenario``): every key optional,
    the paper's values by default (docs/parameters.md)."""

    kind: Literal[SINGLE, MULTI] = MULTI
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0
    physics: PhysicsFile = PhysicsFile()
    estimation: EstimationFile = EstimationFile()
    control: ControlFile = ControlFile()
    single: SingleFile = SingleFile()
    multi: MultiFile = MultiFile()
    actuator: ActuatorFile = ActuatorFile()
    sensing: SensingFile = SensingFile()


_SECTIONS = {
    "physics": Physics,
    "estimation": Estimation,
    "control": Control,
    "single": SingleSource,
    "multi": MultiSource,
    "actuator": Actuator,
    "sensing": Sensing,
}


def from_file(doc: ScenarioFile, source: str = "") -> Scenario:
    """The :class:`Scenario` of a decoded scenario file (its cross-field rules checked)."""
    sections = {
        name: sub(**msgspec.structs.asdict(getattr(doc, name))) for name, sub in _SECTIONS.items()
    }
    try:
        return Scenario(kind=doc.kind, seed=doc.seed, **sections)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") if source else exc from None


def load_scenario(path, kind: str | None = None) -> Scenario:
    """The scenario in the file ``path`` (TOML, or JSON for a ``.json`` name), with ``kind`` in
    place of the file's own when given; any problem is an InputError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"scenario file not found: {path}")
    fmt = "json" if p.suffix == ".json" else "toml"
    doc = decode(p.read_bytes(), ScenarioFile, source=str(path), fmt=fmt)
    if kind is not None:
        doc = msgspec.structs.replace(doc, kind=kind)
    return from_file(doc, str(path))


def validate(s: Scenario, source: str = "") -> None:
    """Raise InputError (a ValueError) with a clear message for a scenario no run can use: the
    declaration's types and bounds (:class:`ScenarioFile`), then :func:`check`."""
    convert(s, ScenarioFile, source=source, from_attributes=True)
    check(s, source)


def check(s: Scenario, source: str = "") -> None:
    """The scenario's cross-field rules (its values are already of the declared types)."""
    p, m, g = s.physics, s.multi, s.single
    if abs(p.steps_per_period * p.ts - p.control_period_ms * 1e-3) > 1e-12:
        raise fail(
            source,
            "physics.control_period_ms",
            "the control period must be a whole number of physics steps",
        )
    if m.targets is not None and len(m.targets) != m.n_targets:
        raise fail(source, "multi.targets", "must list exactly multi.n_targets positions")
    if sorted(g.leaders) != [0, 2]:
        raise fail(source, "single.leaders", "must be (0, 2): agents 0 and 2 lead the square")
    check_sensing(s, source)


def check_sensing(s: Scenario, source: str = "") -> None:
    """What the [sensing] section asks of itself and of the rest of the scenario (a control
    period that holds a frame, a room that holds the search area)."""
    a = s.sensing
    if a.frame_len < a.nfft:
        raise fail(
            source, "sensing.frame_len", "must hold at least one STFT of sensing.nfft samples"
        )
    nyquist = a.sample_rate / 2.0
    if not a.fmin <= nyquist:
        raise fail(source, "sensing.fmin", f"must be a number in [1, {nyquist:g}], got {a.fmin}")
    if not a.fmin <= a.fmax <= nyquist:
        raise fail(
            source,
            "sensing.fmax",
            f"must be a number in [{a.fmin:g}, {nyquist:g}] (sensing.fmin to half the sample "
            f"rate), got {a.fmax}",
        )
    n_sources = 1 if s.kind == SINGLE else s.multi.n_targets
    if a.wav and len(a.wav) != n_sources:
        raise fail(
            source,
            "sensing.wav",
            f"lists {len(a.wav)} files for {n_sources} sources: give one per source",
        )
    if a.room:
        _check_room(s, a.room, source)
    if not a.audio:
        return
    frame_s = a.frame_len / a.sample_rate
    period_s = s.physics.steps_per_period * s.physics.ts
    if period_s + 1e-12 < frame_s:
        need = math.ceil(frame_s * 1e3)
        raise fail(
            source,
            "physics.control_period_ms",
            f"audio sensing: the control period ({period_s * 1e3:g} ms) is shorter than a frame "
            f"({a.frame_len} samples at {a.sample_rate} Hz = {frame_s * 1e3:g} ms): set "
            f"physics.control_period_ms (--control-period) to at least {need}",
        )


def _check_room(s: Scenario, room, source: str) -> None:
    if len(room) != 4:
        raise fail(source, "sensing.room", "must be [x_min, y_min, x_max, y_max] in metres")
    x0, y0, x1, y1 = room
    if s.kind == SINGLE:
        pts = list(s.single.starts) + [s.single.target]
    else:
        h = max(s.multi.start_half_side, s.multi.target_half_side)
        pts = [(-h, -h), (h, h)]
        pts += list(s.multi.targets or ())
    margin = s.physics.mic_radius
    lo_x = min(p[0] for p in pts) - margin
    lo_y = min(p[1] for p in pts) - margin
    hi_x = max(p[0] for p in pts) + margin
    hi_y = max(p[1] for p in pts) + margin
    if not (x0 < lo_x and y0 < lo_y and x1 > hi_x and y1 > hi_y):
        raise fail(
            source,
            "sensing.room",
            f"{list(room)} is smaller than the search area "
            f"[{lo_x:g}, {lo_y:g}, {hi_x:g}, {hi_y:g}]: the room must hold every start, "
            "source and microphone",
        )


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def command_age_ticks(s: Scenario) -> int:
    """The most control periods a command is applied after the sense it answered (at least 0:
    the period right after it)."""
    dt_ms = s.physics.steps_per_period * s.physics.ts * 1e3
    return max(0, int(math.floor(s.actuator.max_command_age_ms / dt_ms + 1e-9)))


def paper_single(
    sigma_d2: float = 0.01,
    k_theta: float = 100.0,
    seed: int = 0,
    doa_noise: str = "wrapped-normal",
    time_limit: float = 2e4,
) -> Scenario:
    """The paper's single-source setup (Table 1 cell), at its exact 1 ms control loop."""
    return Scenario(
        kind=SINGLE,
        seed=seed,
        physics=Physics(control_period_ms=1),
        estimation=Estimation(sigma_d2=sigma_d2, k_theta=k_theta, doa_noise=doa_noise),
        single=SingleSource(time_limit=time_limit),
    )


def paper_multi(n_targets: int = 5, seed: int = 0) -> Scenario:
    """The paper's multi-source setup (Table 2 row), at its exact 1 ms control loop."""
    return Scenario(
        kind=MULTI,
        seed=seed,
        physics=Physics(control_period_ms=1),
        multi=MultiSource(n_targets=n_targets),
    )

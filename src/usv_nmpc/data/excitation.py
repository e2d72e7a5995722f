"""Event-based thrust excitation for system identification (thesis 4.2).

The command timeline is a shuffled sequence of *events*: sinusoids, chirps, constant thrusts and
breaks (zero thrust), each with its own randomly drawn parameters and duration, played at
Ts = 0.1 s and clipped to the boat's thrust range (the Heron's: Table 4.1). Everything is drawn from one
``np.random.Generator(seed)``, so the same seed gives the same thrusts.

A sinusoid or chirp drives the two thrusters with the same waveform shifted by ``phase``:
phase 0 is common-mode thrust (surge), phase pi is differential thrust (yaw rate, and through
the Coriolis term sway), anything between mixes both. Separate left/right biases add a steady
turn under the oscillation.

`ExcitationConfig.for_limits(plant_limits(plant))` scales every thrust-valued range to another
boat's thrust bounds; on the Heron's bounds it is the default configuration, number for number.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Union

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS



def _n_samples(duration: float, ts: float = TS) -> int:
    return int(round(duration / ts))


@dataclass(frozen=True)
class Sinusoid:
    """F_i(t) = bias_i + amplitude * sin(2 pi f t + phase_i), phase_left = 0, phase_right = phase."""

    frequency: float  # [Hz]
    bias: tuple[float, float]  # (left, right) [N]
    amplitude: float  # [N]
    phase: float  # right minus left [rad]; 0 common-mode, pi differential
    duration: float  # [s]
    kind: str = field(default="sinusoid", init=False)

    def play(self, ts: float = TS) -> np.ndarray:
        t = np.arange(_n_samples(self.duration, ts)) * ts
        arg = 2.0 * np.pi * self.frequency * t
        return np.column_stack([self.bias[0] + self.amplitude * np.sin(arg),
                                self.bias[1] + self.amplitude * np.sin(arg + self.phase)])


@dataclass(frozen=True)
class Chirp:
    """Linear chirp from f_start to f_end over the event, same left/right structure as Sinusoid."""

    f_start: float  # [Hz]
    f_end: float  # [Hz]
    duration: float  # [s]
    amplitude: float  # [N]
    bias: tuple[float, float]  # (left, right) [N]
    phase: float  # right minus left [rad]
    kind: str = field(default="chirp", init=False)

    def play(self, ts: float = TS) -> np.ndarray:
        t = np.arange(_n_samples(self.duration, ts)) * ts
        rate = (self.f_end - self.f_start) / max(self.duration, ts)
        arg = 2.0 * np.pi * (self.f_start * t + 0.5 * rate * t**2)
        return np.column_stack([self.bias[0] + self.amplitude * np.sin(arg),
                                self.bias[1] + self.amplitude * np.sin(arg + self.phase)])


@dataclass(frozen=True)
class Constant:
    """Fixed thrusts: steady-state segments."""

    F_left: float  # [N]
    F_right: float  # [N]
    duration: float  # [s]
    kind: str = field(default="constant", init=False)

    def play(self, ts: float = TS) -> np.ndarray:
        return np.tile([self.F_left, self.F_right], (_n_samples(self.duration, ts), 1)).astype(float)


@dataclass(frozen=True)
class Break:
    """Zero thrust on both thrusters: coasting, the velocities decay towards zero."""

    duration: float  # [s]
    kind: str = field(default="break", init=False)

    def play(self, ts: float = TS) -> np.ndarray:
        return np.zeros((_n_samples(self.duration, ts), 2))


Event = Union[Sinusoid, Chirp, Constant, Break]
EVENT_TYPES = {"sinusoid": Sinusoid, "chirp": Chirp, "constant": Constant, "break": Break}


def event_to_dict(ev: Event) -> dict:
    d = asdict(ev)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def event_from_dict(d: dict) -> Event:
    d = dict(d)
    cls = EVENT_TYPES[d.pop("kind")]
    if "bias" in d:
        d["bias"] = tuple(d["bias"])
    return cls(**d)


@dataclass(frozen=True)
class ExcitationConfig:
    """Parameter ranges of the event library; every range is (low, high), drawn uniformly.

    Thrusts stay inside Table 4.1 [-19.88, 33.6] N (everything is clipped there at the end).
    The ranges are ours (the thesis names the families, not their numbers); they are chosen so
    that one 764.1 s record reaches the Table 4.4 operating range: full ahead and full astern
    (u -> +2.7 / -1.8 m/s), full differential both ways (|r| -> 1.5 rad/s), near-zero thrust, and
    everything between, with common-mode and differential thrust mixed.
    """

    ts: float = TS  # playback period [s], thesis 4.2
    thrust_min: float = THRUST_MIN  # [N], Table 4.1 at command -1
    thrust_max: float = THRUST_MAX  # [N], Table 4.1 at command +1
    # Relative frequency of each family in the library (by event count). Breaks are frequent:
    # thesis 4.2 inserts "many break events" so coasting to rest is well represented.
    weights: tuple[float, float, float, float] = (0.25, 0.20, 0.30, 0.25)  # sinusoid, chirp, constant, break
    # Sinusoids: periods from 2 s (faster than the ~1 s surge / ~0.5 s yaw time constants
    # only attenuates) up to 50 s (quasi-steady sweeps).
    sin_frequency: tuple[float, float] = (0.02, 0.5)  # [Hz]
    sin_duration: tuple[float, float] = (5.0, 20.0)  # [s]
    # Chirps sweep further up, to 1 Hz, where thruster lag and latency show up in the yaw rate.
    chirp_frequency: tuple[float, float] = (0.02, 1.0)  # [Hz], f_start and f_end drawn from here
    chirp_duration: tuple[float, float] = (8.0, 20.0)  # [s]
    # Waveforms: the amplitude is drawn first, then the centre (bias) inside the band that keeps
    # bias +- amplitude within the thrust range, so sinusoids are not clipped flat. The common part
    # of the bias spans the band; a differential part (half of right minus left) is added with
    # probability p_bias_differential, giving a steady turn under the oscillation.
    amplitude: tuple[float, float] = (2.0, 25.0)  # [N]; 25 N is close to the half-range 26.74 N
    bias_common: tuple[float, float] = (THRUST_MIN, THRUST_MAX)  # [N], intersected with the band
    bias_differential: tuple[float, float] = (-15.0, 15.0)  # [N], shrunk to fit the band
    p_bias_differential: float = 0.5
    # Left/right phase: common-mode (0), differential (pi) or anything, each with equal probability.
    phase_modes: tuple[str, ...] = ("common", "differential", "mixed")
    # Constant thrusts: a corner of the operating range with probability p_corner (full ahead,
    # full astern, full turn left/right, near zero), otherwise both thrusts uniform in range.
    const_duration: tuple[float, float] = (3.0, 12.0)  # [s]; >= 3 s reaches steady state (tau ~ 1 s)
    p_corner: float = 0.35
    near_zero: float = 3.0  # [N], |F| bound of the near-zero corner
    break_duration: tuple[float, float] = (3.0, 10.0)  # [s]; coasting to near rest takes ~5 s
    # Always put one event of each extreme corner into the library so any long record covers
    # Table 4.4 (the shuffle still places them at random).
    include_corners: bool = True

    def __post_init__(self):
        if not self.thrust_min < self.thrust_max:
            raise ValueError(f"thrust_min {self.thrust_min} must be below thrust_max {self.thrust_max}")
        if len(self.weights) != 4 or min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"weights must be 4 non-negative numbers (sinusoid, chirp, constant, break) "
                             f"with a positive sum, got {self.weights}")
        for name in ("sin_frequency", "sin_duration", "chirp_frequency", "chirp_duration", "bias_common",
                     "bias_differential", "amplitude", "const_duration", "break_duration"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"ExcitationConfig.{name}: low {lo} > high {hi}")
        for name in ("sin_duration", "chirp_duration", "const_duration", "break_duration"):
            if getattr(self, name)[0] < self.ts:
                raise ValueError(f"ExcitationConfig.{name}: durations must be at least Ts = {self.ts} s")
        bad = set(self.phase_modes) - {"common", "differential", "mixed"}
        if not self.phase_modes or bad:
            raise ValueError(f"phase_modes must be a non-empty subset of common/differential/mixed, got "
                             f"{self.phase_modes}")

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def for_limits(cls, limits, **overrides) -> "ExcitationConfig":
        """The default library scaled to a boat's thrust bounds (a PlantLimits; None = the Heron's).

        The range both thrusters can make (the intersection of their bounds) replaces Table 4.1's;
        amplitudes, differential biases and the near-zero band scale with its width, so a boat with
        twice the Heron's thrust range is excited with twice the amplitudes. The Heron gets the
        defaults unchanged (scale exactly 1).
        """
        if limits is None:
            return cls(**overrides)
        lo = float(max(limits.F_left[0], limits.F_right[0]))
        hi = float(min(limits.F_left[1], limits.F_right[1]))
        if not lo < hi:
            raise ValueError(f"{limits.name}: the thrusters' ranges {limits.F_left} and {limits.F_right} N do "
                             "not overlap; common-mode excitation needs a range both can make")
        base = cls()
        k = (hi - lo) / (base.thrust_max - base.thrust_min)
        scaled = dict(thrust_min=lo, thrust_max=hi, bias_common=(lo, hi),
                      amplitude=(base.amplitude[0] * k, base.amplitude[1] * k),
                      bias_differential=(base.bias_differential[0] * k, base.bias_differential[1] * k),
                      near_zero=base.near_zero * k)
        scaled.update(overrides)
        return cls(**scaled)

    @classmethod
    def from_dict(cls, d: dict) -> "ExcitationConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


def _uniform(rng: np.random.Generator, lohi) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def _duration(rng: np.random.Generator, lohi, ts: float) -> float:
    # A whole number of samples, so event start times fall on the Ts grid.
    return round(max(1, _n_samples(_uniform(rng, lohi), ts)) * ts, 10)


def _bias(rng: np.random.Generator, cfg: ExcitationConfig, amplitude: float) -> tuple[float, float]:
    """(left, right) centres with centre +- amplitude inside the thrust range on both thrusters."""
    lo = max(cfg.thrust_min + amplitude, cfg.bias_common[0])
    hi = min(cfg.thrust_max - amplitude, cfg.bias_common[1])
    if lo > hi:  # amplitude larger than the half-range: centre the waveform, the clip trims the peaks
        lo = hi = 0.5 * (cfg.thrust_min + cfg.thrust_max)
    common = _uniform(rng, (lo, hi))
    diff = 0.0
    if rng.random() < cfg.p_bias_differential:
        room = min(common - lo, hi - common)
        d_lo, d_hi = max(cfg.bias_differential[0], -room), min(cfg.bias_differential[1], room)
        diff = _uniform(rng, (d_lo, d_hi)) if d_lo < d_hi else 0.0
    return (common - diff, common + diff)


def _phase(rng: np.random.Generator, cfg: ExcitationConfig) -> float:
    mode = cfg.phase_modes[int(rng.integers(len(cfg.phase_modes)))]
    if mode == "common":
        return 0.0
    if mode == "differential":
        return math.pi
    return _uniform(rng, (0.0, 2.0 * math.pi))


def _corners(cfg: ExcitationConfig) -> tuple[tuple[float, float], ...]:
    """Full ahead, full astern, full turn left, full turn right at the configured thrust bounds.

    On the Heron these reach the Table 4.4 surge limits; the yaw moment is (b/2)(F_right - F_left)
    (heron.md), so right > left turns counter-clockwise (r > 0).
    """
    lo, hi = cfg.thrust_min, cfg.thrust_max
    return ((hi, hi), (lo, lo), (lo, hi), (hi, lo))


def _draw_event(rng: np.random.Generator, cfg: ExcitationConfig) -> Event:
    w = np.asarray(cfg.weights, float)
    family = int(rng.choice(4, p=w / w.sum()))
    ts = cfg.ts
    if family == 0:
        amp = _uniform(rng, cfg.amplitude)
        return Sinusoid(frequency=_uniform(rng, cfg.sin_frequency), bias=_bias(rng, cfg, amp),
                        amplitude=amp, phase=_phase(rng, cfg), duration=_duration(rng, cfg.sin_duration, ts))
    if family == 1:
        amp = _uniform(rng, cfg.amplitude)
        return Chirp(f_start=_uniform(rng, cfg.chirp_frequency), f_end=_uniform(rng, cfg.chirp_frequency),
                     duration=_duration(rng, cfg.chirp_duration, ts), amplitude=amp,
                     bias=_bias(rng, cfg, amp), phase=_phase(rng, cfg))
    if family == 2:
        duration = _duration(rng, cfg.const_duration, ts)
        if rng.random() < cfg.p_corner:
            corner = int(rng.integers(5))
            if corner < 4:
                fl, fr = _corners(cfg)[corner]
            else:
                fl, fr = rng.uniform(-cfg.near_zero, cfg.near_zero, size=2)
        else:
            fl, fr = rng.uniform(cfg.thrust_min, cfg.thrust_max, size=2)
        return Constant(F_left=float(fl), F_right=float(fr), duration=duration)
    return Break(duration=_duration(rng, cfg.break_duration, cfg.ts))


def generate_events(duration: float, seed: int, config: ExcitationConfig | None = None) -> list[Event]:
    """The shuffled event library whose total length covers `duration` seconds.

    Events are drawn until their total length reaches `duration` (plus the corner events when
    `include_corners`), then shuffled. `play` truncates the tail.
    """
    cfg = config or ExcitationConfig()
    if not duration > 0:
        raise ValueError(f"excitation duration must be positive, got {duration} s")
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    if cfg.include_corners:
        for fl, fr in _corners(cfg):
            events.append(Constant(F_left=fl, F_right=fr, duration=_duration(rng, cfg.const_duration, cfg.ts)))
    total = sum(_n_samples(e.duration, cfg.ts) for e in events)
    need = _n_samples(duration, cfg.ts)
    while total < need:
        ev = _draw_event(rng, cfg)
        events.append(ev)
        total += _n_samples(ev.duration, cfg.ts)
    order = rng.permutation(len(events))
    return [events[i] for i in order]


def play(events: list[Event], n_samples: int | None = None, config: ExcitationConfig | None = None) -> np.ndarray:
    """Concatenate the events at Ts, clip to the thrust range, truncate to n_samples rows."""
    cfg = config or ExcitationConfig()
    parts = [ev.play(cfg.ts) for ev in events]
    tau = np.concatenate(parts, axis=0) if parts else np.zeros((0, 2))
    if n_samples is not None:
        if n_samples > len(tau):
            raise ValueError(f"events cover {len(tau)} samples, {n_samples} requested")
        tau = tau[:n_samples]
    return np.clip(tau, cfg.thrust_min, cfg.thrust_max)


def event_schedule(events: list[Event], n_samples: int, ts: float = TS) -> list[dict]:
    """The events that are actually played in the first n_samples, with start time and played length.

    This is what the dataset sidecar records.
    """
    out, k = [], 0
    for ev in events:
        if k >= n_samples:
            break
        n = _n_samples(ev.duration, ts)
        played = min(n, n_samples - k)
        d = event_to_dict(ev)
        d["start"] = round(k * ts, 10)
        d["played"] = round(played * ts, 10)
        out.append(d)
        k += n
    return out


def generate_excitation(duration: float, seed: int, config: ExcitationConfig | None = None) -> np.ndarray:
    """Thrusts (N, 2) = (F_left, F_right) [N] at Ts for `duration` s: N = round(duration / Ts)."""
    cfg = config or ExcitationConfig()
    events = generate_events(duration, seed, cfg)
    return play(events, _n_samples(duration, cfg.ts), cfg)


__all__ = [
    "Sinusoid", "Chirp", "Constant", "Break", "Event", "ExcitationConfig", "generate_events", "play",
    "generate_excitation", "event_schedule", "event_to_dict", "event_from_dict",
]

"""The robustness grid: its axes, its typed configuration and its points.

Shared by the stage (stage.py), its tables and its figures, so none of them imports another.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field

from ...config import NOISE_STD
from .job import AUGMENT, S_MAP, TRAINING_VARIANTS

AXES = ("noise_std", "latency_ms", "current")  # grid axes, in table order
AXIS_UNITS = {"noise_std": "", "latency_ms": "ms", "current": "m/s"}
AXIS_TITLES = {"noise_std": "measurement noise sigma", "latency_ms": "actuation latency [ms]",
               "current": "water current [m/s]"}
VELOCITY_TASKS = ("noisy-surge", "noisy-yaw")  # thesis 4.5.3, Tables 4.7 / 4.8
QUICK_TASK_S = 12.0  # --quick: as the velocity stage's quick runs (velocity.QUICK_DURATION_S)


@dataclass
class RobustnessConfig:
    """The robustness stage's settings (study file table [robustness]); defaults: the thesis's values and our grid."""

    enabled: bool = True  # part of the default reproduce; false drops it (unless --only names it)
    full_grid: bool = False  # every combination of the axes (36 points) instead of the coarse cross (6)
    noise_stds: list[float] = field(default_factory=lambda: [0.0, 0.05, 0.1, 0.2])  # sigma on (u, v, r): 0 to twice the thesis's 0.1
    latencies_ms: list[float] = field(default_factory=lambda: [0.0, 50.0, 100.0])  # actuation latency [ms]: 0 to twice the Heron's 50
    currents: list[float] = field(default_factory=lambda: [0.0, 0.2, 0.4])  # constant water current [m/s]: up to 15 % of top speed
    default_noise_std: float = NOISE_STD  # thesis 4.5.3 / 4.6
    default_latency_ms: float = 50.0  # heron.md "Latency" (HeronParams.latency)
    default_current: float = 0.0  # the thesis runs had none (heron.md "Rigid body")
    current_direction_deg: float = 90.0  # flowing toward world +y (ENU, from the south): across the S map's lead-in
    current_in_data: bool = False  # false: the current acts in the closed loop only (a mismatch no model saw)
    noise_training: str = AUGMENT  # thesis 4.5.3's rule; "none": networks trained on the clean data as is
    seeds: int = 3  # data, training and plant noise drawn again per seed (mean +- std)
    horizon: int = 20  # thesis 4.5.3 and 4.6: H = 20 (quick runs: the quick horizon)
    tasks: list[str] = field(default_factory=lambda: [*VELOCITY_TASKS, S_MAP])
    epochs_budget: str = "robustness"  # thesis_study.EPOCH_BUDGETS entry; "neural_noisy" = the noisy stage's
    train_duration: float = 764.1  # [s] thesis 4.2
    val_duration: float = 180.0  # [s] thesis 4.2
    quick_train_duration: float = 150.0  # [s] as reproduce --quick's data
    quick_val_duration: float = 50.0

    def check(self) -> "RobustnessConfig":
        bad = []
        for name in ("noise_stds", "latencies_ms", "currents"):
            vals = getattr(self, name)
            if not vals or any(v < 0 for v in vals):
                bad.append(f"'{name}' must be a non-empty list of values >= 0, got {vals}")
        for axis, name in zip(AXES, ("noise_stds", "latencies_ms", "currents")):
            d = getattr(self, f"default_{axis}")
            if d not in getattr(self, name):
                bad.append(f"'default_{axis}' = {d} is not one of '{name}' {getattr(self, name)}")
        if self.noise_training not in TRAINING_VARIANTS:
            bad.append(f"'noise_training' must be one of {list(TRAINING_VARIANTS)}, got {self.noise_training!r}")
        if self.seeds < 1 or self.horizon < 1:
            bad.append(f"'seeds' and 'horizon' must be >= 1, got {self.seeds}, {self.horizon}")
        unknown = [t for t in self.tasks if t not in (*VELOCITY_TASKS, S_MAP)]
        if unknown or not self.tasks:
            bad.append(f"'tasks' takes {[*VELOCITY_TASKS, S_MAP]}, got {self.tasks}")
        if bad:
            raise ValueError("robustness: " + "; ".join(bad))
        return self


@dataclass(frozen=True)
class GridPoint:
    noise_std: float  # sigma on the measured (u, v, r)
    latency_ms: float  # actuation latency [ms]
    current: float  # water current speed [m/s]

    @property
    def key(self) -> str:
        return f"sigma={self.noise_std:g} latency={self.latency_ms:g}ms current={self.current:g}"

    def as_dict(self) -> dict:
        return asdict(self)


def default_point(cfg: RobustnessConfig) -> GridPoint:
    return GridPoint(cfg.default_noise_std, cfg.default_latency_ms, cfg.default_current)


def grid_size(cfg: RobustnessConfig) -> int:
    """How many points a full run has (grid_points without building them)."""
    axes = (cfg.noise_stds, cfg.latencies_ms, cfg.currents)
    if cfg.full_grid:
        return math.prod(len(v) for v in axes)
    return 1 + sum(2 if min(v) != max(v) else 1 for v in axes)  # at most: the default point and each axis's extremes


def grid_points(cfg: RobustnessConfig, quick: bool = False) -> list[GridPoint]:
    """The points of a run: the full product, or the default point plus each axis's extremes.

    quick: the default point and the noisiest one only (the pipeline end to end, not a result)."""
    axes = (cfg.noise_stds, cfg.latencies_ms, cfg.currents)
    d = default_point(cfg)
    if cfg.full_grid and not quick:
        return [GridPoint(*map(float, v)) for v in itertools.product(*axes)]
    pts = [d]
    for i, vals in enumerate(axes):
        for v in (min(vals), max(vals)):
            p = list(asdict(d).values())
            p[i] = float(v)
            if GridPoint(*p) not in pts:
                pts.append(GridPoint(*p))
    if quick:
        noisy = GridPoint(max(cfg.noise_stds), d.latency_ms, d.current)
        return [d] + ([noisy] if noisy != d else [])
    return pts


def job_key(point: dict, seed: int) -> str:
    return f"{GridPoint(**point).key} seed={int(seed)}"


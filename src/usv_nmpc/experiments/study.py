"""The study file of `usv-nmpc reproduce --config study.toml`: a typed configuration of the whole study.

One dataclass per TOML table; the defaults are the thesis's set-up (studies/thesis.toml at the
repository root is these defaults written out). Command-line flags override the file. Unknown keys
and values of the wrong type are one error naming the key, the file and its line (tomllib gives
no line numbers: the line is found by scanning the text for the key in its table). The resolved
configuration goes to DIR/study.resolved.json beside results.json.

    [study]    quick, seed, seeds, full_sweep, thesis_epochs, epochs_scale, workers, gif, only, progress,
               engine, ray_address
    [plant]    spec ("builtin", "ws://HOST:PORT", "pkg.mod:factory", a registered name); [plant.args]
    [models]   compare (registry names; empty = every registered model), horizons, quick_horizons
    [data]     train/val durations (full and quick runs), seeds, noise_std
    [tasks]    velocity (task names), missions (map names)
    [missions.star], [missions.s]   u_ref [m/s] or u_ref_fraction (of the boat's measured top speed)
    [robustness]  the closed-loop robustness grid (experiments/robustness.py RobustnessConfig)
"""
from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from ..config import HORIZONS, NOISE_STD
from ..utils.errors import UsageError
from ..utils.limits import LIMITS, SEED_MAX, SizeError, check_size
from .robustness.grid import RobustnessConfig, grid_size

STUDY_FILE_NAME = "study.resolved.json"


@dataclass
class StudySection:
    quick: bool = False  # short data, few epochs, the quick horizons: a first look
    seed: int = 0  # the first study seed; seed s draws excitations 2s and 2s + 1
    seeds: int = 1  # repeat data, training and noise over this many seeds (mean +- std)
    full_sweep: bool = False  # the thesis's 4 x 3 architecture grid (4.4.3, Figs. 4.5-4.7)
    thesis_epochs: bool = False  # clean networks at the thesis's epochs (4.4.2)
    epochs_scale: float = 1.0  # every epoch count times this
    workers: int = 0  # parallel training processes; 0 = the usable cores
    gif: bool = False  # an animation of each position run
    only: list[str] = field(default_factory=list)  # run only these stages (and what they need); empty = all
    progress: bool = True  # progress bars on a terminal, a line a minute in a log
    engine: str = "local"  # where training jobs run: "local" processes or "ray" (docs/cluster.md)
    ray_address: str = "auto"  # the Ray cluster: "auto" = $RAY_ADDRESS, else a local Ray for the run
    peers: bool = True  # time plain acados beside our NMPC in the same run (Tables 4.6 / 4.10)
    quick_peers: bool = False  # ... in a --quick run too (its timing is not a result)
    peer_updates: int = 150  # updates per controller in those timings (our choice: bounded extra cost)


@dataclass
class PlantSection:
    spec: str = "builtin"  # the built-in Heron (thesis 3.1, heron.md)
    args: dict[str, Any] = field(default_factory=dict)  # the plant's settings (`--plant-arg KEY=VALUE`)


@dataclass
class ModelsSection:
    compare: list[str] = field(default_factory=list)  # registry names; empty = every registered (Table 4.5)
    horizons: list[int] = field(default_factory=lambda: list(HORIZONS))  # Tables 4.5 / 4.6: 5, 12, 20
    quick_horizons: list[int] = field(default_factory=lambda: [5])  # --quick


@dataclass
class DataSection:
    train_duration: float = 764.1  # [s] thesis 4.2: 7641 samples
    val_duration: float = 180.0  # [s] thesis 4.2: 1800 samples
    quick_train_duration: float = 150.0  # [s] --quick (our choice)
    quick_val_duration: float = 50.0
    train_seed: int = 0  # excitation seed of the training record (plus 2 x study seed)
    val_seed: int = 1  # an independent excitation draw (thesis 4.2)
    noise_std: float = NOISE_STD  # sigma of the measured (u, v, r) noise: noisy records, tasks, missions (4.5.3, 4.6)


@dataclass
class TasksSection:
    velocity: list[str] = field(default_factory=lambda: ["yaw", "surge", "noisy-surge", "noisy-yaw"])  # 4.5.1-4.5.3
    missions: list[str] = field(default_factory=lambda: ["star", "s"])  # 4.6.1, 4.6.2


@dataclass
class MissionSpeed:
    """A mission's surge reference: u_ref in m/s, or a fraction of the boat's measured top speed.
    Neither given: the thesis's m/s on the Heron, the same fraction of the top speed on another boat."""

    u_ref: float = 0.0  # [m/s]; 0 = not set
    u_ref_fraction: float = 0.0  # of the measured top speed; 0 = not set


@dataclass
class MissionsSection:
    star: MissionSpeed = field(default_factory=MissionSpeed)  # unset: 1.5 m/s on the Heron (4.6.1)
    s: MissionSpeed = field(default_factory=MissionSpeed)  # unset: 2.5 m/s on the Heron (4.6.2; 91 % of 2.74 m/s)


@dataclass
class StudyConfig:
    study: StudySection = field(default_factory=StudySection)
    plant: PlantSection = field(default_factory=PlantSection)
    models: ModelsSection = field(default_factory=ModelsSection)
    data: DataSection = field(default_factory=DataSection)
    tasks: TasksSection = field(default_factory=TasksSection)
    missions: MissionsSection = field(default_factory=MissionsSection)
    robustness: RobustnessConfig = field(default_factory=RobustnessConfig)  # not in the thesis

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def options(self) -> dict:
        """The RunContext options the stages read (reproduce's flags plus the study's own keys)."""
        s = self.study
        return {"full_sweep": s.full_sweep, "thesis_epochs": s.thesis_epochs, "epochs_scale": s.epochs_scale,
                "seed": s.seed, "workers": s.workers or None, "gif": s.gif,
                "engine": s.engine, "ray_address": s.ray_address,
                "peers": s.peers, "quick_peers": s.quick_peers, "peer_updates": s.peer_updates,
                "plant": self.plant.spec, "plant_args": dict(self.plant.args),
                "models": list(self.models.compare), "horizons": list(self.models.horizons),
                "quick_horizons": list(self.models.quick_horizons), "data": dataclasses.asdict(self.data),
                "noise_std": self.data.noise_std, "velocity_tasks": list(self.tasks.velocity),
                "missions": list(self.tasks.missions),
                "mission_speeds": dataclasses.asdict(self.missions),
                "robustness": dataclasses.asdict(self.robustness)}


class StudyFileError(UsageError):
    """A study file that cannot be used: names the key, the file and the line."""


def _line_of(text: str, table: str, key: str) -> int | None:
    """1-based line of `key` in `[table]` (or a dotted `table.key = ` form), by scanning the text."""
    current = ""
    pat = re.compile(rf"^\s*(\"?{re.escape(key)}\"?)\s*=")
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        m = re.match(r"^\[+\s*([^\]]+?)\s*\]+", s)
        if m:
            current = m.group(1).replace('"', "").replace(" ", "")
            if not key and current == table:
                return i
            continue
        if key and current == table and pat.match(line):
            return i
        if key and table and current == "" and re.match(rf"^\s*{re.escape(table + '.' + key)}\s*=", line):
            return i
    return None


def _type_ok(value, tp) -> bool:
    if tp is Any:
        return True
    origin = get_origin(tp)
    if origin is list:
        (inner,) = get_args(tp)
        return isinstance(value, list) and all(_type_ok(v, inner) for v in value)
    if origin is dict:
        return isinstance(value, dict)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is bool:
        return isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    return isinstance(value, tp)


def _type_name(tp) -> str:
    origin = get_origin(tp)
    if origin is list:
        return f"a list of {_type_name(get_args(tp)[0])}"
    if origin is dict:
        return "a table"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _build(cls, data: dict, table: str, path: Path, text: str):
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    kwargs = {}
    for key, value in data.items():
        where = f"{table}.{key}" if table else key
        if key not in names:
            line = _line_of(text, table, key) or _line_of(text, where, "")
            raise StudyFileError(f"{path}:{line or '?'}: unknown key '{where}'; [{table or 'top level'}] takes "
                                 f"{', '.join(sorted(names))}")
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise StudyFileError(f"{path}:{_line_of(text, table, key) or '?'}: '{where}' must be a table "
                                     f"([{where}]), got {value!r}")
            kwargs[key] = _build(tp, value, where, path, text)
            continue
        if not _type_ok(value, tp):
            line = _line_of(text, table, key) or _line_of(text, where, "")
            raise StudyFileError(f"{path}:{line or '?'}: '{where}' must be {_type_name(tp)}, got {value!r}")
        kwargs[key] = float(value) if tp is float else value
    return cls(**kwargs)


def check_sizes(cfg: StudyConfig, where: str = "study", allow_large: bool = False) -> None:
    """Every size of the study within its limit (utils/limits.py) unless allow_large; one error naming the key."""

    def size(key, value, limit):
        check_size(value, limit, f"{where}: '{key}'", allow_large)

    s, d, r = cfg.study, cfg.data, cfg.robustness
    for key, value in (("study.seed", s.seed), ("data.train_seed", d.train_seed), ("data.val_seed", d.val_seed)):
        if value > SEED_MAX:  # not a size: numpy and torch take no larger seed
            raise SizeError(f"{where}: '{key}' must be a seed in 0..{SEED_MAX}, got {value}")
    size("study.seeds", s.seeds, LIMITS["seeds"])
    size("study.epochs_scale", s.epochs_scale, LIMITS["epochs_scale"])
    size("study.workers", s.workers, LIMITS["workers"])
    size("study.peer_updates", s.peer_updates, LIMITS["peer_updates"])
    for k in ("train_duration", "val_duration", "quick_train_duration", "quick_val_duration"):
        size(f"data.{k}", getattr(d, k), LIMITS["record_s"])
        size(f"robustness.{k}", getattr(r, k), LIMITS["record_s"])
    for k in ("horizons", "quick_horizons"):
        for h in getattr(cfg.models, k):
            size(f"models.{k}", h, LIMITS["horizon"])
    size("robustness.horizon", r.horizon, LIMITS["horizon"])
    size("robustness.seeds", r.seeds, LIMITS["seeds"])
    size("robustness grid (points x seeds)", grid_size(r) * r.seeds, LIMITS["grid_jobs"])


def check_config(cfg: StudyConfig, where: str = "study", allow_large: bool = False) -> StudyConfig:
    """Values that type-check but cannot run, and sizes past their limits: one error naming the key."""
    from ..models import registry
    from ..control.missions import get_mission

    def bad(key, msg):
        raise StudyFileError(f"{where}: '{key}' {msg}")

    s, d = cfg.study, cfg.data
    if s.seed < 0:
        bad("study.seed", f"must be >= 0, got {s.seed}")
    if s.seeds < 1:
        bad("study.seeds", f"must be >= 1, got {s.seeds}")
    if s.peer_updates < 3:
        bad("study.peer_updates", f"must be >= 3 (the first update is left out), got {s.peer_updates}")
    if not s.epochs_scale > 0:
        bad("study.epochs_scale", f"must be > 0, got {s.epochs_scale}")
    if s.engine not in ("local", "ray"):
        bad("study.engine", f"must be 'local' or 'ray', got {s.engine!r}")
    if not s.ray_address:
        bad("study.ray_address", "must be 'auto' or a Ray address host:port")
    if s.workers < 0:
        bad("study.workers", f"must be >= 0 (0 = the usable cores), got {s.workers}")
    for k in ("train_duration", "val_duration", "quick_train_duration", "quick_val_duration"):
        if not getattr(d, k) > 0:
            bad(f"data.{k}", f"must be a positive duration in s, got {getattr(d, k)}")
    if d.noise_std < 0:
        bad("data.noise_std", f"must be >= 0, got {d.noise_std}")
    known = registry.available_models()
    unknown = [m for m in cfg.models.compare if m not in known]
    if unknown:
        bad("models.compare", f"names unregistered model(s) {unknown}; registered: {known}")
    for k in ("horizons", "quick_horizons"):
        hs = getattr(cfg.models, k)
        if not hs or any(h < 1 for h in hs):
            bad(f"models.{k}", f"must be a non-empty list of positive step counts, got {hs}")
    from .stages.velocity import TASKS

    unknown = [t for t in cfg.tasks.velocity if t not in TASKS]
    if unknown:
        bad("tasks.velocity", f"names unknown task(s) {unknown}; tasks are {sorted(TASKS)}")
    for m in cfg.tasks.missions:
        try:
            get_mission(m)
        except (ValueError, OSError) as exc:
            bad("tasks.missions", f"entry {m!r}: {exc}")
    for name in ("star", "s"):
        sp = getattr(cfg.missions, name)
        if sp.u_ref < 0 or sp.u_ref_fraction < 0 or (sp.u_ref > 0 and sp.u_ref_fraction > 0):
            bad(f"missions.{name}", "gives u_ref [m/s] or u_ref_fraction (of the top speed), one of them, positive")
    try:
        cfg.robustness.check()
    except ValueError as exc:
        raise StudyFileError(f"{where}: {exc}") from None
    check_sizes(cfg, where, allow_large)
    if cfg.study.only:
        from .reproduce import stages

        names = [st.name for st in stages()]
        unknown = sorted(set(cfg.study.only) - set(names))
        if unknown:
            bad("study.only", f"names unknown stage(s) {unknown}; stages are {names}")
    return cfg


def load_study(path: str | Path, allow_large: bool = False) -> StudyConfig:
    """Read and check a study file; any problem is one StudyFileError naming key, file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyFileError(f"--config {path}: no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyFileError(f"--config {path}: cannot read it ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError(f"{path}: not valid TOML: {exc}") from None
    return check_config(_build(StudyConfig, data, "", path, text), str(path), allow_large)


def resolve(path: str | Path | None, overrides: dict, allow_large: bool = False) -> StudyConfig:
    """The study file (or the defaults) with command-line values laid over it; allow_large: sizes past
    their limits are run anyway (--allow-large).

    overrides: {"study.seed": 3, "plant.spec": "twinboat", "plant.args": {...}}; None values are ignored
    (the flag was not given)."""
    cfg = load_study(path, allow_large) if path is not None else StudyConfig()
    for dotted, value in overrides.items():
        if value is None:
            continue
        section, key = dotted.split(".")
        sec = getattr(cfg, section)
        if key == "args" and section == "plant":
            value = {**sec.args, **value}
        setattr(sec, key, value)
    return check_config(cfg, "command line" if path is None else f"{path} with the command line", allow_large)


def write_resolved(out: str | Path, cfg: StudyConfig, source: str | None) -> Path:
    from ..utils.io import atomic_write_json

    target = Path(out) / STUDY_FILE_NAME
    atomic_write_json(target, {"source": source or "defaults (studies/thesis.toml)", **cfg.to_dict()})
    return target

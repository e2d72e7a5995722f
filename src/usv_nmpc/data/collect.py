"""Run a plant on an excitation, log the raw streams, and synchronize them into a Dataset.

The raw log keeps each stream with its own time stamps, as the thesis logger did: commands at
10 Hz (t_cmd, F_left, F_right) and odometry at 20 Hz (t, u, v, r, x, y, psi). `synchronize`
then interpolates velocities and pose linearly onto the command stamps (thesis 4.3, 4.4.1), so
row k holds tau_k (held over [t_k, t_k + Ts)) and nu_k, eta_k at t_k.
"""
from __future__ import annotations

import dataclasses
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..config import DATASET_COLUMNS, TS
from ..plant.base import Observation, PlantOutputError, check_observation, plant_limits
from ..utils.errors import OutputError
from ..utils.io import atomic_write_bytes, read_json
from .dataset import Dataset, DatasetError, sidecar_path, write_dataset
from .excitation import ExcitationConfig, event_schedule, generate_events, play
from ..utils.angles import wrap_angle  # noqa: F401  (re-exported: data.collect.wrap_angle)

ODOM_COLUMNS = ("t", "u", "v", "r", "x", "y", "psi")
CMD_COLUMNS = ("t_cmd", "F_left", "F_right")


@dataclass
class RawLog:
    """The two streams as logged, before any alignment."""

    cmd: np.ndarray  # (N, 3) t_cmd [s], F_left [N], F_right [N]
    odom: np.ndarray  # (M, 7) t, u, v, r, x, y, psi (measured)
    odom_true: np.ndarray | None = None  # (M', 7) noise-free, when the plant reports it
    ts: float = TS  # command period [s]
    info: dict = field(default_factory=dict)


def _odom_rows(obs: Observation, key: str = "odom", where: str = "") -> np.ndarray:
    """All odometry samples an observation carries: info[key] if present, else its newest sample."""
    rows = obs.info.get(key) if isinstance(obs.info, dict) else None
    if rows is not None:
        try:
            arr = np.asarray(rows, dtype=float)
        except (TypeError, ValueError):
            raise PlantOutputError(f"plant {where}: info[{key!r}] is not a numeric array") from None
        if arr.size == 0:
            return np.zeros((0, 7))
        if arr.ndim != 2 or arr.shape[1] != 7:
            raise PlantOutputError(f"plant {where}: info[{key!r}] must have shape (n, 7) = "
                                   f"(t, u, v, r, x, y, psi), got shape {arr.shape}")
        if key == "odom" and not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
            raise PlantOutputError(f"plant {where}: info['odom'] sample {i} is not finite: {arr[i].tolist()}")
        return arr
    if key == "odom":
        nu, eta = obs.nu, obs.eta
    else:
        nu, eta = obs.true_nu, obs.true_eta
    row = np.concatenate([[float(obs.t)], np.asarray(nu, float).reshape(3), np.asarray(eta, float).reshape(3)])
    return row[None, :]


def _clean_stream(rows: list[np.ndarray]) -> np.ndarray:
    """Stack samples, sort by time and drop repeats (a plant may hand out a stale sample twice)."""
    if not rows:
        return np.zeros((0, 7))
    arr = np.concatenate(rows, axis=0)
    arr = arr[np.all(np.isfinite(arr), axis=1)]
    order = np.argsort(arr[:, 0], kind="stable")
    arr = arr[order]
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 1e-9]) if len(arr) else np.zeros(0, bool)
    return arr[keep]


def collect(plant, thrusts: np.ndarray, *, progress: bool = True) -> RawLog:
    """Reset `plant`, apply each row of `thrusts` (N, 2) [N] for one step, log commands and odometry.

    Works with any object with reset()/step(tau)/ts. Odometry comes from obs.info["odom"] (all
    samples published during the step) when the plant provides it, otherwise from obs.t/nu/eta.
    The command stamp is obs.info["cmd_time"] when given, else the time of the observation the
    command was computed from.
    """
    thrusts = np.asarray(thrusts, dtype=float)
    if thrusts.ndim != 2 or thrusts.shape[1] != 2:
        raise ValueError(f"thrusts must have shape (N, 2) = (F_left, F_right) in N, got {thrusts.shape}")
    if not np.all(np.isfinite(thrusts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(thrusts), axis=1))[0])
        raise ValueError(f"thrusts row {bad} is not finite: {thrusts[bad].tolist()}")
    from ..utils.progress import progress_bar

    ts = float(getattr(plant, "ts", TS))
    obs = plant.reset()
    check_observation(obs)
    odom, odom_true = [_odom_rows(obs, where="reset()")], []
    last_odom_t = float(odom[0][-1, 0]) if len(odom[0]) else -math.inf
    has_truth = _has_truth(obs)
    if has_truth:
        odom_true.append(_odom_rows(obs, "odom_true"))
    cmd = np.zeros((len(thrusts), 3))
    bar = progress_bar(total=len(thrusts), desc="collect", unit="step", enabled=progress, mininterval=0.5)
    try:
        for k, tau in enumerate(thrusts):
            prev_t = float(obs.t)
            obs = plant.step((float(tau[0]), float(tau[1])))
            check_observation(obs, k, prev_t)
            t_cmd = obs.info.get("cmd_time") if isinstance(obs.info, dict) else None
            cmd[k] = (prev_t if t_cmd is None else float(t_cmd), tau[0], tau[1])
            rows = _odom_rows(obs, where=f"step {k}")
            if len(rows):
                back = np.flatnonzero(np.diff(np.concatenate([[last_odom_t], rows[:, 0]])) < -1e-9)
                if back.size:
                    i = int(back[0])
                    before = last_odom_t if i == 0 else rows[i - 1, 0]
                    raise PlantOutputError(f"plant step {k}: odometry time stamp went backwards, "
                                           f"t={rows[i, 0]:.6g} s after t={before:.6g} s")
                last_odom_t = float(rows[-1, 0])
            odom.append(rows)
            if has_truth:
                odom_true.append(_odom_rows(obs, "odom_true"))
            bar.update(1)
    finally:
        bar.close()
    return RawLog(cmd=cmd, odom=_clean_stream(odom), odom_true=_clean_stream(odom_true) if has_truth else None,
                  ts=ts)


def _has_truth(obs: Observation) -> bool:
    if isinstance(obs.info, dict) and obs.info.get("odom_true") is not None:
        return True
    return bool(np.all(np.isfinite(np.asarray(obs.true_nu, float))))


def interpolate_odometry(odom: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (u, v, r) and (x, y, psi) onto times t; psi is unwrapped first.

    Outside the odometry span the edge sample is held (np.interp), which only happens for the
    first stamps when odometry starts after the first command.
    """
    odom = np.asarray(odom, float)
    if len(odom) == 0:
        raise ValueError("no odometry samples to synchronize")
    to = odom[:, 0]
    if len(to) > 1 and np.any(np.diff(to) <= 0):
        raise ValueError("odometry time stamps must be strictly increasing")
    cols = []
    for j in range(1, 7):
        y = np.unwrap(odom[:, j]) if j == 6 else odom[:, j]
        cols.append(np.interp(t, to, y))
    nu = np.column_stack(cols[:3])
    eta = np.column_stack(cols[3:])
    eta[:, 2] = wrap_angle(eta[:, 2])
    return nu, eta


def synchronize(raw: RawLog) -> Dataset:
    """One row per command: t_k, tau_k, and velocities / pose interpolated at the command stamp t_k.

    The t column is the nominal grid t_0 + k Ts (the stamps themselves are used for the
    interpolation); stamps further than Ts/2 off that grid are an error.
    """
    cmd = np.asarray(raw.cmd, float)
    if len(cmd) == 0:
        raise ValueError("no commands to synchronize")
    ts = float(raw.ts)
    t_cmd = cmd[:, 0]
    grid = t_cmd[0] + np.arange(len(cmd)) * ts
    jitter = np.abs(t_cmd - grid)
    if np.any(jitter > ts / 2):
        k = int(np.argmax(jitter))
        raise ValueError(f"command {k} stamped at t={t_cmd[k]:.6g} s is {jitter[k]:.3g} s off the Ts = {ts} s "
                         f"grid; commands must be issued once per sample period")
    nu, eta = interpolate_odometry(raw.odom, t_cmd)
    to = raw.odom[:, 0]
    held = int(np.sum((t_cmd < to[0]) | (t_cmd > to[-1])))
    odom_dt = np.diff(to)
    meta = {
        "synchronization": {
            "method": "linear interpolation of odometry (u, v, r, x, y, unwrapped psi) onto command stamps "
                      "(thesis 4.3)",
            "max_stamp_jitter_s": float(jitter.max()),
            "stamps_outside_odometry": held,
            "odometry_period_s": float(np.median(odom_dt)) if len(odom_dt) else None,
        },
        "raw": {"commands": int(len(cmd)), "odometry": int(len(raw.odom))},
    }
    t = np.round(grid, 9)
    return Dataset(t=t, tau=cmd[:, 1:3].copy(), nu=nu, eta=eta, meta=meta)


def add_velocity_noise(ds: Dataset, std, seed: int) -> Dataset:
    """A copy of `ds` with zero-mean Gaussian noise of standard deviation `std` added to (u, v, r).

    `std` is one number or three (u [m/s], v [m/s], r [rad/s]); thesis 4.5.3 uses 0.1.
    """
    std_arr = np.broadcast_to(np.asarray(std, float), (3,)).copy()
    if np.any(std_arr < 0) or not np.all(np.isfinite(std_arr)):
        raise ValueError(f"velocity noise std must be finite and >= 0, got {std}")
    rng = np.random.default_rng(seed)
    nu = ds.nu + rng.normal(0.0, 1.0, size=ds.nu.shape) * std_arr
    meta = dict(ds.meta)
    meta["added_velocity_noise"] = {"std": std_arr.tolist(), "seed": int(seed)}
    return Dataset(t=ds.t.copy(), tau=ds.tau.copy(), nu=nu, eta=ds.eta.copy(), meta=meta)


def _jsonable(obj: Any, depth: int = 0) -> Any:
    """Plain JSON data from settings; anything else becomes its type name (never a memory address)."""
    if depth > 6:
        return type(obj).__name__
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else str(f)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist(), depth + 1)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name), depth + 1) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, depth + 1) for v in obj]
    return type(obj).__name__


def describe_plant(plant) -> dict:
    """Class name and settings of a plant, for the sidecar (deterministic: no addresses, no clocks).

    `params` is the plant's parameter object (attribute params / config / settings, or to_dict()),
    `settings` its other public plain attributes (seed, noise, odometry phase, disturbance, ...); a
    plant in noise or latency wrappers (plant/wrappers.py) is described with them under "wrappers".
    """
    from ..plant.wrappers import wrappers_of

    wrapped = wrappers_of(plant)
    if wrapped:
        return {**describe_plant(plant.inner), "wrappers": wrapped}
    cls = type(plant)
    params: Any = None
    for attr in ("params", "config", "settings"):
        val = getattr(plant, attr, None)
        if val is not None and not callable(val):
            params = val
            break
    if params is None and callable(getattr(plant, "to_dict", None)):
        params = plant.to_dict()
    settings = {}
    for k, v in sorted(getattr(plant, "__dict__", {}).items()):
        if k.startswith("_") or k in ("params", "config", "settings") or callable(v):
            continue
        if isinstance(v, (bool, int, float, str, type(None), tuple, list, dict, np.ndarray, np.generic)) \
                or (dataclasses.is_dataclass(v) and not isinstance(v, type)):
            settings[k] = _jsonable(v)
    latency = getattr(plant, "latency", None)
    if latency is None and isinstance(params, dict):
        latency = params.get("latency")
    if latency is None and dataclasses.is_dataclass(params):
        latency = getattr(params, "latency", None)
    return {"class": f"{cls.__module__}.{cls.__qualname__}", "ts": float(getattr(plant, "ts", TS)),
            "params": _jsonable(params), "settings": settings, "latency": _jsonable(latency)}


def collect_dataset(duration: float, seed: int, *, noise_std: float = 0.0,
                    plant_factory: Callable[..., Any] | None = None, plant_kwargs: dict | None = None,
                    excitation: ExcitationConfig | None = None, progress: bool = True,
                    plant: Any = None, plant_args: Mapping[str, Any] | None = None,
                    capability: bool = False) -> Dataset:
    """Excite a plant for `duration` s (round(duration / Ts) rows) and return the synchronized Dataset.

    The plant is, in this order: `plant` (a spec for `make_plant` such as "builtin", "ws://...",
    "pkg.mod:factory" or a registered name, with the user's `plant_args`, or a ready Plant object),
    else plant_factory(seed=seed, noise_std=noise_std, **plant_kwargs), by default the built-in
    HeronPlant. The excitation uses the same seed and, unless given, is scaled to the plant's
    declared thrust bounds (`ExcitationConfig.for_limits`); a plant without limits gets the
    default (Heron) ranges and a warning. meta records everything needed to remake the file
    (and nothing that differs between two identical runs), including meta["plant_limits"].
    capability: also record the boat's capability (meta["capability"], data/capability.py): step tests
    on the plant afterwards, or, behind ws:// (a real boat is not driven full ahead), the record's envelope.
    """
    from .. import __version__

    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    ns = np.asarray(noise_std, float)
    if ns.ndim > 1 or ns.size not in (1, 3) or not np.all(np.isfinite(ns)) or np.any(ns < 0):
        raise ValueError(f"noise_std must be >= 0, one value or three (u, v, r), got {noise_std!r}")
    spec = None
    if isinstance(plant, str):
        from ..plant.wrappers import disturbed_plant

        spec = plant
        kw = dict(plant_kwargs or {})
        # noise and latency as the plant does them, or by the wrappers of plant/wrappers.py
        plant = disturbed_plant(spec, plant_args, seed=seed, noise_std=noise_std, latency=kw.pop("latency", None),
                                **kw)
    elif plant is None:
        if plant_args:
            raise ValueError("plant_args need a plant spec (plant='...')")
        if plant_factory is None:
            from ..plant.heron import HeronPlant as plant_factory  # noqa: N813
        plant = plant_factory(seed=seed, noise_std=noise_std, **(plant_kwargs or {}))
    limits = plant_limits(plant)
    if excitation is not None:
        cfg = excitation
    else:
        if limits is None:
            warnings.warn(f"plant {type(plant).__name__} declares no limits: exciting it within the Heron's thrust "
                          f"range [{ExcitationConfig().thrust_min}, {ExcitationConfig().thrust_max}] N",
                          stacklevel=2)
        cfg = ExcitationConfig.for_limits(limits)
    ts = float(getattr(plant, "ts", TS))
    if abs(ts - cfg.ts) > 1e-12:
        raise ValueError(f"plant sample time {ts} s differs from the excitation's Ts = {cfg.ts} s")
    n = int(round(duration / cfg.ts))
    if n < 1:
        raise ValueError(f"duration {duration} s is shorter than one sample (Ts = {cfg.ts} s)")
    events = generate_events(duration, seed, cfg)
    thrusts = play(events, n, cfg)
    raw = collect(plant, thrusts, progress=progress)
    ds = synchronize(raw)
    if len(ds) != n:  # guaranteed by construction; a plant that skips steps would break it
        raise RuntimeError(f"synchronized {len(ds)} rows, expected {n}")
    schedule = event_schedule(events, n, cfg.ts)
    kinds = [e["kind"] for e in schedule]
    ds.meta = {
        "generator": "usv_nmpc.data.collect.collect_dataset",
        "version": __version__,
        "seed": int(seed),
        "duration": float(duration),
        "noise_std": _jsonable(noise_std),
        "plant": describe_plant(plant),
        "plant_kwargs": _jsonable(plant_kwargs or {}),
        "plant_limits": None if limits is None else limits.to_dict(),
        "excitation": {
            "config": cfg.to_dict(),
            "event_counts": {k: kinds.count(k) for k in ("sinusoid", "chirp", "constant", "break")},
            "events": schedule,
        },
        **ds.meta,
    }
    if spec is not None:
        ds.meta["plant_spec"] = spec
        ds.meta["plant_args"] = _jsonable(dict(plant_args or {}))
    ds.meta["raw"]["odometry_true"] = None if raw.odom_true is None else int(len(raw.odom_true))
    if capability:
        from .capability import capability_from_data, measure_capability

        remote = spec is not None and spec.startswith("ws://")
        cap = capability_from_data(ds) if remote or limits is None else measure_capability(plant)
        ds.meta["capability"] = cap.to_dict()
    return ds


def _is_our_sidecar(path: Path) -> bool:
    try:
        meta = read_json(path, "a dataset sidecar", DatasetError)
    except (DatasetError, OSError):
        return False
    return isinstance(meta, dict) and meta.get("columns") == list(DATASET_COLUMNS)


def check_output(path: str | os.PathLike, *, force: bool = False) -> Path:
    """Check before any work that `path` can take a dataset (CSV + its .json sidecar); return it.

    Refused with an OutputError naming the path: a name not ending in .csv, a folder at the CSV
    or sidecar path, a folder that is missing its writable parent, and (unless `force`) an
    existing CSV or JSON there that is not a dataset we wrote (our sidecar is how we recognise it).
    """
    path = Path(path)
    side = sidecar_path(path)
    if path.suffix.lower() != ".csv":
        raise OutputError(f"{path}: the output must name a .csv file (the sidecar goes next to it as .json)")
    for p, what in ((path, "dataset CSV"), (side, "dataset sidecar")):
        if p.is_dir():
            raise OutputError(f"{p}: is a folder; expected a path for the {what} (e.g. {p / 'data.csv'})")
    parent = path.parent
    anc = parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{path}: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: folder {anc} is not writable")
    if not force:
        ours = side.is_file() and _is_our_sidecar(side)
        if side.exists() and not ours:
            raise OutputError(f"{side}: exists and is not a dataset sidecar written by usv-nmpc; "
                               "not overwriting it (move it, or use --force)")
        if path.exists() and not ours:
            raise OutputError(f"{path}: exists and has no usv-nmpc sidecar, so it is not our earlier output; "
                               "not overwriting it (move it, or use --force)")
    return path


def write_collected(path: str | os.PathLike, ds: Dataset, *, force: bool = False) -> Path:
    """Write `ds` as CSV + sidecar after `check_output`; both files or neither.

    write_dataset writes the sidecar first; should the CSV then fail, the previous sidecar is put
    back (or the new one removed), so no orphan sidecar is left beside a missing or old CSV.
    """
    path = check_output(path, force=force)
    side = sidecar_path(path)
    before = side.read_bytes() if side.is_file() else None
    try:
        return write_dataset(path, ds)
    except BaseException:
        if before is not None:
            atomic_write_bytes(side, before)
        else:
            side.unlink(missing_ok=True)
        raise


__all__ = ["RawLog", "collect", "synchronize", "interpolate_odometry", "collect_dataset", "add_velocity_noise",
           "describe_plant", "wrap_angle", "check_output", "write_collected", "ODOM_COLUMNS", "CMD_COLUMNS"]

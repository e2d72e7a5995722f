"""The identification dataset: one row per Ts with t, F_left, F_right, u, v, r, x, y, psi.

A CSV plus a JSON sidecar (`<name>.json`) that records how it was made. Reading checks the
columns, the numbers, the time grid, values far beyond any boat of this kind (FAR_LIMITS) and
the boat's physical limits, and names file, row and column of the first problem it finds. `excitation_report` says whether a record can identify a model
at all (`dataset check` and every fit use it).
"""
from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..config import DATASET_COLUMNS, NU_MAX, NU_MIN, NU_NAMES, TAU_NAMES, THRUST_MAX, THRUST_MIN, TS
from ..utils.errors import DataError
from ..utils.io import atomic_write_json, atomic_write_text, read_json

# Physical plausibility limits for reading (wider than Table 4.4: a real boat may exceed it a bit).
READ_LIMITS = {
    "F_left": (THRUST_MIN, THRUST_MAX),
    "F_right": (THRUST_MIN, THRUST_MAX),
    "u": (-5.0, 5.0),
    "v": (-5.0, 5.0),
    "r": (-5.0, 5.0),
    "psi": (-4 * np.pi, 4 * np.pi),
}
TIME_TOL = 1e-6  # [s] tolerance on the Ts grid

# Far beyond what any boat of this kind (a twin-thruster surface vessel of a few metres) reaches, whatever
# its sidecar declares: a value past these is a broken record (a unit mix-up, an overflow, a corrupt
# row), not a fast boat. Checked on every read, with or without the boat's own ranges above.
FAR_LIMITS = {
    "F_left": (-1.0e4, 1.0e4),  # [N] 10 kN: 300x the Heron's largest thrust (33.6 N, Table 4.1)
    "F_right": (-1.0e4, 1.0e4),
    "u": (-30.0, 30.0),  # [m/s] about 58 knots: 11x the Heron's top speed (2.74 m/s)
    "v": (-30.0, 30.0),
    "r": (-10.0, 10.0),  # [rad/s] 1.6 turns a second: 6.6x the Heron's largest yaw rate (1.50 rad/s, Table 4.4)
    "x": (-2.0e7, 2.0e7),  # [m] half the Earth's circumference: no local (ENU, UTM) position is farther out
    "y": (-2.0e7, 2.0e7),
}
FAR_WHY = {"F_left": "300x the Heron's largest thrust", "F_right": "300x the Heron's largest thrust",
           "u": "11x the Heron's top speed", "v": "11x the Heron's top speed",
           "r": "6.6x the Heron's largest yaw rate", "x": "half the Earth's circumference",
           "y": "half the Earth's circumference"}


def read_limits(meta: dict, side=None) -> tuple[dict, str]:
    """The plausibility ranges of a record and whose they are: the boat's thrust bounds from the sidecar's
    plant_limits (u, v, r at least READ_LIMITS' and 1.5 x its declared extremes); no key: the Heron's;
    plant_limits null (the boat declares none): no thrust bound."""
    from ..plant.base import PlantLimits

    if "plant_limits" not in meta:
        return READ_LIMITS, "the Heron's, Table 4.1"
    out = dict(READ_LIMITS)
    raw = meta["plant_limits"]
    if raw is None:
        out["F_left"] = out["F_right"] = (-np.inf, np.inf)
        return out, "the boat declares no thrust limits"
    try:
        lim = PlantLimits.from_dict(raw)
    except ValueError as exc:
        raise DatasetError(f"{side}: plant_limits: {exc}", path=side) from None
    out["F_left"], out["F_right"] = lim.F_left, lim.F_right
    if lim.has_velocity_ranges:
        for name, (lo, hi) in zip(NU_NAMES, (lim.u, lim.v, lim.r)):
            out[name] = (min(READ_LIMITS[name][0], 1.5 * lo), max(READ_LIMITS[name][1], 1.5 * hi))
    return out, f"{lim.name}'s limits in the sidecar"


class DatasetError(DataError):
    """A dataset file that cannot be used; the message names file, row and column (also kept as attributes)."""

    def __init__(self, message: str, *, path=None, row: int | None = None, column: str | None = None):
        super().__init__(message)
        self.path, self.row, self.column = path, row, column


class ExcitationError(DatasetError):
    """A record that cannot identify a model: a thruster or a state that never moves."""


@dataclass
class Dataset:
    t: np.ndarray  # (N,) [s]
    tau: np.ndarray  # (N, 2) thrusts held over [t_k, t_k + Ts) [N]
    nu: np.ndarray  # (N, 3) measured (u, v, r) at t_k
    eta: np.ndarray  # (N, 3) measured (x, y, psi) at t_k
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def table(self) -> np.ndarray:
        return np.column_stack([self.t, self.tau, self.nu, self.eta])

    def to_csv(self) -> str:
        buf = io.StringIO()
        buf.write(",".join(DATASET_COLUMNS) + "\n")
        np.savetxt(buf, self.table(), delimiter=",", fmt="%.9g")
        return buf.getvalue()

    def content_hash(self) -> str:
        """sha256 of the CSV content: the identity of a dataset for model artifacts and caches."""
        return hashlib.sha256(self.to_csv().encode()).hexdigest()

    def slice(self, start: int, stop: int) -> "Dataset":
        return Dataset(self.t[start:stop], self.tau[start:stop], self.nu[start:stop], self.eta[start:stop],
                       dict(self.meta), self.path)


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def write_dataset(path: str | Path, ds: Dataset) -> Path:
    """Write CSV and sidecar atomically (sidecar first, so a CSV never lacks its description)."""
    path = Path(path)
    meta = dict(ds.meta)
    meta["columns"] = list(DATASET_COLUMNS)
    meta["rows"] = len(ds)
    meta["ts"] = TS
    atomic_write_json(sidecar_path(path), meta)
    atomic_write_text(path, ds.to_csv())
    return path


def _read_text(path: Path) -> str:
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, expected a dataset CSV file", path=path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file", path=path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the dataset file ({exc.strerror or exc})", path=path) from None
    try:
        return data.decode("utf-8-sig")  # a BOM (spreadsheet export) is not part of the first column's name
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a UTF-8 text CSV (byte {exc.start}: {data[exc.start:exc.start + 1]!r})",
                           path=path) from None


def _parse_rows(path: Path, lines: list[tuple[int, str]], header: list[str]) -> np.ndarray:
    """Every data cell as a float; the first cell that is not a number is named by row and column."""
    n_col = len(header)
    values = np.empty((len(lines), n_col))
    for i, (row, line) in enumerate(lines):
        cells = line.split(",")
        if len(cells) != n_col:
            raise DatasetError(f"{path}: row {row}: {len(cells)} values, expected {n_col} (one per header column)",
                               path=path, row=row)
        try:
            values[i] = [float(c) for c in cells]
        except ValueError:
            for j, c in enumerate(cells):
                try:
                    float(c)
                except ValueError:
                    what = "empty value" if not c.strip() else f"value {c.strip()[:40]!r} is not a number"
                    raise DatasetError(f"{path}: row {row}, column '{header[j]}': {what}",
                                       path=path, row=row, column=header[j]) from None
    return values


def read_dataset(path: str | Path, *, ts: float = TS, check_limits: bool = True) -> Dataset:
    path = Path(path)
    text = _read_text(path)
    # Rows are numbered as a spreadsheet shows them (header = row 1); blank lines are skipped.
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]
    if not lines:
        raise DatasetError(f"{path}: empty file; expected a header row with the columns {list(DATASET_COLUMNS)}",
                           path=path, row=1)
    header = [h.strip() for h in lines[0][1].split(",")]
    missing = [c for c in DATASET_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{path}: row 1 (header): missing column(s) {missing}; expected {list(DATASET_COLUMNS)}, "
                           f"found {header[:20]}", path=path, row=1)
    dup = sorted({h for h in header if header.count(h) > 1 and h in DATASET_COLUMNS})
    if dup:
        raise DatasetError(f"{path}: row 1 (header): column(s) {dup} appear more than once", path=path, row=1)
    lines = lines[1:]
    if not lines:
        raise DatasetError(f"{path}: no data rows", path=path)
    raw = _parse_rows(path, lines, header)
    rows = [row for row, _ in lines]
    cols = {name: raw[:, header.index(name)] for name in DATASET_COLUMNS}
    for name, col in cols.items():
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise DatasetError(f"{path}: row {rows[bad[0]]}, column '{name}': value {col[bad[0]]} is not finite",
                               path=path, row=rows[bad[0]], column=name)
    t = cols["t"]
    if len(t) > 1:
        dt = np.diff(t)
        off = np.flatnonzero(np.abs(dt - ts) > TIME_TOL)
        if off.size:
            i = off[0]
            raise DatasetError(
                f"{path}: row {rows[i + 1]}, column 't': time step {dt[i]:.6g} s after t={t[i]:.6g}; "
                f"expected monotonic time at Ts = {ts} s", path=path, row=rows[i + 1], column="t")
    meta = {}
    side = sidecar_path(path)
    if side.is_file():
        meta = read_json(side, "the dataset's sidecar", DatasetError)
        if not isinstance(meta, dict):
            raise DatasetError(f"{side}: the dataset's sidecar must be a JSON object, got {type(meta).__name__}",
                               path=side)
    for name, (lo, hi) in FAR_LIMITS.items():
        col = cols[name]
        bad = np.flatnonzero((col < lo) | (col > hi))
        if bad.size:
            i = bad[0]
            raise DatasetError(f"{path}: row {rows[i]}, column '{name}': value {col[i]:.6g} is far outside what a "
                               f"boat of this kind reaches ([{lo:g}, {hi:g}], {FAR_WHY[name]}); a broken record?",
                               path=path, row=rows[i], column=name)
    if check_limits:
        limits, whose = read_limits(meta, side)
        for name, (lo, hi) in limits.items():
            col = cols[name]
            bad = np.flatnonzero((col < lo - 1e-6) | (col > hi + 1e-6))
            if bad.size:
                i = bad[0]
                raise DatasetError(f"{path}: row {rows[i]}, column '{name}': value {col[i]:.6g} outside the "
                                   f"physical range [{lo}, {hi}] ({whose})", path=path, row=rows[i], column=name)
    return Dataset(
        t=t,
        tau=np.column_stack([cols["F_left"], cols["F_right"]]),
        nu=np.column_stack([cols["u"], cols["v"], cols["r"]]),
        eta=np.column_stack([cols["x"], cols["y"], cols["psi"]]),
        meta=meta,
        path=path,
    )


# ----------------------------------------------------------------------------------------- excitation
# What the thesis excitation gives (`collect`, 40 to 764 s, seeds 0-11, noise 0 and 0.1): thrust std
# 14-21 N per thruster, velocity ranges u 2.6-4.6, v 0.84-2.9, r 1.7-3.5, 80-100 % of rows moving.
# The warning levels sit about 3x or more below that, so the thesis excitation never warns.
STILL_THRUST_STD = 0.01  # [N] a thruster "never moves" below this (1 % of Table 4.1's smallest step, 1.40 N)
WEAK_THRUST_STD = 1.40  # [N] a thruster barely moves: its std is under the smallest nonzero Table 4.1 thrust
STILL_RANGE = 1e-6  # a velocity "never changes" if its range is below this (the CSV keeps 9 digits)
WEAK_RANGE_FRACTION = 0.10  # a velocity is weakly excited if its range is under 10 % of its Table 4.4 span
MOVING_SPEED = 0.05  # [m/s] a row is "moving" if sqrt(u^2 + v^2) exceeds this ...
MOVING_YAW_RATE = 0.05  # [rad/s] ... or |r| exceeds this
WEAK_MOVING_FRACTION = 0.25  # warn if the boat moves in fewer rows than this
MIN_DURATION_S = 30.0  # [s] warn below: ~15 time constants of surge/sway/yaw (Table 4.2: ~1.9 s each)


@dataclass
class ExcitationReport:
    """How well a record excites the boat: numbers, errors (cannot identify) and warnings (weak)."""

    rows: int
    duration_s: float
    thrust_std: dict  # per thruster [N]
    common_std: float  # std of F_left + F_right [N] (drives surge)
    differential_std: float  # std of F_left - F_right [N] (drives yaw)
    velocity_range: dict  # max - min per state, u/v [m/s], r [rad/s]
    moving_fraction: float  # rows with speed > MOVING_SPEED or |r| > MOVING_YAW_RATE
    still: list = field(default_factory=list)  # signals that never move ("F_right", "u", "F_left - F_right", ...)
    weak: list = field(default_factory=list)  # signals that barely move
    errors: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_json(self) -> dict:
        return {"rows": self.rows, "duration_s": self.duration_s, "thrust_std": dict(self.thrust_std),
                "common_std": self.common_std, "differential_std": self.differential_std,
                "velocity_range": dict(self.velocity_range), "moving_fraction": self.moving_fraction,
                "errors": list(self.errors), "warnings": list(self.warnings)}

    def raise_if_errors(self, what: str = "dataset") -> None:
        """ExcitationError: '<what>: cannot identify a model: <every error>'."""
        if self.errors:
            raise ExcitationError(f"{what}: cannot identify a model: " + "; ".join(self.errors))


def _join(items) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _still_message(names, idx, verbs, measure, values, units, first_row, why) -> str:
    """'F_left and F_right never move (thrust std 0 and 0 N, constant 0 and 0 N): <why>'."""
    picked = [names[i] for i in idx]
    one = len(picked) == 1
    spread = _join(f"{values[n]:.3g}" + (f" {units[i]}" if units[i] != units[idx[-1]] else "")
                   for n, i in zip(picked, idx))
    same_unit = f" {units[0]}" if len(set(units)) == 1 else ""
    return (f"{_join(picked)} never {verbs[one]} ({measure} {spread} {units[idx[-1]]}, constant "
            f"{_join(f'{first_row[i]:.4g}' for i in idx)}{same_unit}): " + why.format(it="it" if one else "them"))


def _records(records) -> list:
    if isinstance(records, Dataset) or hasattr(records, "nu"):
        return [records]
    return list(records)


def records_label(records, what: str) -> str:
    """How an error names a training set: its files when read from disk ('a.csv, b.csv'), else `what`."""
    paths = [str(r.path) for r in _records(records) if getattr(r, "path", None) is not None]
    return ", ".join(paths) if paths and len(paths) == len(_records(records)) else what


def _weak_levels(recs) -> tuple[float, dict, str]:
    """The weak-excitation levels for the records' boat: thrust std and (u, v, r) spans.

    The Heron's (Table 4.1 step, Table 4.4 spans) unless the first record's sidecar declares the
    boat's plant_limits: then the thrust level scales with its thrust range and the spans are its
    declared velocity ranges (Table 4.4's when it declares none).
    """
    span, whose = dict(zip(NU_NAMES, NU_MAX - NU_MIN)), "Table 4.4"
    meta = getattr(recs[0], "meta", None) if recs else None
    raw = meta.get("plant_limits") if isinstance(meta, dict) else None
    if not isinstance(raw, dict):
        return WEAK_THRUST_STD, span, whose
    from ..plant.base import PlantLimits

    try:
        lim = PlantLimits.from_dict(raw)
    except (TypeError, ValueError):  # read_dataset reports a bad plant_limits; here the Heron's levels apply
        return WEAK_THRUST_STD, span, whose
    width = float(np.mean(lim.tau_max - lim.tau_min))
    if lim.has_velocity_ranges:
        span, whose = dict(zip(NU_NAMES, lim.nu_max - lim.nu_min)), f"{lim.name}'s declared"
    return WEAK_THRUST_STD * width / (THRUST_MAX - THRUST_MIN), span, whose


def excitation_report(records: Dataset | Sequence[Dataset], ts: float = TS) -> ExcitationReport:
    """Excitation of one record or of a training set of records (pooled): thrust variation per
    thruster, velocity range per state, the fraction of rows moving and the duration."""
    recs = _records(records)
    tau = np.concatenate([np.asarray(r.tau, float).reshape(-1, 2) for r in recs]) if recs else np.zeros((0, 2))
    nu = np.concatenate([np.asarray(r.nu, float).reshape(-1, 3) for r in recs]) if recs else np.zeros((0, 3))
    n = len(tau)
    duration = float(sum(len(r.nu) for r in recs) * ts)
    if n == 0 or not (np.all(np.isfinite(tau)) and np.all(np.isfinite(nu))):
        rep = ExcitationReport(n, duration, {}, 0.0, 0.0, {}, 0.0)
        rep.errors.append("no rows" if n == 0 else "non-finite thrusts or velocities")
        return rep
    f_std = {name: float(np.std(tau[:, i])) for i, name in enumerate(TAU_NAMES)}
    common, diff = float(np.std(tau[:, 0] + tau[:, 1])), float(np.std(tau[:, 0] - tau[:, 1]))
    v_range = {name: float(np.ptp(nu[:, i])) for i, name in enumerate(NU_NAMES)}
    moving = (np.hypot(nu[:, 0], nu[:, 1]) > MOVING_SPEED) | (np.abs(nu[:, 2]) > MOVING_YAW_RATE)
    rep = ExcitationReport(n, duration, f_std, common, diff, v_range, float(np.mean(moving)))

    still_f = [i for i, name in enumerate(TAU_NAMES) if f_std[name] < STILL_THRUST_STD]
    if still_f:
        rep.still += [TAU_NAMES[i] for i in still_f]
        rep.errors.append(_still_message(TAU_NAMES, still_f, ("move", "moves"), "thrust std", f_std, ["N", "N"],
                                         tau[0], "the boat's response to {it} is never measured "
                                                 "(wrong command topic?)"))
    weak_std, span, whose = _weak_levels(recs)
    for name, s in f_std.items():
        if STILL_THRUST_STD <= s < weak_std:
            rep.weak.append(name)
            rep.warnings.append(f"{name} barely moves (thrust std {s:.3g} N < {weak_std:.3g} N)")
    if not rep.still:  # both move: do they ever move apart, and ever move together?
        for name, s, drives in (("F_left + F_right", common, "surge"), ("F_left - F_right", diff, "yaw rate")):
            if s < STILL_THRUST_STD:
                rep.still.append(name)
                rep.errors.append(f"{name} never changes (std {s:.3g} N): {drives} is never excited by the thrusters")
    units = {"u": "m/s", "v": "m/s", "r": "rad/s"}
    still_v = [i for i, name in enumerate(NU_NAMES) if v_range[name] < STILL_RANGE]
    if still_v:
        rep.still += [NU_NAMES[i] for i in still_v]
        rep.errors.append(_still_message(NU_NAMES, still_v, ("change", "changes"), "range", v_range,
                                         [units[n] for n in NU_NAMES], nu[0],
                                         "no response is measured (wrong odometry topic?)"))
    for name, rng in v_range.items():
        if STILL_RANGE <= rng < WEAK_RANGE_FRACTION * span[name]:
            rep.weak.append(name)
            rep.warnings.append(f"{name} barely changes (range {rng:.3g} {units[name]} < {WEAK_RANGE_FRACTION:.0%} "
                                f"of its {whose} span {span[name]:.2f})")
    if not moving.any() and len(still_v) < 3:
        rep.errors.append(f"the boat never moves (speed <= {MOVING_SPEED} m/s and |r| <= {MOVING_YAW_RATE} rad/s "
                          f"in every row)")
    elif rep.moving_fraction < WEAK_MOVING_FRACTION:
        rep.warnings.append(f"the boat moves in only {rep.moving_fraction:.0%} of the rows "
                            f"(< {WEAK_MOVING_FRACTION:.0%}; speed > {MOVING_SPEED} m/s or |r| > "
                            f"{MOVING_YAW_RATE} rad/s)")
    if duration < MIN_DURATION_S:
        rep.warnings.append(f"the record is short: {duration:.1f} s < {MIN_DURATION_S:g} s")
    return rep


def check_dataset(path: str | Path, *, ts: float = TS) -> tuple[Dataset, ExcitationReport]:
    """The backend of `dataset check`: read (DatasetError on a bad file) and report the excitation.

    An ExcitationError if the record cannot identify a model; the report's warnings otherwise.
    """
    ds = read_dataset(path, ts=ts)
    rep = excitation_report(ds, ts=ts)
    rep.raise_if_errors(str(path))
    return ds, rep

"""The identification dataset: one row per Ts with t, F_left, F_right, u, v, r, x, y, psi.

A CSV plus a JSON sidecar (`<name>.json`) that records how it was made. Reading checks the
columns, finiteness, the time grid and the physical limits, and names file, row and column
of the first problem it finds.
"""
from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import DATASET_COLUMNS, THRUST_MAX, THRUST_MIN, TS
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


class DatasetError(ValueError):
    """A dataset file that cannot be used, with file, row and column in the message."""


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


def read_dataset(path: str | Path, *, ts: float = TS, check_limits: bool = True) -> Dataset:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a text CSV ({exc})") from None
    header = [h.strip() for h in header]
    missing = [c for c in DATASET_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{path}: row 1 (header): missing column(s) {missing}; expected {list(DATASET_COLUMNS)}, found {header}")
    try:
        raw = np.genfromtxt(path, delimiter=",", skip_header=1, dtype=float, invalid_raise=True, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"{path}: malformed CSV ({exc})") from None
    if raw.size == 0:
        raise DatasetError(f"{path}: no data rows")
    if raw.shape[1] != len(header):
        raise DatasetError(f"{path}: {raw.shape[1]} values per row but {len(header)} columns in the header")
    cols = {name: raw[:, header.index(name)] for name in DATASET_COLUMNS}
    for name, col in cols.items():
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise DatasetError(f"{path}: row {bad[0] + 2}, column '{name}': value is not finite")
    t = cols["t"]
    if len(t) > 1:
        dt = np.diff(t)
        off = np.flatnonzero(np.abs(dt - ts) > TIME_TOL)
        if off.size:
            i = off[0]
            raise DatasetError(
                f"{path}: row {i + 3}, column 't': time step {dt[i]:.6g} s after t={t[i]:.6g}; "
                f"expected monotonic time at Ts = {ts} s")
    if check_limits:
        for name, (lo, hi) in READ_LIMITS.items():
            col = cols[name]
            bad = np.flatnonzero((col < lo - 1e-6) | (col > hi + 1e-6))
            if bad.size:
                i = bad[0]
                raise DatasetError(f"{path}: row {i + 2}, column '{name}': value {col[i]:.6g} outside the "
                                   f"physical range [{lo}, {hi}]")
    meta = {}
    side = sidecar_path(path)
    if side.is_file():
        meta = read_json(side, "the dataset's sidecar", DatasetError)
    return Dataset(
        t=t,
        tau=np.column_stack([cols["F_left"], cols["F_right"]]),
        nu=np.column_stack([cols["u"], cols["v"], cols["r"]]),
        eta=np.column_stack([cols["x"], cols["y"], cols["psi"]]),
        meta=meta,
        path=path,
    )

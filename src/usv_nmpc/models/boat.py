"""The boat a model was identified on, as recorded in its model folder (model.json "boat").

Every model reads it from its training data's sidecar (`plant_limits`, written by `collect`):
- thrust bounds per thruster and (u, v, r) ranges the boat declares, or else the ranges seen in
  the training data ("data"); a dataset without the key (hand-made, older, a bag) is taken to
  be the built-in Heron's (thesis Tables 4.1 / 4.4, as before plant limits existed);
- the networks' normalization (eqs. 4.3-4.6) uses the declared ranges as they are (the Heron:
  Table 4.4), data-derived ones widened by DATA_MARGIN of their width on each side;
- the NMPC's input bounds and the velocity tasks' scale come from here (control/, experiments/);
- the boat's measured capability (sidecar `capability`, data/capability.py) travels with it, for the
  missions' fit to the boat.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..config import NU_NAMES, TAU_NAMES, THRUST_MAX, THRUST_MIN
from ..data.capability import BoatCapability
from ..data.normalization import MinMaxScaler, Normalization
from ..plant.base import PlantLimits
from ..plant.heron import HERON_LIMITS

# Data-derived normalization ranges are widened by this fraction of their width on each side: a
# closed loop or another record leaves the training range a little, and tanh/LSTM inputs should
# stay inside [-1, 1] there (our choice; the thesis normalizes with Table 4.4's declared limits).
DATA_MARGIN = 0.10

DECLARED, DATA, ASSUMED = "declared", "data", "assumed the Heron (no plant_limits in the dataset's sidecar)"


@dataclass(frozen=True)
class BoatRecord:
    """Which boat a model knows: its limits and where each range came from."""

    name: str
    thrust: tuple[tuple[float, float], tuple[float, float]]  # (F_left, F_right) [N]: (min, max)
    velocity: tuple[tuple[float, float], ...]  # (u, v, r): (min, max) [m/s, m/s, rad/s]
    thrust_source: str = DECLARED
    velocity_source: str = DECLARED
    limits: PlantLimits | None = None  # what the boat declared (None: nothing)
    capability: BoatCapability | None = None  # what it was measured to do (None: not recorded)

    # ---- derived
    @property
    def thrust_bounds(self) -> tuple:
        """The NMPC's input bounds [N]: (min, max), each one value when both thrusters share it, else a
        (F_left, F_right) pair (each thruster bounded by its own range)."""
        (l0, l1), (r0, r1) = self.thrust
        lo = float(l0) if l0 == r0 else (float(l0), float(r0))
        hi = float(l1) if l1 == r1 else (float(l1), float(r1))
        return lo, hi

    @property
    def nu_min(self) -> np.ndarray:
        return np.array([r[0] for r in self.velocity])

    @property
    def nu_max(self) -> np.ndarray:
        return np.array([r[1] for r in self.velocity])

    @property
    def is_heron(self) -> bool:
        """The thesis's boat with the thesis's limits (the built-in plant, or a dataset without limits)."""
        return (self.thrust == (HERON_LIMITS.F_left, HERON_LIMITS.F_right)
                and self.velocity == (HERON_LIMITS.u, HERON_LIMITS.v, HERON_LIMITS.r))

    @property
    def hull(self) -> tuple[float, float] | None:
        lim = self.limits
        if lim is None or lim.hull_length is None or lim.hull_beam is None:
            return None
        return lim.hull_length, lim.hull_beam

    def normalization(self) -> Normalization:
        """Min-max scalers: declared ranges as they are, data-derived ones widened by DATA_MARGIN."""
        def scaler(ranges, source):
            lo = np.array([r[0] for r in ranges], float)
            hi = np.array([r[1] for r in ranges], float)
            if source == DATA:
                w = np.maximum(hi - lo, 1e-6)
                lo, hi = lo - DATA_MARGIN * w, hi + DATA_MARGIN * w
            return MinMaxScaler(tuple(map(float, lo)), tuple(map(float, hi)))

        return Normalization(scaler(self.velocity, self.velocity_source), scaler(self.thrust, self.thrust_source))

    def normalization_note(self) -> str:
        parts = []
        for what, src in (("velocities", self.velocity_source), ("thrusts", self.thrust_source)):
            parts.append(f"{what}: {'training data range widened by ' + format(DATA_MARGIN, '.0%') + ' each side'}"
                         if src == DATA else f"{what}: {src} ranges")
        return "; ".join(parts)

    def describe(self) -> str:
        """One line for reports: the boat and its limits."""
        (l0, l1), (r0, r1) = self.thrust
        th = f"F_left [{l0:g}, {l1:g}] N, F_right [{r0:g}, {r1:g}] N" if self.thrust[0] != self.thrust[1] \
            else f"thrust [{l0:g}, {l1:g}] N per thruster"
        vel = ", ".join(f"{n} [{lo:.2f}, {hi:.2f}]" for n, (lo, hi) in zip(NU_NAMES, self.velocity))
        hull = f"; hull {self.hull[0]:g} x {self.hull[1]:g} m" if self.hull else ""
        src = "" if self.thrust_source == self.velocity_source == DECLARED else \
            f" (thrust {self.thrust_source}, velocities {self.velocity_source})"
        return f"{self.name}: {th}; {vel} (m/s, m/s, rad/s){hull}{src}"

    # ---- JSON
    def to_dict(self) -> dict:
        return {"name": self.name, "thrust": {n: list(r) for n, r in zip(TAU_NAMES, self.thrust)},
                "velocity": {n: list(r) for n, r in zip(NU_NAMES, self.velocity)},
                "thrust_source": self.thrust_source, "velocity_source": self.velocity_source,
                "plant_limits": None if self.limits is None else self.limits.to_dict(),
                "normalization_margin": DATA_MARGIN if DATA in (self.thrust_source, self.velocity_source) else 0.0,
                "capability": None if self.capability is None else self.capability.to_dict()}

    @classmethod
    def from_dict(cls, d: dict, where: str = "model.json") -> "BoatRecord":
        try:
            lim, cap = d.get("plant_limits"), d.get("capability")
            return cls(name=str(d["name"]), thrust=tuple(_pair(d["thrust"][n]) for n in TAU_NAMES),
                       velocity=tuple(_pair(d["velocity"][n]) for n in NU_NAMES),
                       thrust_source=str(d["thrust_source"]), velocity_source=str(d["velocity_source"]),
                       limits=None if lim is None else PlantLimits.from_dict(lim),
                       capability=None if cap is None else BoatCapability.from_dict(cap))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: invalid 'boat' record ({type(exc).__name__}: {exc})") from None


def _pair(v) -> tuple[float, float]:
    lo, hi = (float(x) for x in v)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"range {v} must be finite with min < max")
    return lo, hi


def _data_range(cols: np.ndarray) -> tuple[tuple[float, float], ...]:
    lo, hi = cols.min(axis=0), cols.max(axis=0)
    return tuple((float(a), float(b) if b > a else float(a) + 1e-6) for a, b in zip(lo, hi))


HERON_RECORD = BoatRecord(HERON_LIMITS.name, (HERON_LIMITS.F_left, HERON_LIMITS.F_right),
                          (HERON_LIMITS.u, HERON_LIMITS.v, HERON_LIMITS.r), limits=HERON_LIMITS)


def recorded_limits(ds) -> tuple[bool, PlantLimits | None]:
    """(the sidecar says, its limits): (False, None) when the dataset has no plant_limits key."""
    meta = getattr(ds, "meta", None) or {}
    if "plant_limits" not in meta:
        return False, None
    raw = meta["plant_limits"]
    if raw is None:
        return True, None
    where = getattr(ds, "path", None)
    try:
        return True, PlantLimits.from_dict(raw)
    except ValueError as exc:
        raise ValueError(f"{where or 'dataset'} sidecar: plant_limits: {exc}") from None


def recorded_capability(records) -> BoatCapability | None:
    """The capability recorded in the first sidecar that has one (data/capability.py), else None."""
    for ds in records:
        raw = (getattr(ds, "meta", None) or {}).get("capability")
        if raw is not None:
            try:
                return BoatCapability.from_dict(raw)
            except ValueError as exc:
                raise ValueError(f"{getattr(ds, 'path', None) or 'dataset'} sidecar: {exc}") from None
    return None


def boat_from_data(datasets: Sequence, warn: bool = True) -> BoatRecord:
    """The boat of a training set: declared limits from the sidecar, else ranges from the rows; the
    capability its sidecar records."""
    records = list(datasets) if isinstance(datasets, (list, tuple)) else [datasets]
    return replace(_boat_from_data(records, warn), capability=recorded_capability(records))


def _boat_from_data(records: list, warn: bool) -> BoatRecord:
    said = [recorded_limits(ds) for ds in records]
    known = [lim for has, lim in said if has]
    if not known and not any(has for has, _ in said):
        base = HERON_RECORD
        return BoatRecord(base.name, base.thrust, base.velocity, ASSUMED, ASSUMED, HERON_LIMITS)
    lims = {None if lim is None else _bounds_key(lim) for lim in known}
    if len(lims) > 1:
        names = sorted({"no limits" if lim is None else lim.name for lim in known})
        raise ValueError(f"the training records come from boats with different limits ({', '.join(names)}); "
                         "train on records of one boat")
    lim = known[0] if known else None
    nu = np.concatenate([np.asarray(ds.nu, float) for ds in records])
    tau = np.concatenate([np.asarray(ds.tau, float) for ds in records])
    if lim is None:
        if warn:
            warnings.warn("the plant declares no limits: thrust and velocity ranges (normalization, NMPC bounds) "
                          f"come from the training data (normalization widened by {DATA_MARGIN:.0%} each side)",
                          stacklevel=4)
        return BoatRecord("boat without declared limits", _data_range(tau), _data_range(nu), DATA, DATA, None)
    if lim.has_velocity_ranges:
        return BoatRecord(lim.name, (lim.F_left, lim.F_right), (lim.u, lim.v, lim.r), limits=lim)
    return BoatRecord(lim.name, (lim.F_left, lim.F_right), _data_range(nu), DECLARED, DATA, lim)


def _bounds_key(lim: PlantLimits) -> tuple:
    return (lim.F_left, lim.F_right, lim.u, lim.v, lim.r)


def check_same_boat(model_boat: BoatRecord | None, limits: PlantLimits | None, what: str, model: str = "model") -> None:
    """Refuse data or a plant whose declared bounds differ from the boat the model was identified on."""
    if model_boat is None or model_boat.limits is None or limits is None:
        return  # nothing declared on one side: nothing to compare
    a, b = model_boat.limits, limits
    if (a.F_left, a.F_right) != (b.F_left, b.F_right) or (
            a.has_velocity_ranges and b.has_velocity_ranges and (a.u, a.v, a.r) != (b.u, b.v, b.r)):
        raise ValueError(f"{model} was identified on {a.name} (thrust {list(a.F_left)} / {list(a.F_right)} N, "
                         f"u {a.u}, v {a.v}, r {a.r}) but {what} is {b.name} (thrust {list(b.F_left)} / "
                         f"{list(b.F_right)} N, u {b.u}, v {b.v}, r {b.r}): its normalization and bounds do not "
                         "fit that boat; identify a model on data from it")


def check_data_boat(model_boat: BoatRecord | None, ds, what: str, model: str = "model") -> None:
    has, lim = recorded_limits(ds)
    if has:
        check_same_boat(model_boat, lim, f"{what} ({getattr(ds, 'path', None) or 'dataset'})", model)


def model_boat(model) -> BoatRecord:
    """The boat recorded with a model (the Heron for a model without a record)."""
    rec = getattr(model, "boat", None)
    return rec if isinstance(rec, BoatRecord) else HERON_RECORD


def thrust_bounds(model) -> tuple[float, float]:
    """NMPC input bounds [N] for a model: its boat's (the Heron's Table 4.1 without a record)."""
    rec = getattr(model, "boat", None)
    return rec.thrust_bounds if isinstance(rec, BoatRecord) else (THRUST_MIN, THRUST_MAX)

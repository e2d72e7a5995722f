"""A boat's capability, measured: how fast it goes and turns, from short step tests on the plant.

`measure_capability(plant)` holds constant thrusts at the boat's declared bounds and records the
noise-free velocities (the measured ones where the plant has no truth) until they settle:

- ahead: from rest, both thrusters at their upper bound: the top speed ahead and the largest surge
  acceleration;
- astern: from the top speed, both at their lower bound: the largest deceleration and the top
  speed astern;
- spin: from rest, opposed thrusts with zero net surge force: the largest yaw rate at rest and the
  largest yaw acceleration (spinning up counter-clockwise from rest);
- turns: from the top speed, one thruster at its upper bound and the other stepped down to its
  lower bound: the steady (surge, sway, yaw rate) of ever harder turns. `yaw_rate_at(u)` and
  `turning_radius_at(u)` read the largest yaw rate at a surge speed, and the radius there, off it.
  Both directions are tested; a boat whose hardest turn clockwise mirrors the counter-clockwise
  one within 1 % is taken as symmetric and its clockwise curve is the mirror image.

Only for simulators: it drives the boat full ahead and full astern. A real boat's capability comes
from its data (`capability_from_data`: the envelope of what the record shows, a lower bound) or
from the user (`BoatCapability.from_dict`). It is recorded with the dataset (sidecar key
`capability`) and read from there by the weights, tasks and missions, like the boat's limits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..plant.base import check_observation, plant_limits

SETTLE_WINDOW_S = 2.0  # [s] a test has settled when the last 2 s of u, v, r each vary less than ...
SETTLE_ABS = 0.005  # ... 0.005 m/s (rad/s) ...
SETTLE_REL = 0.01  # ... plus 1 % of their mean there
MIN_TEST_S = 6.0  # [s] shortest test (the thruster lag and the first response)
MAX_TEST_S = 40.0  # [s] longest test; the Heron settles in ~15 s, a slow boat gets a note
TURN_STEPS = 8  # inner-thruster levels of the turn curve, upper to lower bound
SYMMETRY_TOL = 0.01  # clockwise hardest turn within 1 % of the mirrored counter-clockwise one: symmetric
MEASURED, DATA, GIVEN = "step tests", "data", "given"
CAPABILITY_TESTS = 2  # version of the step tests above: bump when they change (it keys the study's data stage)
_SOURCES = (MEASURED, DATA, GIVEN)


@dataclass(frozen=True)
class TurnPoint:
    """One steady turn: the velocities it settles at and the thrusts held."""

    u: float  # surge [m/s]
    v: float  # sway [m/s]
    r: float  # yaw rate [rad/s], counter-clockwise positive
    F_left: float  # [N]
    F_right: float  # [N]

    @property
    def radius(self) -> float:
        """Radius of the path over ground [m] (inf when the boat does not turn)."""
        return math.hypot(self.u, self.v) / abs(self.r) if self.r else math.inf

    def to_dict(self) -> dict:
        return {"u": self.u, "v": self.v, "r": self.r, "F_left": self.F_left, "F_right": self.F_right}


def _turns(raw, key: str) -> tuple[TurnPoint, ...]:
    if not isinstance(raw, (list, tuple)):
        raise ValueError(f"capability: '{key}' must be a list of turns {{u, v, r, F_left, F_right}}")
    out = []
    for i, d in enumerate(raw):
        if not isinstance(d, dict) or set(d) != {"u", "v", "r", "F_left", "F_right"}:
            raise ValueError(f"capability: {key}[{i}] must have exactly u, v, r, F_left, F_right, got {d!r}")
        vals = {k: float(d[k]) for k in d}
        if not all(math.isfinite(x) for x in vals.values()):
            raise ValueError(f"capability: {key}[{i}] holds a non-finite number: {d!r}")
        out.append(TurnPoint(**vals))
    return tuple(out)


@dataclass(frozen=True)
class BoatCapability:
    """What the boat can do; speeds and rates as magnitudes, turns as measured (see the module docstring)."""

    top_speed_ahead: float  # [m/s] settled surge, both thrusters at their upper bound
    top_speed_astern: float  # [m/s] settled surge astern (magnitude), both at their lower bound
    max_acceleration: float  # [m/s^2] largest surge acceleration, full ahead from rest
    max_deceleration: float  # [m/s^2] largest surge deceleration (magnitude), full astern from the top speed
    yaw_rate_at_rest: float  # [rad/s] spinning on the spot, the slower of the two directions
    max_yaw_acceleration: float | None = None  # [rad/s^2] spinning up from rest (None: not measured)
    turns_left: tuple[TurnPoint, ...] = ()  # steady counter-clockwise turns, from gentle to hardest
    turns_right: tuple[TurnPoint, ...] = ()  # clockwise (r < 0)
    source: str = MEASURED  # "step tests", "data" or "given"
    notes: tuple[str, ...] = ()  # what a reader should know (unsettled tests, a mirrored curve, ...)
    tests: dict = field(default_factory=dict)  # how it was measured: thrusts, durations

    def __post_init__(self):
        for name in ("top_speed_ahead", "top_speed_astern", "max_acceleration", "max_deceleration",
                     "yaw_rate_at_rest"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"capability: {name} must be a finite magnitude >= 0, got {val}")
            object.__setattr__(self, name, val)
        if self.max_yaw_acceleration is not None:
            val = float(self.max_yaw_acceleration)
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"capability: max_yaw_acceleration must be a finite magnitude >= 0, got {val}")
            object.__setattr__(self, "max_yaw_acceleration", val)
        if self.source not in _SOURCES:
            raise ValueError(f"capability: source must be one of {list(_SOURCES)}, got {self.source!r}")
        object.__setattr__(self, "turns_left", tuple(self.turns_left))
        object.__setattr__(self, "turns_right", tuple(self.turns_right))
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))

    # ---- reading the turn curve
    def _curve(self, turns, sign: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, |v|, |r|) points, ascending in u: the spin at rest, the turns, the straight run at top speed."""
        pts = [(0.0, 0.0, self.yaw_rate_at_rest)]
        pts += [(t.u, abs(t.v), max(0.0, sign * t.r)) for t in turns if t.u >= 0.0]
        pts.append((self.top_speed_ahead, 0.0, 0.0))
        pts.sort(key=lambda p: p[0])
        arr = np.array(pts, dtype=float)
        return arr[:, 0], arr[:, 1], arr[:, 2]

    def yaw_rate_at(self, u: float) -> float:
        """The largest steady yaw rate [rad/s] at surge speed u [m/s], in the weaker direction
        (interpolated along the turn curve; 0 at and beyond the top speed)."""
        u = float(u)
        if u >= self.top_speed_ahead:
            return 0.0
        rates = []
        for turns, sign in ((self.turns_left, 1.0), (self.turns_right, -1.0)):
            us, _, rs = self._curve(turns, sign)
            rates.append(float(np.interp(max(u, 0.0), us, rs)))
        return min(rates)

    def sway_at(self, u: float) -> float:
        """Sway speed [m/s] (magnitude) of the tightest steady turn at surge speed u, the larger of the two directions."""
        u = max(float(u), 0.0)
        return max(float(np.interp(u, *self._curve(turns, sign)[:2]))
                   for turns, sign in ((self.turns_left, 1.0), (self.turns_right, -1.0)))

    def turning_radius_at(self, u: float) -> float:
        """Radius [m] of the tightest steady turn at surge speed u (over ground, sway included), weaker direction."""
        r = self.yaw_rate_at(u)
        return math.hypot(float(u), self.sway_at(u)) / r if r > 0.0 else math.inf

    def at_speed(self, u: float) -> dict:
        """{"u", "yaw_rate", "turning_radius"} at surge speed u (for reports and records)."""
        return {"u": float(u), "yaw_rate": self.yaw_rate_at(u), "turning_radius": self.turning_radius_at(u)}

    def describe(self) -> str:
        """One line for reports."""
        return (f"top speed {self.top_speed_ahead:.2f} m/s ahead, {self.top_speed_astern:.2f} m/s astern; surge "
                f"acceleration up to {self.max_acceleration:.2f} m/s^2, deceleration {self.max_deceleration:.2f} m/s^2; "
                f"yaw rate at rest {self.yaw_rate_at_rest:.3f} rad/s ({self.source})")

    # ---- JSON
    def to_dict(self) -> dict:
        return {"top_speed_ahead": self.top_speed_ahead, "top_speed_astern": self.top_speed_astern,
                "max_acceleration": self.max_acceleration, "max_deceleration": self.max_deceleration,
                "yaw_rate_at_rest": self.yaw_rate_at_rest,
                **({} if self.max_yaw_acceleration is None else {"max_yaw_acceleration": self.max_yaw_acceleration}),
                "turns_left": [t.to_dict() for t in self.turns_left],
                "turns_right": [t.to_dict() for t in self.turns_right],
                "source": self.source, "notes": list(self.notes), "tests": dict(self.tests)}

    @classmethod
    def from_dict(cls, d: dict) -> "BoatCapability":
        """Inverse of to_dict; an unknown key or a bad value raises ValueError naming it. A user's
        capability needs the five magnitudes; turns are optional (without them the yaw rate falls
        linearly from the rate at rest to 0 at the top speed)."""
        if not isinstance(d, dict):
            raise ValueError(f"capability must be a JSON object, got {type(d).__name__}")
        scalars = ("top_speed_ahead", "top_speed_astern", "max_acceleration", "max_deceleration", "yaw_rate_at_rest")
        known = set(scalars) | {"max_yaw_acceleration", "turns_left", "turns_right", "source", "notes", "tests"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"capability: unknown key(s) {unknown}; expected {sorted(known)}")
        missing = [k for k in scalars if k not in d]
        if missing:
            raise ValueError(f"capability: missing key(s) {missing}")
        try:
            vals = {k: float(d[k]) for k in scalars}
        except (TypeError, ValueError):
            raise ValueError(f"capability: {', '.join(scalars)} must be numbers") from None
        yaw_acc = d.get("max_yaw_acceleration")
        try:
            yaw_acc = None if yaw_acc is None else float(yaw_acc)
        except (TypeError, ValueError):
            raise ValueError(f"capability: max_yaw_acceleration must be a number, got {yaw_acc!r}") from None
        notes = d.get("notes", ())
        if isinstance(notes, str) or not isinstance(notes, (list, tuple)):
            raise ValueError("capability: 'notes' must be a list of strings")
        return cls(**vals, max_yaw_acceleration=yaw_acc, turns_left=_turns(d.get("turns_left", []), "turns_left"),
                   turns_right=_turns(d.get("turns_right", []), "turns_right"), source=d.get("source", GIVEN),
                   notes=tuple(notes), tests=dict(d.get("tests") or {}))


# ----------------------------------------------------------------------------- step tests
def _speed(obs) -> np.ndarray:
    nu = np.asarray(getattr(obs, "true_nu", None) if getattr(obs, "true_nu", None) is not None else obs.nu, float)
    return nu if np.all(np.isfinite(nu)) else np.asarray(obs.nu, float)


class _Tester:
    """Holds thrusts on one plant and keeps the velocities of every step."""

    def __init__(self, plant):
        self.plant, self.ts = plant, float(plant.ts)
        self.unsettled: list[str] = []
        self.seconds = 0.0
        self.k = 0
        self.t_prev = None

    def reset(self) -> np.ndarray:
        obs = self.plant.reset()
        check_observation(obs)
        self.t_prev = float(obs.t)
        return _speed(obs)

    def hold(self, tau, what: str, *, fixed_s: float | None = None) -> np.ndarray:
        """(n, 3) velocities after each step of holding tau, until settled (or fixed_s seconds)."""
        tau = np.asarray(tau, float)
        win = max(1, int(round(SETTLE_WINDOW_S / self.ts)))
        n_max = int(round((fixed_s or MAX_TEST_S) / self.ts))
        n_min = n_max if fixed_s else int(round(MIN_TEST_S / self.ts))
        rows = []
        settled = False
        for k in range(n_max):
            obs = self.plant.step(tau)
            check_observation(obs, step=self.k, prev_t=self.t_prev)
            self.k += 1
            self.t_prev = float(obs.t)
            rows.append(_speed(obs))
            if k + 1 >= n_min and (k + 1) % win == 0:
                tail = np.asarray(rows[-win:])
                if np.all(np.ptp(tail, axis=0) <= SETTLE_ABS + SETTLE_REL * np.abs(tail.mean(axis=0))):
                    settled = True
                    if not fixed_s:
                        break
        tail = np.asarray(rows[-win:])
        if not settled and not np.all(np.ptp(tail, axis=0) <= SETTLE_ABS + SETTLE_REL * np.abs(tail.mean(axis=0))):
            self.unsettled.append(what)
        self.seconds += len(rows) * self.ts
        return np.asarray(rows)

    def steady(self, rows: np.ndarray) -> np.ndarray:
        """Mean (u, v, r) over the settle window; each column averaged on its own, as measure_top_speed does."""
        tail = np.asarray(rows[-max(1, int(round(SETTLE_WINDOW_S / self.ts))):])
        return np.array([np.ascontiguousarray(tail[:, j]).mean() for j in range(tail.shape[1])])


def _turn_curve(tester: _Tester, outer: int, lo: np.ndarray, hi: np.ndarray) -> list[TurnPoint]:
    """From the top speed: thruster `outer` (1 right: counter-clockwise, 0 left: clockwise) at its upper
    bound, the other stepped from its upper to its lower bound; the steady turn of each level."""
    inner = 1 - outer
    tester.reset()
    tester.hold(hi, "ahead (before the turns)")
    out = []
    for j in range(1, TURN_STEPS + 1):
        tau = hi.copy()
        tau[inner] = lo[inner] if j == TURN_STEPS else hi[inner] - j / TURN_STEPS * (hi[inner] - lo[inner])
        nu = tester.steady(tester.hold(tau, f"turn F_left={tau[0]:.4g} N, F_right={tau[1]:.4g} N"))
        out.append(TurnPoint(float(nu[0]), float(nu[1]), float(nu[2]), float(tau[0]), float(tau[1])))
    return out


def _mirror(turns) -> tuple[TurnPoint, ...]:
    return tuple(TurnPoint(t.u, -t.v, -t.r, t.F_right, t.F_left) for t in turns)


def measure_capability(plant, *, top_speed_s: float = 30.0) -> BoatCapability:
    """Step tests on `plant` (a simulator: it is driven full ahead and full astern); see the module docstring.

    The ahead test lasts top_speed_s as `top_speed.measure_top_speed` does, so both give one top speed.
    """
    lim = plant_limits(plant)
    if lim is None:
        raise ValueError("the plant declares no thrust limits: its capability cannot be measured at full thrust; "
                         "it comes from the data")
    lo, hi = lim.tau_min.astype(float), lim.tau_max.astype(float)
    t = _Tester(plant)
    t.reset()
    ahead = t.hold(hi, "ahead", fixed_s=top_speed_s)
    top = float(t.steady(ahead)[0])
    u0 = np.concatenate([[0.0], ahead[:, 0]])
    accel = float(np.max(np.diff(u0)) / t.ts)
    astern = t.hold(lo, "astern")
    ua = np.concatenate([[ahead[-1, 0]], astern[:, 0]])
    decel = float(-np.min(np.diff(ua)) / t.ts)
    top_astern = float(-t.steady(astern)[0])
    # spin on the spot: zero net surge force, the largest opposed thrusts both thrusters can make
    a = min(hi[1], -lo[0])
    b = min(hi[0], -lo[1])
    t.reset()
    rows_ccw = t.hold((-a, a), "spin counter-clockwise")
    rows_cw = t.hold((b, -b), "spin clockwise")
    spin_ccw, spin_cw = t.steady(rows_ccw), t.steady(rows_cw)
    # the spin-up from rest (the clockwise spin starts from the counter-clockwise one: a reversal, not a spin-up)
    yaw_acc = float(np.max(np.diff(np.concatenate([[0.0], rows_ccw[:, 2]])))) / t.ts
    left = _turn_curve(t, 1, lo, hi)
    t.reset()
    cw = t.steady(t.hold((hi[0], lo[1]), "hardest clockwise turn"))
    hard = left[-1]
    notes = []
    if (abs(abs(cw[2]) - hard.r) <= SYMMETRY_TOL * abs(hard.r) and abs(cw[0] - hard.u) <= SYMMETRY_TOL * max(abs(hard.u), 0.1)
            and lo[0] == lo[1] and hi[0] == hi[1]):
        right = _mirror(left)
        notes.append("clockwise turns mirrored from the counter-clockwise ones (the hardest turns agree within "
                     f"{SYMMETRY_TOL:.0%})")
    else:
        right = tuple(_turn_curve(t, 0, lo, hi))
    if t.unsettled:
        notes.append(f"not settled within {MAX_TEST_S:g} s: " + "; ".join(t.unsettled))
    return BoatCapability(top_speed_ahead=top, top_speed_astern=max(0.0, top_astern), max_acceleration=max(0.0, accel),
                          max_deceleration=max(0.0, decel),
                          yaw_rate_at_rest=float(min(abs(spin_ccw[2]), abs(spin_cw[2]))),
                          max_yaw_acceleration=max(0.0, yaw_acc),
                          turns_left=tuple(left), turns_right=right, source=MEASURED, notes=tuple(notes),
                          tests={"thrust_min": lo.tolist(), "thrust_max": hi.tolist(), "ahead_s": top_speed_s,
                                 "spin_thrust": [float(a), float(b)], "turn_steps": TURN_STEPS,
                                 "simulated_s": round(t.seconds, 1)})


# ----------------------------------------------------------------------------- from data
SMOOTH_S = 0.5  # [s] moving average before the extremes of a record (measurement noise)
DATA_BINS = 8  # surge bins of the yaw-rate envelope


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    k = np.ones(n) / n
    return np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, x)


def capability_from_data(datasets, ts: float | None = None) -> BoatCapability:
    """The envelope of what the records show (velocities smoothed over SMOOTH_S): a lower bound of the
    boat's capability, for a boat that is not driven full ahead to measure it (a real boat)."""
    from ..config import TS

    recs = list(datasets) if isinstance(datasets, (list, tuple)) else [datasets]
    ts = TS if ts is None else float(ts)
    n = max(1, int(round(SMOOTH_S / ts)))
    nus = [_smooth(np.asarray(d.nu, float), n) for d in recs]
    taus = [np.asarray(d.tau, float)[n - 1:] if n > 1 else np.asarray(d.tau, float) for d in recs]
    nu = np.concatenate(nus)
    tau = np.concatenate(taus)
    du = np.concatenate([np.diff(x[:, 0]) / ts for x in nus if len(x) > 1] or [np.zeros(1)])
    top, astern = float(max(nu[:, 0].max(), 0.0)), float(max(-nu[:, 0].min(), 0.0))
    slow = np.abs(nu[:, 0]) <= 0.1 * max(top, 1e-6)
    rest = float(np.abs(nu[slow, 2]).max()) if slow.any() else 0.0
    turns = {1.0: [], -1.0: []}
    edges = np.linspace(0.0, top, DATA_BINS + 1)
    for a, b in zip(edges[:-1], edges[1:]):
        m = (nu[:, 0] > a) & (nu[:, 0] <= b)
        for sign in (1.0, -1.0):
            sel = np.flatnonzero(m & (sign * nu[:, 2] > 0))
            if sel.size:
                i = sel[np.argmax(sign * nu[sel, 2])]
                turns[sign].append(TurnPoint(float(nu[i, 0]), float(nu[i, 1]), float(nu[i, 2]),
                                             float(tau[i, 0]), float(tau[i, 1])))
    dr = np.concatenate([np.abs(np.diff(x[:, 2])) / ts for x in nus if len(x) > 1] or [np.zeros(1)])
    return BoatCapability(top_speed_ahead=top, top_speed_astern=astern, max_acceleration=float(max(du.max(), 0.0)),
                          max_deceleration=float(max(-du.min(), 0.0)), yaw_rate_at_rest=rest,
                          max_yaw_acceleration=float(dr.max()),
                          turns_left=tuple(turns[1.0]), turns_right=tuple(turns[-1.0]), source=DATA,
                          notes=(f"from {len(nu)} rows of data (velocities averaged over {SMOOTH_S:g} s): what the "
                                 "record shows, a lower bound of what the boat can do",),
                          tests={"rows": int(len(nu)), "smooth_s": SMOOTH_S})


def capability_for(plant_spec: str, plant_args=None, *, seed: int = 0, data=None) -> BoatCapability | None:
    """The study's way to the capability: a simulator is measured on a fresh plant; a real boat
    (ws://) is never driven full ahead unasked: its capability comes from `data` (None without)."""
    from ..plant.factory import make_plant

    if str(plant_spec).startswith("ws://"):
        return None if data is None else capability_from_data(data)
    boat = make_plant(plant_spec, plant_args, seed=seed)
    try:
        return measure_capability(boat)
    except ValueError:  # no declared thrust limits: the data's envelope
        return None if data is None else capability_from_data(data)
    finally:
        getattr(boat, "close", lambda: None)()


__all__ = ["CAPABILITY_TESTS", "BoatCapability", "TurnPoint", "measure_capability", "capability_from_data", "capability_for",
           "MEASURED", "DATA", "GIVEN"]

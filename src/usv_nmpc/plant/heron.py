"""The built-in Clearpath Heron plant: what the Gazebo/UUV Simulator stack of the thesis computes.

Chain of one step (heron.md, followed exactly):

    thrust [N] --inverse Table 4.1--> command --clamp [-1, 1]--> actuation latency
      --> first-order lag (tau = 0.05 s) on the command (the rotor state)
      --> Table 4.1 --> clamp +-35 N --> 3-DOF rigid body with damping and Coriolis
      --> kinematics eta' = R(psi) nu --> odometry at 20 Hz (+ optional noise on u, v, r).

Integration is fixed-step RK4 over substeps of at most 10 ms with the rotor (lag) states inside
the RK4 state. Every instant at which something switches or is sampled -- a delayed command
taking effect, an odometry sample -- is a substep boundary: the substep grid is split there, so
the result does not depend on how the latency or the odometry phase line up with the grid.

Conventions: body frame FLU, world ENU, psi and r counter-clockwise positive (REP-103).
psi is integrated and reported *unwrapped* (continuous): datasets, the kinematics of the
controllers and angle errors need a continuous yaw; wrap it yourself where you need (-pi, pi].
With a current switched on, nu is the over-ground velocity (what odometry measures).
"""
from __future__ import annotations

import dataclasses
import math
from bisect import bisect_left, bisect_right
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..config import CMD_TABLE, NU_MAX, NU_MIN, THRUST_MAX, THRUST_MIN, THRUST_TABLE, TS
from .base import Observation, PlantLimits, check_thrust
from .disturbance import Disturbance, DisturbanceField
from .thrusters import CMD_LIMIT, THRUST_CLAMP, thrust_to_command

_EPS_T = 1e-9  # two instants closer than this [s] are the same instant

HERON_LIMITS = PlantLimits(
    name="Clearpath Heron",
    F_left=(THRUST_MIN, THRUST_MAX),  # Table 4.1 at command -1 / +1 [N]
    F_right=(THRUST_MIN, THRUST_MAX),
    u=(float(NU_MIN[0]), float(NU_MAX[0])),  # Table 4.4 normalization ranges
    v=(float(NU_MIN[1]), float(NU_MAX[1])),
    r=(float(NU_MIN[2]), float(NU_MAX[2])),
    hull_length=1.3,  # overall length [m] (Heron description; the drawn outline)
    hull_beam=0.98,  # overall beam [m]
)


@dataclass
class HeronParams:
    """Physical and interface constants of the simulated Heron; defaults from heron.md."""

    m: float = 28.0  # mass [kg] (heron.md, "Rigid body and hydrodynamics")
    Iz: float = 10.0  # yaw inertia [kg m^2] (heron.md); added mass is zero
    X_u: float = -16.44998712  # linear surge damping [kg/s] (heron.md, SNAME signs)
    Y_v: float = -15.79776044  # linear sway damping [kg/s] (heron.md)
    N_r: float = -6.0  # linear yaw damping [kg m^2/s] (heron.md)
    X_uu: float = -2.942  # quadratic surge damping X_|u|u [kg/m] (heron.md)
    Y_vv: float = -2.7617212  # quadratic sway damping Y_|v|v [kg/m] (heron.md)
    N_rr: float = -5.0  # quadratic yaw damping N_|r|r [kg m^2] (heron.md)
    half_beam: float = 0.377654  # thruster lever arm b/2 [m]: N = b/2 (F_R - F_L) (heron.md, "Frames")
    thruster_time_constant: float = 0.05  # rotor lag on the command [s] (heron.md; thesis eq. 4.1)
    odom_rate: float = 20.0  # /odometry/base rate [Hz] (heron.md, "Sensing"; thesis 4.1)
    latency: float = 0.05  # actuation latency of the ROS path [s] (heron.md, "Latency"); 0 = ideal
    latency_jitter_std: float = 0.0  # std of a Gaussian jitter on the latency [s] (heron.md: optional)
    substep: float = 0.005  # RK4 substep bound [s]; <= 10 ms, divides Ts and the default latency

    # The plant reads these once, at construction; build a new plant to change them.

    def __post_init__(self):
        for name in ("m", "Iz", "thruster_time_constant", "odom_rate", "substep", "half_beam"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"HeronParams.{name} must be a positive finite number, got {val}")
        for name in ("X_u", "Y_v", "N_r", "X_uu", "Y_vv", "N_rr"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val <= 0.0):
                raise ValueError(
                    f"HeronParams.{name} is a damping coefficient in SNAME signs and must be <= 0, got {val}"
                )
        for name in ("latency", "latency_jitter_std"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"HeronParams.{name} must be a finite number of seconds >= 0, got {val}")
        if self.substep > 0.01 + 1e-12:
            raise ValueError(f"HeronParams.substep must be <= 0.01 s for RK4 accuracy, got {self.substep}")


# The parameters that set the steady-state velocities (Table 4.4); mass and inertia only set how fast.
_STEADY_STATE_FIELDS = ("X_u", "Y_v", "N_r", "X_uu", "Y_vv", "N_rr", "half_beam")


def _make_rk4(p: HeronParams, h_grid: float):
    """Return (advance, thrust): one RK4 substep of the plant, and Table 4.1 in plain floats.

    state = (u, v, r, x, y, psi, cL, cR); qL, qR are the (delayed) commands held over a substep.
    Plain floats and the math module: several times faster than small numpy arrays for 8 states.

    Table 4.1 has kinks. Within a substep the command q is constant, so each rotor follows
    q + (c - q) exp(-t / tau) exactly; `advance` cuts the substep where a rotor crosses a knot,
    so the thrust is one linear piece A + S c over every RK4 step and RK4 keeps its 4th order.
    """
    m, iz = float(p.m), float(p.Iz)
    xu, yv, nr = float(p.X_u), float(p.Y_v), float(p.N_r)
    xuu, yvv, nrr = float(p.X_uu), float(p.Y_vv), float(p.N_rr)
    lb = float(p.half_beam)
    tau_lag = float(p.thruster_time_constant)
    inv_m, inv_iz, inv_tau = 1.0 / m, 1.0 / iz, 1.0 / tau_lag
    if np.max(np.abs(THRUST_TABLE)) > THRUST_CLAMP:
        # The linear-piece trick below assumes the +-35 N clamp never bites inside the table.
        raise RuntimeError("Table 4.1 exceeds the thrust clamp; the plant's linear pieces need a cut there")
    cmd = [float(c) for c in CMD_TABLE]
    thr = [float(t) for t in THRUST_TABLE]
    slope = [(thr[i + 1] - thr[i]) / (cmd[i + 1] - cmd[i]) for i in range(len(cmd) - 1)]
    offset = [thr[i] - slope[i] * cmd[i] for i in range(len(slope))]
    inner_knots = cmd[1:-1]
    c0, clim, fclamp = cmd[0], CMD_LIMIT, THRUST_CLAMP
    spacing = np.diff(CMD_TABLE)
    uniform = bool(np.allclose(spacing, spacing[0], rtol=0, atol=1e-12))  # O(1) segment index
    inv_dc = 1.0 / float(spacing[0])
    last = len(cmd) - 2
    dec_grid = math.exp(-h_grid * inv_tau)

    def seg(c):
        i = int((c - c0) * inv_dc) if uniform else bisect_right(cmd, c) - 1
        return last if i > last else (0 if i < 0 else i)

    def thrust(c):
        # Table 4.1 with clamps: command to [-1, 1], thrust to [-35, 35] N.
        if c > clim:
            c = clim
        elif c < -clim:
            c = -clim
        i = seg(c)
        f = offset[i] + slope[i] * c
        return fclamp if f > fclamp else (-fclamp if f < -fclamp else f)

    def deriv(u, v, r, psi, cl, cr, ql, qr, al, sl, ar, sr):
        # heron.md's equations; thrusts are al + sl * cL and ar + sr * cR (one linear piece of Table 4.1).
        fl = al + sl * cl
        fr = ar + sr * cr
        cs, sn = math.cos(psi), math.sin(psi)
        return ((m * v * r + xu * u + xuu * abs(u) * u + fl + fr) * inv_m,
                (-m * u * r + yv * v + yvv * abs(v) * v) * inv_m,
                (nr * r + nrr * abs(r) * r + lb * (fr - fl)) * inv_iz,
                cs * u - sn * v, sn * u + cs * v,
                (ql - cl) * inv_tau, (qr - cr) * inv_tau)

    def rk4(st, ql, qr, h, al, sl, ar, sr):
        u, v, r, x, y, psi, cl, cr = st
        h2 = 0.5 * h
        du1, dv1, dr1, dx1, dy1, dl1, dq1 = deriv(u, v, r, psi, cl, cr, ql, qr, al, sl, ar, sr)
        u2, v2, r2 = u + h2 * du1, v + h2 * dv1, r + h2 * dr1
        du2, dv2, dr2, dx2, dy2, dl2, dq2 = deriv(u2, v2, r2, psi + h2 * r, cl + h2 * dl1, cr + h2 * dq1,
                                                  ql, qr, al, sl, ar, sr)
        u3, v3, r3 = u + h2 * du2, v + h2 * dv2, r + h2 * dr2
        du3, dv3, dr3, dx3, dy3, dl3, dq3 = deriv(u3, v3, r3, psi + h2 * r2, cl + h2 * dl2, cr + h2 * dq2,
                                                  ql, qr, al, sl, ar, sr)
        u4, v4, r4 = u + h * du3, v + h * dv3, r + h * dr3
        du4, dv4, dr4, dx4, dy4, dl4, dq4 = deriv(u4, v4, r4, psi + h * r3, cl + h * dl3, cr + h * dq3,
                                                  ql, qr, al, sl, ar, sr)
        h6 = h / 6.0
        return (
            u + h6 * (du1 + 2.0 * (du2 + du3) + du4),
            v + h6 * (dv1 + 2.0 * (dv2 + dv3) + dv4),
            r + h6 * (dr1 + 2.0 * (dr2 + dr3) + dr4),
            x + h6 * (dx1 + 2.0 * (dx2 + dx3) + dx4),
            y + h6 * (dy1 + 2.0 * (dy2 + dy3) + dy4),
            psi + h6 * (r + 2.0 * (r2 + r3) + r4),  # psi' = r at each stage
            cl + h6 * (dl1 + 2.0 * (dl2 + dl3) + dl4),
            cr + h6 * (dq1 + 2.0 * (dq2 + dq3) + dq4),
        )

    def g(u, v, r, psi, cl, cr, ql, qr, al, sl, ar, sr, e):
        vx, vy, fx, fy, nz = e
        fl = al + sl * cl
        fr = ar + sr * cr
        c = math.cos(psi)
        s = math.sin(psi)
        ur = u - (c * vx + s * vy)  # relative velocity nu_r = nu - R(psi)^T V_c (damping only)
        vr = v - (-s * vx + c * vy)
        du = (m * v * r + xu * ur + xuu * abs(ur) * ur + fl + fr + c * fx + s * fy) * inv_m
        dv = (-m * u * r + yv * vr + yvv * abs(vr) * vr - s * fx + c * fy) * inv_m
        dr = (nr * r + nrr * abs(r) * r + lb * (fr - fl) + nz) * inv_iz
        return du, dv, dr, c * u - s * v, s * u + c * v, (ql - cl) * inv_tau, (qr - cr) * inv_tau

    def rk4_dist(st, ql, qr, h, al, sl, ar, sr, e0, em, e1):
        """RK4 with disturbance values e = (Vx, Vy, Fx, Fy, N) at t, t + h/2, t + h (world frame)."""
        u, v, r, x, y, psi, cl, cr = st
        h2 = 0.5 * h
        a = g(u, v, r, psi, cl, cr, ql, qr, al, sl, ar, sr, e0)
        r2 = r + h2 * a[2]
        b = g(u + h2 * a[0], v + h2 * a[1], r2, psi + h2 * r, cl + h2 * a[5], cr + h2 * a[6],
              ql, qr, al, sl, ar, sr, em)
        r3 = r + h2 * b[2]
        c = g(u + h2 * b[0], v + h2 * b[1], r3, psi + h2 * r2, cl + h2 * b[5], cr + h2 * b[6],
              ql, qr, al, sl, ar, sr, em)
        r4 = r + h * c[2]
        d = g(u + h * c[0], v + h * c[1], r4, psi + h * r3, cl + h * c[5], cr + h * c[6],
              ql, qr, al, sl, ar, sr, e1)
        h6 = h / 6.0
        return (
            u + h6 * (a[0] + 2.0 * (b[0] + c[0]) + d[0]),
            v + h6 * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
            r + h6 * (a[2] + 2.0 * (b[2] + c[2]) + d[2]),
            x + h6 * (a[3] + 2.0 * (b[3] + c[3]) + d[3]),
            y + h6 * (a[4] + 2.0 * (b[4] + c[4]) + d[4]),
            psi + h6 * (r + 2.0 * (r2 + r3) + r4),
            cl + h6 * (a[5] + 2.0 * (b[5] + c[5]) + d[5]),
            cr + h6 * (a[6] + 2.0 * (b[6] + c[6]) + d[6]),
        )

    def crossings(c, q, ce, h, out):
        """Append the offsets in (0, h) at which a rotor going from c towards q crosses a knot."""
        lo, hi = (c, ce) if c < ce else (ce, c)
        for k in inner_knots:
            if lo + 1e-12 < k < hi - 1e-12:
                tk = tau_lag * math.log((c - q) / (k - q))
                if 1e-9 < tk < h - 1e-9:
                    out.append(tk)

    def advance(st, ql, qr, ta, h, dist, e0):
        """Integrate [ta, ta + h] with commands (ql, qr); return the state and dist(ta + h)."""
        cl, cr = st[6], st[7]
        dec = dec_grid if abs(h - h_grid) < 1e-13 else math.exp(-h * inv_tau)
        cle = ql + (cl - ql) * dec  # exact rotor states at ta + h
        cre = qr + (cr - qr) * dec
        il, ir = seg(cl), seg(cr)
        if il == seg(cle) and ir == seg(cre):  # no knot crossed: one RK4 step
            if dist is None:
                return rk4(st, ql, qr, h, offset[il], slope[il], offset[ir], slope[ir]), None
            e1 = dist(ta + h)
            return rk4_dist(st, ql, qr, h, offset[il], slope[il], offset[ir], slope[ir],
                            e0, dist(ta + 0.5 * h), e1), e1
        cut = []
        if cl != ql:
            crossings(cl, ql, cle, h, cut)
        if cr != qr:
            crossings(cr, qr, cre, h, cut)
        cut.sort()
        cut.append(h)
        prev = 0.0
        e1 = e0
        for off in cut:
            hh = off - prev
            if hh > 1e-12:
                # The linear piece is the one the exact rotor state is on in mid-piece.
                dm = math.exp(-(prev + 0.5 * hh) * inv_tau)
                jl = seg(ql + (cl - ql) * dm)
                jr = seg(qr + (cr - qr) * dm)
                if dist is None:
                    st = rk4(st, ql, qr, hh, offset[jl], slope[jl], offset[jr], slope[jr])
                else:
                    e1 = dist(ta + off)
                    st = rk4_dist(st, ql, qr, hh, offset[jl], slope[jl], offset[jr], slope[jr],
                                  e0, dist(ta + prev + 0.5 * hh), e1)
                    e0 = e1
            prev = off
        return st, (e1 if dist is not None else None)

    return advance, thrust


def substep_grid(ts: float, substep: float) -> tuple[int, float]:
    """(n, h): the plant's RK4 grid of one step, the largest h <= substep that divides ts."""
    n = max(1, int(math.ceil(ts / substep - 1e-9)))
    return n, ts / n


def plant_integrator(params: HeronParams, h_grid: float):
    """(advance, thrust) of `HeronPlant`: one RK4 substep of the plant's equations on
    (u, v, r, x, y, psi, cL, cR) with held commands, and Table 4.1 with its clamps; for a model
    that replays the plant's own integration (models/truth.py)."""
    return _make_rk4(params, h_grid)


def _vec3(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be three finite numbers, got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


class HeronPlant:
    """Built-in simulated Heron implementing the `Plant` protocol (reset/step at Ts = 0.1 s).

    Parameters
    ----------
    seed: seeds the measurement noise, the latency jitter and the wave drift (separate streams).
    noise_std: std of zero-mean Gaussian noise on the measured (u, v, r); a scalar or three values
        [m/s, m/s, rad/s] (thesis: 0.1). The pose and true_* fields are never noisy.
    params: HeronParams (heron.md defaults).
    latency: actuation latency [s]; overrides params.latency when given (0 = ideal plant).
    disturbance: Disturbance (current, wind, wave drift); None or all-zero = none, as in the thesis.
    odom_phase: time of the first odometry sample after t = 0, modulo the odometry period,
        in [0, 1/odom_rate) [s]; samples are at odom_phase + j / odom_rate.
    initial_eta, initial_nu: state at t = 0 (x, y, psi) and (u, v, r); rotors start at rest.

    Each `step(tau)` issues the command at the current time t, integrates to t + Ts and returns
    the newest odometry sample; `obs.info` holds:
      odom / odom_true: (n, 7) [t, u, v, r, x, y, psi] of all samples published during the step
        (measured / noise-free), time-stamped with their own times, oldest first;
      rotor: (n, 2) rotor command states (cL, cR) at those samples;
      cmd_time: issue time of this step's command; cmd_effective_time: when it takes effect;
      command: the normalized (left, right) command sent; thrust_delivered: (F_L, F_R) [N] at t+Ts;
      t_end: time at the end of the step; stale: True if no odometry sample fell in the step.
    """

    ts: float = TS

    def __init__(
        self,
        seed: int = 0,
        noise_std=0.0,
        params: HeronParams | None = None,
        latency: float | None = None,
        disturbance: Disturbance | None = None,
        odom_phase: float = 0.0,
        initial_eta=(0.0, 0.0, 0.0),
        initial_nu=(0.0, 0.0, 0.0),
    ):
        self.params = params if params is not None else HeronParams()
        if not isinstance(self.params, HeronParams):
            raise ValueError(f"params must be a HeronParams, got {type(self.params).__name__}")
        if latency is not None:
            latency = float(latency)
            if not (math.isfinite(latency) and latency >= 0.0):
                raise ValueError(f"latency must be a finite number of seconds >= 0, got {latency}")
        self.latency = float(self.params.latency if latency is None else latency)
        self.jitter_std = float(self.params.latency_jitter_std)
        self.seed = self._check_seed(seed)
        ns = np.broadcast_to(np.asarray(noise_std, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(ns)) or np.any(ns < 0):
            raise ValueError(f"noise_std must be >= 0 (scalar or (u, v, r)), got {noise_std!r}")
        self.noise_std = ns
        self._noisy = bool(np.any(ns > 0))
        if disturbance is not None and not isinstance(disturbance, Disturbance):
            raise ValueError(f"disturbance must be a Disturbance, got {type(disturbance).__name__}")
        self.disturbance = disturbance if disturbance is not None else Disturbance()
        self.odom_period = 1.0 / float(self.params.odom_rate)
        odom_phase = float(odom_phase)
        if not (math.isfinite(odom_phase) and 0.0 <= odom_phase < self.odom_period - 1e-12):
            raise ValueError(f"odom_phase must be in [0, {self.odom_period:g}) s, got {odom_phase}")
        self.odom_phase = odom_phase
        self.initial_eta = _vec3("initial_eta (x, y, psi)", initial_eta)
        self.initial_nu = _vec3("initial_nu (u, v, r)", initial_nu)
        # Substep grid: the largest h <= params.substep that divides Ts; switch and sample
        # instants off this grid split the substep they fall in.
        self._n_sub, self._h = substep_grid(self.ts, self.params.substep)
        self._advance, self._thrust = _make_rk4(self.params, self._h)
        self._reset_state()

    # ------------------------------------------------------------------ protocol
    def reset(self, seed: int | None = None) -> Observation:
        """Back to t = 0 and the initial state; RNGs re-seeded; latency queue emptied.

        Returns the odometry sample at t = 0 (the initial state, with noise if enabled).
        """
        if seed is not None:
            self.seed = self._check_seed(seed)
        self._reset_state()
        st = self._state
        true_row = (0.0, st[0], st[1], st[2], st[3], st[4], st[5])
        meas_row = self._measure(true_row)
        return self._observation(
            [meas_row], [true_row], [(st[6], st[7])],
            {"cmd_time": None, "cmd_effective_time": None, "command": None,
             "thrust_delivered": self.thrust, "t_end": 0.0, "stale": False},
        )

    def step(self, tau) -> Observation:
        """Hold (F_left, F_right) [N] for one Ts from the current time; return the newest odometry."""
        arr = check_thrust(tau)
        cmd = np.clip(thrust_to_command(arr), -CMD_LIMIT, CMD_LIMIT)  # what /cmd_drive receives
        cl, cr = float(cmd[0]), float(cmd[1])
        k = self._k
        t0 = k * self.ts
        t1 = (k + 1) * self.ts
        delay = self.latency
        if self.jitter_std > 0.0:
            delay = max(0.0, delay + self.jitter_std * float(self._rng_jitter.standard_normal()))
        # A later command never overtakes an earlier one (the ROS path is FIFO).
        t_eff = max(t0 + delay, self._last_eff)
        self._last_eff = t_eff
        self._queue.append((t_eff, cl, cr))

        times, odom_idx, odom_t = self._breakpoints(t0, t1)
        queue = self._queue
        st = self._state
        ql, qr = self._active
        dist = self._field
        advance = self._advance
        meas_rows, true_rows, rotors = [], [], []
        j = 0
        n_odom = len(odom_idx)
        e_prev = dist(times[0]) if dist is not None else None
        for i in range(1, len(times)):
            ta, tb = times[i - 1], times[i]
            while queue and queue[0][0] <= ta + _EPS_T:
                _, ql, qr = queue.popleft()
            st, e_prev = advance(st, ql, qr, ta, tb - ta, dist, e_prev)
            while j < n_odom and odom_idx[j] == i:
                row = (odom_t[j], st[0], st[1], st[2], st[3], st[4], st[5])
                true_rows.append(row)
                meas_rows.append(self._measure(row))
                rotors.append((st[6], st[7]))
                j += 1
        # Commands due exactly at t1 take effect from the next step on.
        while queue and queue[0][0] <= t1 + _EPS_T:
            _, ql, qr = queue.popleft()
        self._active = (ql, qr)
        self._state = st
        self._k = k + 1
        info = {
            "cmd_time": round(t0, 12),
            "cmd_effective_time": round(t_eff, 12),
            "command": np.array([cl, cr]),
            "thrust_delivered": self.thrust,
            "t_end": round(t1, 12),
            "stale": not true_rows,
        }
        return self._observation(meas_rows, true_rows, rotors, info)

    # ------------------------------------------------------------------ state access
    @property
    def limits(self) -> PlantLimits:
        """Table 4.1 thrust bounds; the Table 4.4 velocity ranges only while the damping and lever
        arm are heron.md's (other hydrodynamics reach other speeds: then ranges come from data)."""
        d = HeronParams()
        if all(getattr(self.params, k) == getattr(d, k) for k in _STEADY_STATE_FIELDS):
            return HERON_LIMITS
        return dataclasses.replace(HERON_LIMITS, name="Clearpath Heron (modified damping)", u=None, v=None, r=None)

    @property
    def t(self) -> float:
        """Current plant time [s] (end of the last step)."""
        return round(self._k * self.ts, 12)

    @property
    def rotor_command(self) -> np.ndarray:
        """Current rotor states (cL, cR): the lagged normalized commands, before Table 4.1."""
        return np.array([self._state[6], self._state[7]])

    @property
    def thrust(self) -> np.ndarray:
        """Currently delivered thrusts (F_L, F_R) [N]."""
        return np.array([self._thrust(self._state[6]), self._thrust(self._state[7])])

    @property
    def true_nu(self) -> np.ndarray:
        return np.array(self._state[0:3])

    @property
    def true_eta(self) -> np.ndarray:
        return np.array(self._state[3:6])

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _check_seed(seed) -> int:
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        return int(seed)

    def _reset_state(self) -> None:
        self._k = 0
        u, v, r = self.initial_nu
        x, y, psi = self.initial_eta
        self._state = (u, v, r, x, y, psi, 0.0, 0.0)
        self._active = (0.0, 0.0)  # nothing commanded before t = 0
        self._queue: deque = deque()
        self._last_eff = -math.inf
        noise_ss, jitter_ss, wave_ss = np.random.SeedSequence(self.seed).spawn(3)
        self._rng_noise = np.random.default_rng(noise_ss)
        self._rng_jitter = np.random.default_rng(jitter_ss)
        self._field: DisturbanceField | None = (
            self.disturbance.realize(np.random.default_rng(wave_ss)) if self.disturbance.active else None
        )
        self._last_sample = None

    def _breakpoints(self, t0: float, t1: float):
        """Substep boundaries of [t0, t1] incl. switch and odometry instants; odometry indices."""
        n, h = self._n_sub, self._h
        times = [t0 + i * h for i in range(n)]
        times.append(t1)
        extra = []
        for t_eff, _, _ in self._queue:
            if t0 + _EPS_T < t_eff < t1 - _EPS_T:
                extra.append(t_eff)
        per, ph = self.odom_period, self.odom_phase
        jj = math.floor((t0 - ph) / per + _EPS_T) + 1
        odom_t = []
        while True:
            ts_ = ph + jj * per
            if ts_ > t1 + _EPS_T:
                break
            if ts_ > t0 + _EPS_T:
                odom_t.append(ts_)
                if ts_ < t1 - _EPS_T:
                    extra.append(ts_)
            jj += 1
        for e in extra:
            pos = bisect_left(times, e)
            if (pos < len(times) and times[pos] - e < _EPS_T) or (pos > 0 and e - times[pos - 1] < _EPS_T):
                continue
            times.insert(pos, e)
        odom_idx = []
        for ts_ in odom_t:
            pos = bisect_left(times, ts_ - _EPS_T)
            odom_idx.append(pos)
        return times, odom_idx, [round(t, 12) for t in odom_t]

    def _measure(self, row):
        if not self._noisy:
            return row
        n = self._rng_noise.standard_normal(3) * self.noise_std
        return (row[0], row[1] + float(n[0]), row[2] + float(n[1]), row[3] + float(n[2]), row[4], row[5], row[6])

    def _observation(self, meas_rows, true_rows, rotors, info) -> Observation:
        if meas_rows:
            odom = np.array(meas_rows, dtype=float)
            odom_true = np.array(true_rows, dtype=float)
            rotor = np.array(rotors, dtype=float)
            self._last_sample = (odom[-1], odom_true[-1])
        else:
            odom = np.empty((0, 7))
            odom_true = np.empty((0, 7))
            rotor = np.empty((0, 2))
        last_m, last_t = self._last_sample
        info.update(odom=odom, odom_true=odom_true, rotor=rotor)
        return Observation(
            t=float(last_m[0]),
            nu=last_m[1:4].copy(),
            eta=last_m[4:7].copy(),
            true_nu=last_t[1:4].copy(),
            true_eta=last_t[4:7].copy(),
            info=info,
        )


__all__ = ["HeronParams", "HeronPlant", "HERON_LIMITS", "plant_integrator", "substep_grid"]

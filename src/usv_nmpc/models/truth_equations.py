"""The built-in Heron's own equations as one sample step, in NumPy and in CasADi MX (models/truth.py).

One step of Ts from t_k, as `HeronPlant.step` integrates it (plant/heron.py, heron.md):

    thrust [N] --inverse Table 4.1--> command, clamped to [-1, 1]
    actuation latency L = n Ts + f: over [0, f) of the step the command of step k-n-1 acts,
        over [f, Ts) that of step k-n (f = 0: that of step k-n over the whole step)
    rotor lag dc/dt = (q - c) / tau on the command, then Table 4.1 as a linear piece A + S c
    3-DOF rigid body with damping and Coriolis; RK4 over the plant's substeps, each cut where a
        rotor crosses a knot of Table 4.1 (the piece is chosen by the exact rotor state mid-piece)

State x = [u, v, r, cL, cR, q_{k-m} .. q_{k-1}]: the velocities, the rotor states and the m
commands issued but not yet (fully) in effect (m = n + 1 if f > 0 else n): the latency is an
input state. The pose does not enter the velocities (no disturbance), so it is left out.

x0 from histories: the measured nu_k, and the rotor states replayed through the plant's own
integrator from the last `history` commands (rotors at rest before them: the error left is
2 exp(-history Ts / tau), 8e-11 for 12 steps at the Heron's 0.05 s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import CMD_TABLE, THRUST_TABLE, TS
from ..plant.heron import HeronParams, plant_integrator, substep_grid
from ..plant.thrusters import CMD_LIMIT, thrust_to_command

_EPS_T = 1e-9  # two instants closer than this [s] are the same instant (as the plant's)
EQUATIONS_VERSION = 2  # bump when the generated step changes: compiled solvers are cached by it
HISTORY_STEPS = 12  # past thrusts replayed for the rotor states: 2 exp(-24) = 8e-11 left on the Heron


def _table_ops():
    """(seg, pick) on CasADi scalars: the plant's piece index of a command on Table 4.1 (plant/heron.py
    `seg`) and the selection of a per-piece constant by that index."""
    import casadi as ca

    cmd = [float(c) for c in CMD_TABLE]
    last = len(cmd) - 2
    spacing = np.diff(CMD_TABLE)
    uniform = bool(np.allclose(spacing, spacing[0], rtol=0, atol=1e-12))
    inv_dc, c0 = 1.0 / float(spacing[0]), cmd[0]

    def seg(c):
        if uniform:
            i = ca.floor((c - c0) * inv_dc)
        else:
            i = sum(ca.if_else(c >= cmd[j], 1.0, 0.0) for j in range(1, last + 1))
        return ca.fmin(ca.fmax(i, 0.0), float(last))

    def pick(i, values):
        out = values[-1]
        for j in range(len(values) - 2, -1, -1):
            out = ca.if_else(i == j, values[j], out)
        return out

    return seg, pick


@dataclass(frozen=True)
class HeronEquations:
    """The plant's equations with its parameters, latency and odometry phase (what sets its substeps)."""

    params: HeronParams
    latency: float  # actuation latency [s] (the plant's, which overrides params.latency)
    odom_phase: float = 0.0  # [s] the plant's odometry phase: samples split substeps
    ts: float = TS
    history: int = HISTORY_STEPS
    segments: tuple = field(init=False, repr=False)  # ((h, acts_new), ...) of one step
    whole_steps: int = field(init=False, repr=False)  # n of L = n Ts + f
    fraction: float = field(init=False, repr=False)  # f [s]

    def __post_init__(self):
        p = self.params
        lat = float(self.latency)
        if not (math.isfinite(lat) and lat >= 0.0):
            raise ValueError(f"latency must be a finite number of seconds >= 0, got {lat}")
        n = int(math.floor(lat / self.ts + _EPS_T / self.ts))
        f = lat - n * self.ts
        if f < _EPS_T:
            f = 0.0
        n_sub, h = substep_grid(self.ts, p.substep)
        # Table 4.1's knots are at least this far apart; a rotor moves at most 2 (1 - e^{-h/tau}) per
        # substep, so it crosses at most one knot in a substep (the step below cuts once per rotor).
        if abs(CMD_TABLE[0] + CMD_LIMIT) > 1e-12 or abs(CMD_TABLE[-1] - CMD_LIMIT) > 1e-12:
            raise ValueError("Table 4.1 must span the command range [-1, 1] exactly")
        if 2.0 * (1.0 - math.exp(-h / p.thruster_time_constant)) >= float(np.min(np.diff(CMD_TABLE))):
            raise ValueError("the plant's substep is too long for its rotor lag: a rotor could cross two knots "
                             "of Table 4.1 in one substep")
        per = 1.0 / float(p.odom_rate)
        ratio = self.ts / per
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"odometry at {p.odom_rate:g} Hz does not divide Ts = {self.ts:g} s: the plant's "
                             "substeps would differ from step to step")
        times = [i * h for i in range(n_sub)] + [self.ts]
        extra = [f] if _EPS_T < f < self.ts - _EPS_T else []
        j = 0
        while self.odom_phase + j * per < self.ts - _EPS_T:
            t = self.odom_phase + j * per
            if t > _EPS_T:
                extra.append(t)
            j += 1
        for e in extra:
            if min(abs(e - t) for t in times) >= _EPS_T:
                times.append(e)
        times.sort()
        segs = tuple((times[i + 1] - times[i], times[i] >= f - _EPS_T) for i in range(len(times) - 1))
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "whole_steps", n)
        object.__setattr__(self, "fraction", f)
        if self.history < self.n_inputs:
            raise ValueError(f"history {self.history} is shorter than the {self.n_inputs} commands in flight")

    # ---- shape
    @property
    def n_inputs(self) -> int:
        """m: commands issued and not yet (fully) in effect at t_k."""
        return self.whole_steps + (1 if self.fraction > 0.0 else 0)

    @property
    def nx(self) -> int:
        return 5 + 2 * self.n_inputs

    def _acting(self, queue, new):
        """(old, new) commands acting in this step from the queue (oldest first) and this step's command."""
        n, m = self.whole_steps, self.n_inputs
        if self.fraction > 0.0:
            return queue[0], (queue[1] if n >= 1 else new)
        return (queue[0] if m >= 1 else new), (queue[0] if m >= 1 else new)

    # ---- NumPy: the plant's own integrator
    def _integrator(self):
        cache = self.__dict__.get("_advance")
        if cache is None:
            _, h = substep_grid(self.ts, self.params.substep)
            cache = plant_integrator(self.params, h)[0]
            object.__setattr__(self, "_advance", cache)
        return cache

    @staticmethod
    def commands(tau) -> np.ndarray:
        """What /cmd_drive receives for thrusts (..., 2) [N]: inverse Table 4.1, clamped to [-1, 1]."""
        return np.clip(thrust_to_command(np.asarray(tau, float)), -CMD_LIMIT, CMD_LIMIT)

    def step_numpy(self, st: tuple, queue: list, cmd: tuple) -> tuple:
        """One step: st = (u, v, r, cL, cR), queue = m command pairs in flight (oldest first), cmd = this
        step's command pair; returns the state at t_k + Ts (the queue is the caller's to shift)."""
        advance = self._integrator()
        old, new = self._acting(queue, cmd)
        full = (st[0], st[1], st[2], 0.0, 0.0, 0.0, st[3], st[4])
        ta = 0.0
        for h, acts_new in self.segments:
            q = new if acts_new else old
            full, _ = advance(full, q[0], q[1], ta, h, None, None)
            ta += h
        return (full[0], full[1], full[2], full[6], full[7])

    def initial_state(self, nu_hist, tau_hist) -> np.ndarray:
        """x0 = [nu_k, rotors, commands in flight] from nu_hist (.., 3) and tau_hist (history, 2) [N]."""
        nu = np.asarray(nu_hist, float).reshape(-1, 3)[-1]
        tau = np.asarray(tau_hist, float).reshape(-1, 2)
        if len(tau) < self.history:  # fewer rows than the replay needs: nothing was commanded before
            tau = np.vstack([np.zeros((self.history - len(tau), 2)), tau])
        cmds = [tuple(c) for c in self.commands(tau[len(tau) - self.history:]).tolist()]
        m = self.n_inputs
        queue = [(0.0, 0.0)] * m
        st = (0.0, 0.0, 0.0, 0.0, 0.0)
        for c in cmds:
            st = self.step_numpy(st, queue, c)
            if m:
                queue = queue[1:] + [c]
        out = [float(nu[0]), float(nu[1]), float(nu[2]), st[3], st[4]]
        for c in queue:
            out += [c[0], c[1]]
        return np.asarray(out, float)

    # ---- NumPy over a batch: the same cuts as the CasADi step, for many windows at once
    def _batch_tables(self):
        cache = self.__dict__.get("_batch")
        if cache is None:
            p = self.params
            cmd = np.asarray(CMD_TABLE, float)
            thr = np.asarray(THRUST_TABLE, float)
            slope = np.diff(thr) / np.diff(cmd)
            offset = thr[:-1] - slope * cmd[:-1]
            spacing = np.diff(CMD_TABLE)
            uniform = bool(np.allclose(spacing, spacing[0], rtol=0, atol=1e-12))
            cache = dict(cmd=cmd, slope=slope, offset=offset, uniform=uniform, inv_dc=1.0 / float(spacing[0]),
                         last=len(cmd) - 2, inv_tau=1.0 / float(p.thruster_time_constant))
            object.__setattr__(self, "_batch", cache)
        return cache

    def _seg_batch(self, c):
        t = self._batch_tables()
        if t["uniform"]:
            i = np.floor((c - t["cmd"][0]) * t["inv_dc"])
        else:
            i = np.searchsorted(t["cmd"], c, side="right") - 1.0
        return np.clip(i, 0, t["last"]).astype(int)

    def _substep_batch(self, st, ql, qr, h):
        """One substep of h [s] for arrays st (5, B) under commands ql, qr (B,): the CasADi substep's cuts."""
        p, t = self.params, self._batch_tables()
        inv_tau, cmd, off, slo = t["inv_tau"], t["cmd"], t["offset"], t["slope"]
        m_, iz, lb = float(p.m), float(p.Iz), float(p.half_beam)

        def deriv(s, al, sl, ar, sr):
            u, v, r, cl, cr = s
            fl, fr = al + sl * cl, ar + sr * cr
            return np.stack([(m_ * v * r + p.X_u * u + p.X_uu * np.abs(u) * u + fl + fr) / m_,
                             (-m_ * u * r + p.Y_v * v + p.Y_vv * np.abs(v) * v) / m_,
                             (p.N_r * r + p.N_rr * np.abs(r) * r + lb * (fr - fl)) / iz,
                             (ql - cl) * inv_tau, (qr - cr) * inv_tau])

        def crossing(c, q):
            ce = q + (c - q) * math.exp(-h * inv_tau)
            i0, i1 = self._seg_batch(c), self._seg_batch(ce)
            cross = i0 != i1
            knot = cmd[np.maximum(i0, i1)]
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(cross, (c - q) / np.where(cross, knot - q, 1.0), 1.0)
            tk = float(p.thruster_time_constant) * np.log(np.maximum(ratio, 1.0))
            return np.where(cross, np.clip(tk, 0.0, h), h)

        cl0, cr0 = st[3].copy(), st[4].copy()
        tl, tr = crossing(cl0, ql), crossing(cr0, qr)
        cuts = [np.zeros_like(tl), np.minimum(tl, tr), np.maximum(tl, tr), np.full_like(tl, h)]
        for a, b in zip(cuts[:-1], cuts[1:]):
            hh = b - a
            dm = np.exp(-(a + 0.5 * hh) * inv_tau)
            jl, jr = self._seg_batch(ql + (cl0 - ql) * dm), self._seg_batch(qr + (cr0 - qr) * dm)
            pc = (off[jl], slo[jl], off[jr], slo[jr])
            k1 = deriv(st, *pc)
            k2 = deriv(st + 0.5 * hh * k1, *pc)
            k3 = deriv(st + 0.5 * hh * k2, *pc)
            k4 = deriv(st + hh * k3, *pc)
            st = st + hh / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        return st

    def _step_batch(self, st, queue, cmd):
        """One step for a batch: st (5, B), queue m arrays (B, 2) oldest first, cmd (B, 2)."""
        old, new = self._acting(queue, cmd)
        for h, acts_new in self.segments:
            q = new if acts_new else old
            st = self._substep_batch(st, q[:, 0], q[:, 1], h)
        return st

    def predict_batch(self, nu, tau_hist, tau_future) -> np.ndarray:
        """(B, H, 3) from nu_k (B, 3), tau_hist (B, history, 2) and tau_future (B, H, 2) [N], all windows at once."""
        nu = np.asarray(nu, float).reshape(-1, 3)
        B = len(nu)
        tau_hist = np.asarray(tau_hist, float).reshape(B, -1, 2)
        if tau_hist.shape[1] < self.history:
            tau_hist = np.concatenate([np.zeros((B, self.history - tau_hist.shape[1], 2)), tau_hist], axis=1)
        hist = self.commands(tau_hist[:, tau_hist.shape[1] - self.history:])
        fut = self.commands(np.asarray(tau_future, float).reshape(B, -1, 2))
        m = self.n_inputs
        queue = [np.zeros((B, 2)) for _ in range(m)]
        st = np.zeros((5, B))
        for j in range(hist.shape[1]):  # the rotors from the replayed commands
            st = self._step_batch(st, queue, hist[:, j])
            if m:
                queue = queue[1:] + [hist[:, j]]
        st[:3] = nu.T
        out = np.empty((B, fut.shape[1], 3))
        for j in range(fut.shape[1]):
            st = self._step_batch(st, queue, fut[:, j])
            if m:
                queue = queue[1:] + [fut[:, j]]
            out[:, j] = st[:3].T
        return out

    def rollout(self, x0: np.ndarray, tau_future) -> np.ndarray:
        """(H, 3) velocities nu_{k+1..k+H} from x0 under the planned thrusts (H, 2) [N]."""
        x0 = np.asarray(x0, float)
        m = self.n_inputs
        st = tuple(float(v) for v in x0[:5])
        queue = [(float(x0[5 + 2 * i]), float(x0[6 + 2 * i])) for i in range(m)]
        cmds = [tuple(c) for c in self.commands(tau_future).tolist()]
        out = np.empty((len(cmds), 3))
        for j, c in enumerate(cmds):
            st = self.step_numpy(st, queue, c)
            if m:
                queue = queue[1:] + [c]
            out[j] = st[:3]
        return out

    # ---- CasADi: the same step, symbolically
    def _substep_function(self, h: float):
        """casadi.Function (st (5), q (2)) -> st: one plant substep of h [s] with its knot cuts, in SX
        (scalar code, generated once and called per substep by the MX step)."""
        import casadi as ca

        cache = self.__dict__.setdefault("_substeps", {})
        key = int(round(h * 1e12))  # [ps]: one function per substep length
        if key in cache:
            return cache[key]
        p = self.params
        m_, iz = float(p.m), float(p.Iz)
        xu, yv, nr = float(p.X_u), float(p.Y_v), float(p.N_r)
        xuu, yvv, nrr = float(p.X_uu), float(p.Y_vv), float(p.N_rr)
        lb, tau_lag = float(p.half_beam), float(p.thruster_time_constant)
        inv_m, inv_iz, inv_tau = 1.0 / m_, 1.0 / iz, 1.0 / tau_lag
        seg, pick = _table_ops()
        cmd = [float(c) for c in CMD_TABLE]
        thr = [float(t) for t in THRUST_TABLE]
        slope = [(thr[i + 1] - thr[i]) / (cmd[i + 1] - cmd[i]) for i in range(len(cmd) - 1)]
        offset = [thr[i] - slope[i] * cmd[i] for i in range(len(slope))]

        def deriv(u, v, r, cl, cr, ql, qr, al, sl, ar, sr):
            fl = al + sl * cl
            fr = ar + sr * cr
            return ((m_ * v * r + xu * u + xuu * ca.fabs(u) * u + fl + fr) * inv_m,
                    (-m_ * u * r + yv * v + yvv * ca.fabs(v) * v) * inv_m,
                    (nr * r + nrr * ca.fabs(r) * r + lb * (fr - fl)) * inv_iz,
                    (ql - cl) * inv_tau, (qr - cr) * inv_tau)

        def rk4(st, ql, qr, hh, al, sl, ar, sr):  # the plant's rk4 on (u, v, r, cL, cR)
            k1 = deriv(*st, ql, qr, al, sl, ar, sr)
            k2 = deriv(*[a + 0.5 * hh * b for a, b in zip(st, k1)], ql, qr, al, sl, ar, sr)
            k3 = deriv(*[a + 0.5 * hh * b for a, b in zip(st, k2)], ql, qr, al, sl, ar, sr)
            k4 = deriv(*[a + hh * b for a, b in zip(st, k3)], ql, qr, al, sl, ar, sr)
            return [a + hh / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(st, k1, k2, k3, k4)]

        def crossing(c, q):
            """Offset in [0, h] at which a rotor going from c towards q crosses a knot (h if none)."""
            ce = q + (c - q) * math.exp(-h * inv_tau)
            i0, i1 = seg(c), seg(ce)
            cross = i0 != i1
            knot = pick(ca.fmax(i0, i1), cmd)
            ratio = ca.if_else(cross, (c - q) / ca.if_else(cross, knot - q, 1.0), 1.0)
            tk = tau_lag * ca.log(ca.fmax(ratio, 1.0))
            return ca.if_else(cross, ca.fmin(ca.fmax(tk, 0.0), h), h)

        st_in = ca.SX.sym("st", 5)
        q = ca.SX.sym("q", 2)
        ql, qr = q[0], q[1]
        st = [st_in[i] for i in range(5)]
        cl, cr = st[3], st[4]
        tl, tr = crossing(cl, ql), crossing(cr, qr)
        cuts = [0.0, ca.fmin(tl, tr), ca.fmax(tl, tr), h]
        for a, b in zip(cuts[:-1], cuts[1:]):  # pieces of zero length are the identity
            hh = b - a
            dm = ca.exp(-(a + 0.5 * hh) * inv_tau)
            jl, jr = seg(ql + (cl - ql) * dm), seg(qr + (cr - qr) * dm)
            st = rk4(st, ql, qr, hh, pick(jl, offset), pick(jl, slope), pick(jr, offset), pick(jr, slope))
        fun = ca.Function(f"heron_substep_{key}ps", [st_in, q], [ca.vertcat(*st)], ["st", "q"], ["st_next"])
        cache[key] = fun
        return fun

    def casadi_step(self, x, tau):
        """x_next (nx) of x (nx) and tau (2) [N] in MX: the plant's step, one substep function call per substep."""
        import casadi as ca

        seg, pick = _table_ops()
        cmd = [float(c) for c in CMD_TABLE]
        thr = [float(t) for t in THRUST_TABLE]
        last = len(cmd) - 2
        tslope = [(cmd[i + 1] - cmd[i]) / (thr[i + 1] - thr[i]) for i in range(len(thr) - 1)]

        def command(f):
            """Thrust -> command: np.interp on Table 4.1 (constant beyond its ends, which lie at -1 / +1).
            The ends themselves take the end pieces' slopes: a plan at a bound keeps its sensitivity."""
            j = sum(ca.if_else(f >= thr[i], 1.0, 0.0) for i in range(1, last + 1))
            c = pick(j, cmd[:-1]) + (f - pick(j, thr[:-1])) * pick(j, tslope)
            return ca.if_else(f < thr[0], cmd[0], ca.if_else(f > thr[-1], cmd[-1], c))

        m = self.n_inputs
        queue = [ca.vertcat(x[5 + 2 * i], x[6 + 2 * i]) for i in range(m)]
        new_cmd = ca.vertcat(command(tau[0]), command(tau[1]))
        old, new = self._acting(queue, new_cmd)
        st = x[0:5]
        for h, acts_new in self.segments:
            st = self._substep_function(h)(st, new if acts_new else old)
        return ca.vertcat(st, *(queue[1:] + [new_cmd] if m else []))

    # ---- records
    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {"params": asdict(self.params), "latency": float(self.latency), "odom_phase": float(self.odom_phase),
                "ts": float(self.ts), "history": int(self.history)}

    @classmethod
    def from_dict(cls, d: dict, where: str = "model.json") -> "HeronEquations":
        try:
            return cls(HeronParams(**d["params"]), float(d["latency"]), float(d.get("odom_phase", 0.0)),
                       float(d.get("ts", TS)), int(d.get("history", HISTORY_STEPS)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: invalid plant equations ({type(exc).__name__}: {exc})") from None


__all__ = ["EQUATIONS_VERSION", "HISTORY_STEPS", "HeronEquations"]

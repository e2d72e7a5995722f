"""Open-loop ceilings: the best any controller can do on a velocity task, on the plant's own equations.

A closed-loop fit says little about the predictor when no thrust sequence could do much better.
For a velocity task (a reference, a run length, the scored axis and its fit window, eq. 4.8 on
the true response) this module finds the best open-loop thrust sequence on the built-in Heron's
equations (models/truth_equations.py), relaxed where that only widens what the boat can do:

- no thruster lag and no actuation latency: each thrust is held from the update on (the delivered
  thrust of the real chain stays within the same bounds, and for a scalar flow the values reachable
  in one step with a thrust varying inside its bounds are exactly those reached with a constant one);
- no measurement noise: the fit scores the true response, which an open-loop sequence does not see.

Yaw-rate tasks: r' depends on r and F_R - F_L only (no Coriolis term in yaw, heron.md), so a
dynamic program over r is exact for the relaxed problem: its cell form (each cell's cost bounded
below, its reach widened to the whole cell) is an upper bound on the fit of ANY controller; the
node form gives a sequence that reaches a fit just below it (the gap is the grid's resolution).

Surge tasks: with equal thrusts v = r = 0 and the same program over u is exact for the straight
line. Turning can help braking (the m v r term), so that is not a bound for every controller: a
gradient search over both thrusters (L-BFGS-B on single shooting, seeded starts around the
program's sequence) gives the best found, labelled so.

Every result also flies its sequence open loop on the plant itself (lag, latency, no noise): what
that exact sequence reaches on the real chain. Deterministic: the starts come from a seed.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..models.metrics import fit_percent

RELAXATIONS = ("no thruster lag", "no actuation latency", "no measurement noise")
GRID = {0: 5e-4, 2: 5e-4}  # DP grid spacing per axis: surge [m/s], yaw rate [rad/s] (our choice: < 0.05 fit points)
SEARCH_STARTS = 3  # seeded starts of the two-thruster search around the equal-thrust program's sequence
SEARCH_ITER = 200  # L-BFGS-B iterations per start
SEARCH_SUBSTEP = 0.02  # [s] RK4 step of the search (its result is re-scored on the plant's substeps)


# --------------------------------------------------------------------------- relaxed dynamics
def _scalar_flow(eq, axis: int):
    """phi(x, d): x one step Ts later under the held input d, for arrays; and the input's bounds
    (d_lo, d_hi) as functions of the per-thruster bounds. axis 2: d = F_R - F_L; axis 0: d = F_L + F_R
    with F_L = F_R (then v = r = 0)."""
    p = eq.params
    hs = [h for h, _ in eq.segments]
    if axis == 2:
        a, b, c = p.N_r / p.Iz, p.N_rr / p.Iz, p.half_beam / p.Iz
    elif axis == 0:
        a, b, c = p.X_u / p.m, p.X_uu / p.m, 1.0 / p.m
    else:
        raise ValueError(f"open-loop ceilings take the surge (0) or yaw-rate (2) axis, got {axis}")

    def f(x, d):
        return a * x + b * np.abs(x) * x + c * d

    def phi(x, d):
        if isinstance(x, float):  # one state: plain floats, ~50x faster than 1-element arrays
            for h in hs:
                k1 = a * x + b * abs(x) * x + c * d
                y = x + 0.5 * h * k1
                k2 = a * y + b * abs(y) * y + c * d
                y = x + 0.5 * h * k2
                k3 = a * y + b * abs(y) * y + c * d
                y = x + h * k3
                k4 = a * y + b * abs(y) * y + c * d
                x = x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
            return x
        x = np.asarray(x, float)
        for h in hs:
            k1 = f(x, d)
            k2 = f(x + 0.5 * h * k1, d)
            k3 = f(x + 0.5 * h * k2, d)
            k4 = f(x + h * k3, d)
            x = x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        return x

    return phi


def _input_range(axis: int, lo, hi) -> tuple[float, float]:
    lo = np.broadcast_to(np.asarray(lo, float), (2,))
    hi = np.broadcast_to(np.asarray(hi, float), (2,))
    if axis == 2:
        return float(lo[1] - hi[0]), float(hi[1] - lo[0])
    return 2.0 * float(max(lo)), 2.0 * float(min(hi))  # equal thrusts: each within both thrusters' bounds


def _thrusts(axis: int, d: np.ndarray, lo, hi) -> np.ndarray:
    """(F_L, F_R) per step realizing the scalar input d within the per-thruster bounds."""
    lo = np.broadcast_to(np.asarray(lo, float), (2,))
    hi = np.broadcast_to(np.asarray(hi, float), (2,))
    if axis == 0:
        return np.column_stack([d / 2.0, d / 2.0])
    fl_lo, fl_hi = np.maximum(lo[0], lo[1] - d), np.minimum(hi[0], hi[1] - d)  # F_R = F_L + d within its bounds
    fl = 0.5 * (fl_lo + fl_hi)
    return np.column_stack([fl, fl + d])


# --------------------------------------------------------------------------- range minima
def _range_min(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min and argmin of values[lo_j .. hi_j] for every j (inclusive bounds), by a sparse table."""
    n = len(values)
    levels = [(values, np.arange(n))]
    span = 1
    while 2 * span <= n:
        v, i = levels[-1]
        a, b = v[:n - 2 * span + 1], v[span:n - span + 1]
        take = b < a
        levels.append((np.where(take, b, a), np.where(take, i[span:n - span + 1], i[:n - 2 * span + 1])))
        span *= 2
    length = hi - lo + 1
    k = np.floor(np.log2(np.maximum(length, 1))).astype(int)
    out_v = np.empty(len(lo))
    out_i = np.empty(len(lo), dtype=np.int64)
    for lev in np.unique(k):
        sel = k == lev
        v, i = levels[lev]
        a_pos, b_pos = lo[sel], hi[sel] - (1 << lev) + 1
        va, vb = v[a_pos], v[b_pos]
        take = vb < va
        out_v[sel] = np.where(take, vb, va)
        out_i[sel] = np.where(take, i[b_pos], i[a_pos])
    return out_v, out_i


# --------------------------------------------------------------------------- the dynamic program
def scalar_program(phi, x0: float, targets: np.ndarray, weights: np.ndarray, d_lo: float, d_hi: float,
                   spacing: float, span: tuple[float, float]) -> dict:
    """Least weighted squared error sum_k w_k (x_k - target_k)^2, k = 0..N-1, of a scalar flow x_{k+1} =
    phi(x_k, d_k), d_k in [d_lo, d_hi], from x_0 = x0: {"bound_sse": a lower bound (cells), "d": the
    inputs of the node program's best path (N-1,), "path_sse": that path's error}.

    `span` must hold every state the flow can reach from x0 (it is widened to the steady states)."""
    targets = np.asarray(targets, float)
    weights = np.asarray(weights, float)
    N = len(targets)
    i_lo = int(math.floor(span[0] / spacing)) - 2
    i_hi = int(math.ceil(span[1] / spacing)) + 2
    nodes = spacing * np.arange(i_lo, i_hi + 1)
    n = len(nodes)
    half = 0.5 * spacing

    def idx_round(x):
        return np.clip(np.rint(x / spacing).astype(np.int64) - i_lo, 0, n - 1)

    cell_lo, cell_hi = idx_round(phi(nodes - half, d_lo)), idx_round(phi(nodes + half, d_hi))
    # the cells reachable from x0 (an interval: the flow is monotone) must stay off the grid's ends
    a = b = int(idx_round(np.array([float(x0)]))[0])
    for _ in range(N - 1):
        a, b = int(cell_lo[a]), int(cell_hi[b])
        if a == 0 or b == n - 1:
            raise ValueError("the program's grid does not hold every state the boat can reach: widen its span")
    p_lo = np.clip(np.ceil(phi(nodes, d_lo) / spacing - 1e-9).astype(np.int64) - i_lo, 0, n - 1)
    p_hi = np.clip(np.floor(phi(nodes, d_hi) / spacing + 1e-9).astype(np.int64) - i_lo, 0, n - 1)
    p_hi = np.maximum(p_hi, p_lo)
    # backward: cells (lower-bounded costs) and nodes (exact costs, with the argmins for the path)
    vb = weights[-1] * np.maximum(np.abs(nodes - targets[-1]) - half, 0.0) ** 2
    vp = weights[-1] * (nodes - targets[-1]) ** 2
    choice = np.empty((N, n), dtype=np.int32)
    for k in range(N - 2, 0, -1):
        mb, _ = _range_min(vb, cell_lo, cell_hi)
        mp, ip = _range_min(vp, p_lo, p_hi)
        choice[k] = ip
        vb = weights[k] * np.maximum(np.abs(nodes - targets[k]) - half, 0.0) ** 2 + mb
        vp = weights[k] * (nodes - targets[k]) ** 2 + mp
    # step 0 from the exact start
    c0 = weights[0] * (x0 - targets[0]) ** 2
    r_lo, r_hi = phi(float(x0), d_lo), phi(float(x0), d_hi)
    b_lo, b_hi = idx_round(np.array([r_lo]))[0], idx_round(np.array([r_hi]))[0]
    bound_sse = c0 + float(vb[b_lo:b_hi + 1].min()) if N > 1 else c0
    j_lo = int(np.clip(math.ceil(r_lo / spacing - 1e-9) - i_lo, 0, n - 1))
    j_hi = int(np.clip(math.floor(r_hi / spacing + 1e-9) - i_lo, j_lo, n - 1))
    path = [j_lo + int(np.argmin(vp[j_lo:j_hi + 1]))] if N > 1 else []
    for k in range(1, N - 1):
        path.append(int(choice[k][path[-1]]))
    # realize the path: the input of each step that lands on the next node (bisection on a monotone flow)
    x, d, xs = float(x0), [], [float(x0)]
    for j in path:
        goal = float(nodes[j])
        a, b = d_lo, d_hi
        fa = phi(x, a) - goal
        fb = phi(x, b) - goal
        if fa >= 0 or fb <= 0:  # the node is at (or, by rounding, just past) the end of the reach
            u = a if abs(fa) <= abs(fb) else b
        else:
            for _ in range(60):
                mid = 0.5 * (a + b)
                fm = phi(x, mid) - goal
                if fm < 0:
                    a = mid
                else:
                    b = mid
                if b - a < 1e-12:
                    break
            u = 0.5 * (a + b)
        d.append(u)
        x = phi(x, u)
        xs.append(x)
    xs = np.asarray(xs)
    return {"bound_sse": float(bound_sse), "d": np.asarray(d), "states": xs,
            "path_sse": float(np.sum(weights * (xs - targets) ** 2)), "nodes": int(n)}


# --------------------------------------------------------------------------- the two-thruster search
def _relaxed_rollout_function(eq, N: int, h_target: float):
    """casadi.Function(F (2, N-1)) -> nu (3, N-1): the relaxed 3-DOF equations from rest, RK4 steps of about h_target."""
    import casadi as ca

    p = eq.params
    n_sub = max(1, int(round(eq.ts / h_target)))
    h = eq.ts / n_sub
    nu = ca.SX.sym("nu", 3)
    F = ca.SX.sym("F", 2)

    def f(x):
        u, v, r = x[0], x[1], x[2]
        return ca.vertcat((p.m * v * r + p.X_u * u + p.X_uu * ca.fabs(u) * u + F[0] + F[1]) / p.m,
                          (-p.m * u * r + p.Y_v * v + p.Y_vv * ca.fabs(v) * v) / p.m,
                          (p.N_r * r + p.N_rr * ca.fabs(r) * r + p.half_beam * (F[1] - F[0])) / p.Iz)

    x = nu
    for _ in range(n_sub):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * (k2 + k3) + k4)
    step = ca.Function("relaxed_step", [nu, F], [x])
    return step.mapaccum("relaxed_rollout", N - 1)


def _relaxed_states(eq, thrusts: np.ndarray, h_target: float | None = None) -> np.ndarray:
    """(N, 3) states x_0 = 0 .. x_{N-1} under thrusts (N-1, 2) on the relaxed equations (plant substeps by default)."""
    h = min(h for h, _ in eq.segments) if h_target is None else h_target
    roll = _relaxed_rollout_function(eq, len(thrusts) + 1, h)
    xs = np.asarray(roll(np.zeros(3), np.asarray(thrusts, float).T)).T
    return np.vstack([np.zeros((1, 3)), xs])



def thrust_search(cost, Fs, lo, hi):
    """search(start, iterations): L-BFGS-B on a CasADi cost of the (2, N-1) thrusts Fs within [lo, hi]
    per thruster, from a (N-1, 2) start; scipy's result, its x row-major (N-1, 2)."""
    import casadi as ca
    from scipy.optimize import minimize

    flat = ca.vec(Fs)
    fg = ca.Function("fg", [flat], [cost, ca.gradient(cost, flat)])
    lo2 = np.broadcast_to(np.asarray(lo, float), (2,))
    hi2 = np.broadcast_to(np.asarray(hi, float), (2,))
    bounds = [(float(lo2[k % 2]), float(hi2[k % 2])) for k in range(flat.numel())]

    def fun(z):
        c, g = fg(z)
        return float(c), np.asarray(g, float).ravel()

    def search(start, iterations: int):
        z0 = np.clip(np.asarray(start, float), lo2, hi2).ravel()  # column-major vec of (2, N-1) = row-major (N-1, 2)
        return minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                        options={"maxiter": int(iterations), "maxfun": 4 * int(iterations)})

    return search

def two_thruster_search(eq, targets, weights, axis: int, lo, hi, starts: list[np.ndarray], *,
                        iterations: int = SEARCH_ITER) -> tuple[np.ndarray, dict]:
    """L-BFGS-B over both thrusters from each start (N-1, 2); the best sequence and what the search did."""
    import casadi as ca

    N = len(targets)
    roll = _relaxed_rollout_function(eq, N, SEARCH_SUBSTEP)
    Fs = ca.MX.sym("F", 2, N - 1)
    xs = roll(ca.DM.zeros(3), Fs)
    err = xs[axis, :].T - ca.DM(targets[1:])
    cost = ca.sum1(ca.DM(weights[1:]) * err ** 2)
    search = thrust_search(cost, Fs, lo, hi)
    best, best_c, runs = None, math.inf, []
    for s in starts:
        res = search(s, iterations)
        runs.append({"cost": float(res.fun), "iterations": int(res.nit)})
        if res.fun < best_c:
            best, best_c = res.x.reshape(N - 1, 2), float(res.fun)
    return best, {"starts": len(starts), "runs": runs, "iterations": int(iterations), "substep_s": SEARCH_SUBSTEP}


# --------------------------------------------------------------------------- a velocity task
def _fly_open_loop(eq, thrusts: np.ndarray) -> np.ndarray:
    """(N, 3) true velocities of the plant itself (lag, latency; no noise) under thrusts held from rest."""
    from ..plant.heron import HeronPlant

    plant = HeronPlant(params=eq.params, latency=eq.latency, odom_phase=eq.odom_phase)
    obs = plant.reset()
    out = [obs.true_nu]
    for tau in thrusts:
        out.append(plant.step(tau).true_nu)
    return np.asarray(out)


def velocity_ceiling(eq, reference, duration: float, axis: int, fit_from: float, lo, hi, *, seed: int = 0,
                     search: bool | None = None, spacing: float | None = None) -> dict:
    """The open-loop ceiling of a velocity task on the equations `eq` (a HeronEquations), see the module
    docstring. reference: control.references.Reference (already scaled to the boat); lo, hi: thrust bounds
    [N]. search: the two-thruster search (default: on the surge axis, where the program is not a bound)."""
    t0 = time.perf_counter()
    N = int(round(duration / eq.ts))
    t = eq.ts * np.arange(N)
    targets = reference.at(t)[:, axis]
    window = t >= fit_from - 1e-9
    weights = window.astype(float)
    den = float(np.linalg.norm(targets[window] - targets[window].mean()))
    phi = _scalar_flow(eq, axis)
    d_lo, d_hi = _input_range(axis, lo, hi)
    # the states the flow can reach from rest lie between its steady states at the input's ends
    grid = float(spacing or GRID[axis])
    xs_lo, xs_hi = 0.0, 0.0
    for _ in range(400):
        xs_lo, xs_hi = phi(xs_lo, d_lo), phi(xs_hi, d_hi)
    span = (min(xs_lo, 0.0) - 10 * grid, max(xs_hi, 0.0) + 10 * grid)
    prog = scalar_program(phi, 0.0, targets, weights, d_lo, d_hi, grid, span)

    def fit_of(sse):
        return 100.0 * (1.0 - math.sqrt(max(sse, 0.0)) / den)

    def scored(states):
        return float(fit_percent(targets[window], np.asarray(states)[window]))

    thrusts = _thrusts(axis, prog["d"], lo, hi)
    out = {"axis": "uvr"[axis], "steps": N, "fit_from_s": float(fit_from), "grid": grid, "nodes": prog["nodes"],
           "relaxations": list(RELAXATIONS), "program_fit": scored(prog["states"])}
    bound = fit_of(prog["bound_sse"])
    best_thrusts, best_fit = thrusts, out["program_fit"]
    if axis == 2:
        out.update(kind="bound", fit=bound, bound=bound,
                   method="dynamic program over the yaw rate (decoupled from surge and sway), cell form: a bound "
                          "for any controller")
    else:
        out.update(equal_thrust_bound=bound,
                   method="dynamic program over surge with equal thrusts (exact for the straight line), then a "
                          "gradient search over both thrusters: best found, not a bound")
    if search if search is not None else axis == 0:
        rng = np.random.default_rng(seed)
        starts = [thrusts + np.column_stack([e, -e]) for e in
                  (rng.normal(0.0, 2.0, N - 1) for _ in range(SEARCH_STARTS))]
        found, info = two_thruster_search(eq, targets, weights, axis, lo, hi, starts)
        f_found = scored(_relaxed_states(eq, found)[:, axis])
        info["fit"] = f_found
        out["search"] = info
        if f_found > best_fit:
            best_thrusts, best_fit = found, f_found
    if axis != 2:
        out.update(kind="best found", fit=best_fit, bound=None)
    out["best_found"] = best_fit
    out["on_plant"] = scored(_fly_open_loop(eq, best_thrusts)[:, axis])
    out["thrusts"] = np.round(best_thrusts, 6).tolist()
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


__all__ = ["GRID", "RELAXATIONS", "scalar_program", "two_thruster_search", "velocity_ceiling"]

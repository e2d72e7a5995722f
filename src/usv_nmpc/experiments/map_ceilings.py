"""Open-loop ceilings of the position maps on the plant's own equations (experiments/ceilings.py for the
velocity tasks).

- A waypoint map (the star): no controller completes it sooner than the shortest in-order path from
  the start through the acceptance circles, flown at the boat's speed bound. The speed bound comes
  from the equations' energy balance: the Coriolis terms do no work, the damping takes at least
  c1 s^2 + c2 s^3 / sqrt(2) (c1, c2 the smaller linear and quadratic surge/sway coefficients) and
  the thrusters give at most F s, so from rest the speed s never passes the root of F = c1 s +
  c2 s^2 / sqrt(2). A bound (no turning, no acceleration limit); beside it, the same path at the
  map's reference speed (not a bound: what a boat holding u_ref would need).
- A path map (the S): a boat free in speed can stay on the track (0 m is a trivial bound), so the
  ceiling is the least mean distance found for a boat that reaches the track's end in the time
  the truth NMPC took: a gradient search (L-BFGS-B, single shooting) on the equations without
  thruster lag and latency, started from the truth NMPC's own thrusts. Best found, not a bound;
  the sequence is also flown open loop on the plant itself.
"""
from __future__ import annotations

import math
import time

import numpy as np

SEARCH_ITER = 300  # L-BFGS-B iterations of the path search
SEARCH_SUBSTEP = 0.02  # [s] RK4 step of the search (re-scored on the plant's substeps)
END_WEIGHT = 10.0  # [1/m] weight of the squared distance to the track's end at the last sample
SMOOTH = 1e-4  # [m^2] the distance is sqrt(d^2 + SMOOTH) in the search (differentiable on the track)


def speed_bound(eq, hi_sum: float) -> float:
    """The boat's speed bound from rest [m/s] for thrusters giving at most hi_sum [N] together."""
    p = eq.params
    c1 = min(-p.X_u, -p.Y_v)
    c2 = min(-p.X_uu, -p.Y_vv) / math.sqrt(2.0)
    if c2 <= 0:
        return hi_sum / c1
    return (-c1 + math.sqrt(c1 * c1 + 4.0 * c2 * hi_sum)) / (2.0 * c2)


def shortest_disc_path(start, centers, radius: float) -> float:
    """Length of the shortest path from `start` touching the discs (centers, radius) in order (convex)."""
    from scipy.optimize import minimize

    c = np.asarray(centers, float)
    p0 = np.asarray(start, float)[:2]
    n = len(c)

    def length(z):
        pts = np.vstack([p0, z.reshape(n, 2)])
        d = np.diff(pts, axis=0)
        return float(np.sum(np.sqrt(np.sum(d * d, axis=1) + 1e-18)))

    def grad(z):
        pts = np.vstack([p0, z.reshape(n, 2)])
        d = np.diff(pts, axis=0)
        u = d / np.sqrt(np.sum(d * d, axis=1) + 1e-18)[:, None]
        g = u.copy()
        g[:-1] -= u[1:]
        return g.ravel()

    cons = [{"type": "ineq", "fun": (lambda z, i=i: radius ** 2 - np.sum((z[2 * i:2 * i + 2] - c[i]) ** 2)),
             "jac": (lambda z, i=i: _disc_jac(z, c[i], i, n))} for i in range(n)]
    res = minimize(length, c.ravel(), jac=grad, constraints=cons, method="SLSQP",
                   options={"maxiter": 500, "ftol": 1e-12})
    return float(res.fun)


def _disc_jac(z, center, i, n):
    g = np.zeros(2 * n)
    g[2 * i:2 * i + 2] = -2.0 * (z[2 * i:2 * i + 2] - center)
    return g


def star_ceilings(mission, eq, hi_sum: float) -> list[dict]:
    """The waypoint map's bound on completion time and, beside it, its time at the map's speed."""
    L = shortest_disc_path(mission.start, mission.waypoints, mission.acceptance_radius)
    s_max = speed_bound(eq, hi_sum)
    return [{"label": "open-loop ceiling, any controller (bound: shortest path at the speed bound)", "kind": "bound",
             "value": L / s_max, "path_m": L, "speed_bound": s_max, "format": ".1f",
             "relaxations": ["no acceleration or turning limit: the boat at its speed bound all the way"]},
            {"label": "shortest path at the map's speed (not a bound)", "kind": "reference", "value": L / mission.u_ref,
             "path_m": L, "u_ref": mission.u_ref, "format": ".1f"}]


def _track_distance2(track, x, y):
    """CasADi: the exact squared distance of (x, y) to the track (min over its lines and arcs); squared,
    so its derivative stays finite on the track."""
    import casadi as ca

    from ..control.tracks import Arc, Line

    ds = []
    for seg in track.segments:
        if isinstance(seg, Line):
            (ax, ay), (bx, by) = seg.start, seg.end
            dx, dy = bx - ax, by - ay
            t = ca.fmin(ca.fmax(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
            ds.append((x - ax - t * dx) ** 2 + (y - ay - t * dy) ** 2)
        elif isinstance(seg, Arc):
            cx, cy = seg.center
            rad = ca.sqrt((x - cx) ** 2 + (y - cy) ** 2 + 1e-12)
            phi = ca.atan2(y - cy, x - cx)
            sgn = math.copysign(1.0, seg.sweep)
            delta = sgn * (phi - seg.start_angle)
            delta = delta - 2 * math.pi * ca.floor(delta / (2 * math.pi))
            p0, p1 = seg.point(0.0), seg.point(seg.length)
            ends = ca.fmin((x - p0[0]) ** 2 + (y - p0[1]) ** 2, (x - p1[0]) ** 2 + (y - p1[1]) ** 2)
            ds.append(ca.if_else(delta <= abs(seg.sweep), (rad - seg.radius) ** 2, ends))
        else:
            raise ValueError(f"unknown track segment {type(seg).__name__}")
    out = ds[0]
    for d in ds[1:]:
        out = ca.fmin(out, d)
    return out


def _pose_rollout(eq, N: int, h_target: float):
    """casadi.Function (state0 (6), F (2, N-1)) -> states (6, N-1): relaxed 3-DOF with the plant's kinematics."""
    import casadi as ca

    p = eq.params
    n_sub = max(1, int(round(eq.ts / h_target)))
    h = eq.ts / n_sub
    s = ca.SX.sym("s", 6)  # u, v, r, x, y, psi
    F = ca.SX.sym("F", 2)

    def f(z):
        u, v, r, psi = z[0], z[1], z[2], z[5]
        return ca.vertcat((p.m * v * r + p.X_u * u + p.X_uu * ca.fabs(u) * u + F[0] + F[1]) / p.m,
                          (-p.m * u * r + p.Y_v * v + p.Y_vv * ca.fabs(v) * v) / p.m,
                          (p.N_r * r + p.N_rr * ca.fabs(r) * r + p.half_beam * (F[1] - F[0])) / p.Iz,
                          ca.cos(psi) * u - ca.sin(psi) * v, ca.sin(psi) * u + ca.cos(psi) * v, r)

    z = s
    for _ in range(n_sub):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * (k2 + k3) + k4)
    return ca.Function("pose_step", [s, F], [z]).mapaccum("pose_rollout", N - 1)


def path_ceiling(mission, eq, lo, hi, guess: np.ndarray, *, iterations: int = SEARCH_ITER) -> dict:
    """The path map's best found mean distance for a boat reaching the track's end within len(guess) + 1
    samples, from the thrust guess (N-1, 2) (the truth NMPC's); see the module docstring."""
    import casadi as ca

    from .ceilings import thrust_search

    t0 = time.perf_counter()
    guess = np.asarray(guess, float).reshape(-1, 2)
    N = len(guess) + 1
    start = np.array([0.0, 0.0, 0.0, *mission.start], float)
    end = mission.track.point(mission.track.length)
    roll = _pose_rollout(eq, N, SEARCH_SUBSTEP)
    Fs = ca.MX.sym("F", 2, N - 1)
    zs = roll(ca.DM(start), Fs)
    dist2 = ca.vertcat(*[_track_distance2(mission.track, zs[3, k], zs[4, k]) for k in range(N - 1)])
    d0 = float(mission.track.distances(np.asarray(mission.start[:2])[None])[0])
    cost = (ca.sum1(ca.sqrt(dist2 + SMOOTH)) + d0) / N \
        + END_WEIGHT * ((zs[3, N - 2] - end[0]) ** 2 + (zs[4, N - 2] - end[1]) ** 2)
    res = thrust_search(cost, Fs, lo, hi)(guess, iterations)
    best = res.x.reshape(N - 1, 2)
    fine = _pose_rollout(eq, N, min(h for h, _ in eq.segments))
    pts = np.vstack([mission.start[:2], np.asarray(fine(ca.DM(start), best.T))[3:5].T])
    reached = float(np.hypot(*(pts[-1] - end)))
    d = mission.track.distances(pts)
    plant_pts = _fly(mission, eq, best)
    return {"label": "open-loop best found (not a bound; reaches the end in the truth NMPC's time)",
            "kind": "best found", "value": float(d.mean()), "max_dist": float(d.max()), "format": ".4f",
            "end_miss_m": reached, "samples": N, "iterations": int(res.nit), "search": str(res.message),
            "on_plant": float(mission.track.distances(plant_pts).mean()),
            "relaxations": ["no thruster lag", "no actuation latency", "no measurement noise"],
            "seconds": round(time.perf_counter() - t0, 2)}


def _fly(mission, eq, thrusts) -> np.ndarray:
    """(N, 2) true positions of the plant itself flying the thrusts open loop from the map's start."""
    from ..plant.heron import HeronPlant

    plant = HeronPlant(params=eq.params, latency=eq.latency, odom_phase=eq.odom_phase, initial_eta=mission.start)
    out = [plant.reset().true_eta[:2]]
    for tau in thrusts:
        out.append(plant.step(tau).true_eta[:2])
    return np.asarray(out)


__all__ = ["path_ceiling", "shortest_disc_path", "speed_bound", "star_ceilings"]

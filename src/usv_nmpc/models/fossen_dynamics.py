"""The discrete Fossen model of thesis eq. (3.1) in NumPy: its 13 parameters, regressors and simulation.

    u+ = a1 u + a2 |u|u + a3 v r + a4 r^2 + a5 (F1 + F2)
    v+ = b1 v + b2 |v|v + b3 u r
    r+ = g1 r + g2 |r|r + g3 u v + g4 u r + g5 (F1 - F2)

with F1 = left and F2 = right thrust [N], one step = Ts = 0.1 s. Linear in theta per equation,
so the one-step-ahead least-squares fit is closed form (`one_step_least_squares`).
"""
from __future__ import annotations

import math

import numpy as np

PARAM_NAMES = ("alpha1", "alpha2", "alpha3", "alpha4", "alpha5",
               "beta1", "beta2", "beta3",
               "gamma1", "gamma2", "gamma3", "gamma4", "gamma5")
N_PARAMS = len(PARAM_NAMES)
# Columns of theta used by each equation (surge 0-4, sway 5-7, yaw 8-12).
SURGE, SWAY, YAW = slice(0, 5), slice(5, 8), slice(8, 13)


# --------------------------------------------------------------------------------------------
# parameters


def check_params(params, where: str = "parameters") -> dict[str, float]:
    """All 13 parameters present, numeric and finite; returns a clean {name: float} dict."""
    if not isinstance(params, dict):
        raise ValueError(f"{where}: expected a dict of the 13 Fossen parameters, got {type(params).__name__}")
    missing = [n for n in PARAM_NAMES if n not in params]
    if missing:
        raise ValueError(f"{where}: missing Fossen parameter(s) {missing}; need all of {list(PARAM_NAMES)}")
    unknown = sorted(set(params) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"{where}: unknown Fossen parameter(s) {unknown}; expected {list(PARAM_NAMES)}")
    out = {}
    for n in PARAM_NAMES:
        value = params[n]
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ValueError(f"{where}: parameter {n} = {value!r} is not a number")
        if not math.isfinite(float(value)):
            raise ValueError(f"{where}: parameter {n} = {value!r} is not finite")
        out[n] = float(value)
    return out


def params_to_vector(params: dict) -> np.ndarray:
    return np.array([params[n] for n in PARAM_NAMES], dtype=float)


def vector_to_params(theta) -> dict[str, float]:
    return {n: float(x) for n, x in zip(PARAM_NAMES, np.asarray(theta, float))}


# --------------------------------------------------------------------------------------------
# the model equations (NumPy)


def regressors(nu: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (3.1) is phi(nu, tau) . theta per state: (B,5) surge, (B,3) sway, (B,5) yaw regressors."""
    u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
    f1, f2 = tau[..., 0], tau[..., 1]
    phi_u = np.stack([u, np.abs(u) * u, v * r, r * r, f1 + f2], axis=-1)
    phi_v = np.stack([v, np.abs(v) * v, u * r], axis=-1)
    phi_r = np.stack([r, np.abs(r) * r, u * v, u * r, f1 - f2], axis=-1)
    return phi_u, phi_v, phi_r


def step_theta(theta: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """One step of eq. (3.1) for any leading batch shape: nu (..., 3), tau (..., 2) -> (..., 3)."""
    phi_u, phi_v, phi_r = regressors(nu, tau)
    return np.stack([phi_u @ theta[SURGE], phi_v @ theta[SWAY], phi_r @ theta[YAW]], axis=-1)


def simulate_theta(theta: np.ndarray, nu0: np.ndarray, tau: np.ndarray, bound: np.ndarray | None = None,
                   sensitivity: bool = False):
    """Free-run simulation of a record: x_0 = nu0, x_{k+1} = f(x_k, tau_k), k = 0 .. N-2.

    Returns X (N, 3) and, with `sensitivity`, S (N, 3, 13) = dX/dtheta, propagated as
    S_{k+1} = A_k S_k + B_k with A = df/dx and B = df/dtheta (x_0 does not depend on theta).
    With `bound` (3,), a simulated state beyond +-bound is clipped there (its sensitivity
    zeroed, the exact derivative of the clip): a diverging trial parameter then yields large
    but finite residuals, which the optimizer rejects.
    """
    a1, a2, a3, a4, a5, b1, b2, b3, g1, g2, g3, g4, g5 = (float(x) for x in theta)
    N = len(tau)
    x_u, x_v, x_r = (float(x) for x in nu0)
    fsum = (tau[:, 0] + tau[:, 1]).tolist()
    fdif = (tau[:, 0] - tau[:, 1]).tolist()
    lim = [math.inf] * 3 if bound is None else [float(b) for b in bound]
    lu, lv, lr = lim
    rows = [(x_u, x_v, x_r)]
    clipped = []  # (k + 1, state index) of every clip
    # Plain floats: ~10x faster than numpy for a 3-state recursion.
    for k in range(N - 1):
        n_u = a1 * x_u + a2 * abs(x_u) * x_u + a3 * x_v * x_r + a4 * x_r * x_r + a5 * fsum[k]
        n_v = b1 * x_v + b2 * abs(x_v) * x_v + b3 * x_u * x_r
        n_r = g1 * x_r + g2 * abs(x_r) * x_r + g3 * x_u * x_v + g4 * x_u * x_r + g5 * fdif[k]
        if not (-lu <= n_u <= lu and -lv <= n_v <= lv and -lr <= n_r <= lr):  # also catches NaN
            nxt = [n_u, n_v, n_r]
            for i in range(3):
                if not -lim[i] <= nxt[i] <= lim[i]:
                    if nxt[i] == nxt[i]:
                        nxt[i] = math.copysign(lim[i], nxt[i])
                    elif bound is not None:  # NaN (inf - inf) counts as the upper bound
                        nxt[i] = lim[i]
                    clipped.append((k + 1, i))
            n_u, n_v, n_r = nxt
        x_u, x_v, x_r = n_u, n_v, n_r
        rows.append((x_u, x_v, x_r))
    X = np.array(rows, dtype=float).reshape(N, 3)
    if not sensitivity:
        return X
    # A_k = df/dx and B_k = df/dtheta at (x_k, tau_k), all k at once; only S is sequential.
    xs = X[:-1]
    u, v, r = xs[:, 0], xs[:, 1], xs[:, 2]
    A = np.empty((N - 1, 3, 3))
    A[:, 0, 0] = a1 + 2 * a2 * np.abs(u)
    A[:, 0, 1] = a3 * r
    A[:, 0, 2] = a3 * v + 2 * a4 * r
    A[:, 1, 0] = b3 * r
    A[:, 1, 1] = b1 + 2 * b2 * np.abs(v)
    A[:, 1, 2] = b3 * u
    A[:, 2, 0] = g3 * v + g4 * r
    A[:, 2, 1] = g3 * u
    A[:, 2, 2] = g1 + 2 * g2 * np.abs(r) + g4 * u
    Bm = np.zeros((N - 1, 3, N_PARAMS))
    phi_u, phi_v, phi_r = regressors(xs, tau[:-1])
    Bm[:, 0, SURGE], Bm[:, 1, SWAY], Bm[:, 2, YAW] = phi_u, phi_v, phi_r
    S = np.zeros((N, 3, N_PARAMS))
    cut: dict[int, list[int]] = {}
    for k1, i in clipped:
        cut.setdefault(k1, []).append(i)
    for k in range(N - 1):
        np.matmul(A[k], S[k], out=S[k + 1])
        S[k + 1] += Bm[k]
        if k + 1 in cut:
            S[k + 1, cut[k + 1]] = 0.0
    return X, S


def one_step_least_squares(nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Closed-form one-step-ahead estimate: regress nu_{k+1} on phi(nu_k, tau_k), per equation."""
    phi_u, phi_v, phi_r = regressors(nu[:-1], tau[:-1])
    theta = np.empty(N_PARAMS)
    for cols, phi, target in ((SURGE, phi_u, nu[1:, 0]), (SWAY, phi_v, nu[1:, 1]), (YAW, phi_r, nu[1:, 2])):
        # Column scaling keeps the thrust column (tens of N) and velocity columns comparable.
        scale = np.linalg.norm(phi, axis=0)
        scale[scale == 0] = 1.0
        sol, *_ = np.linalg.lstsq(phi / scale, target, rcond=None)
        theta[cols] = sol / scale
    return theta


def state_bound(nu: np.ndarray, factor: float) -> np.ndarray:
    """The clip bound for `simulate_theta`: max(factor, 1) x max(max_k |nu_k,i|, 1) per state."""
    return max(factor, 1.0) * np.maximum(np.max(np.abs(nu), axis=0), 1.0)

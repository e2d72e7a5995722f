"""The discrete Fossen model of thesis eq. (3.1) and its grey-box identification (thesis 3.2.1, 4.3).

    u+ = a1 u + a2 |u|u + a3 v r + a4 r^2 + a5 (F1 + F2)
    v+ = b1 v + b2 |v|v + b3 u r
    r+ = g1 r + g2 |r|r + g3 u v + g4 u r + g5 (F1 - F2)

with F1 = left and F2 = right thrust [N], one step = Ts = 0.1 s. The model is linear in its 13
parameters, so a one-step-ahead least-squares fit is closed form; the thesis (MATLAB idnlgrey)
instead minimizes the *simulation* error of the whole record, which is what `fit` does: it
starts from the one-step estimate and refines it by output-error least squares with an exact
forward-sensitivity Jacobian (dx_k/dtheta propagated along the record).

The summary's fits are eq. (4.8) of the free-run simulation of the whole record (from the
measured nu_0, with the measured thrusts) against the measured velocities, as MATLAB's
`compare` reports them; its MSE is the mean over samples of the squared 2-norm of the (u, v, r)
error (`metrics.joint_mse`). That definition puts the thesis's own fits on this plant's signals
at the scale of Table 4.3's 0.007278; a mean over states as well would be 3x smaller.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .. import __version__
from ..config import NU_NAMES, THESIS_FOSSEN_FIT, THESIS_FOSSEN_MSE, THESIS_FOSSEN_PARAMS
from ..data.dataset import ExcitationError, excitation_report, records_label
from ..utils.io import atomic_directory, dumps_json, read_json, sha256_json
from .registry import ModelInfo
from .base import ARTIFACT_META, Predictor, Transition, register
from .boat import BoatRecord, boat_from_data, check_data_boat
from .metrics import fit_defined, fit_note, fit_percent, format_fit, joint_mse, mse_per_state

PARAM_NAMES = ("alpha1", "alpha2", "alpha3", "alpha4", "alpha5",
               "beta1", "beta2", "beta3",
               "gamma1", "gamma2", "gamma3", "gamma4", "gamma5")
N_PARAMS = len(PARAM_NAMES)
# Columns of theta used by each equation (surge 0-4, sway 5-7, yaw 8-12).
_SURGE, _SWAY, _YAW = slice(0, 5), slice(5, 8), slice(8, 13)

Weighting = Literal["noise", "std", "none"]


@dataclass
class FossenFitConfig:
    """How `FossenModel.fit` identifies the parameters (thesis 4.3, MATLAB idnlgrey-like)."""

    # Output weighting of the simulation error E (thesis 4.3 does not say which it used):
    # "none" = trace(E'E), W = I (MATLAB OutputWeight = eye): minimizes exactly the joint MSE
    #   that Table 4.3 reports; u, v, r share units of the same size (Table 4.4), so no rescaling
    #   is needed, and on the built-in plant it lands closest to Table 4.2 across seeds;
    # "std" = each state's error divided by its standard deviation (balances the states);
    # "noise" = det(E'E) (MATLAB OutputWeight 'noise'), by iterative reweighting, ~5x slower.
    weighting: Weighting = "none"
    noise_iterations: int = 30  # at most this many reweighting passes for "noise"
    noise_tol: float = 1e-7  # "noise" stops when log det(E'E/N) changes less than this between passes
    method: str = "lm"  # scipy least_squares method; "lm" (MINPACK) is fastest for 13 unbounded parameters
    max_nfev: int = 200  # residual evaluations per pass
    tol: float = 1e-10  # ftol = xtol = gtol of scipy least_squares
    output_error: bool = True  # False: stop at the one-step least-squares estimate
    divergence_bound: float = 10.0  # clip simulated |nu_i| at this x max|measured nu_i| (>= 1)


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
    return np.stack([phi_u @ theta[_SURGE], phi_v @ theta[_SWAY], phi_r @ theta[_YAW]], axis=-1)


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
    Bm[:, 0, _SURGE], Bm[:, 1, _SWAY], Bm[:, 2, _YAW] = phi_u, phi_v, phi_r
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
    for cols, phi, target in ((_SURGE, phi_u, nu[1:, 0]), (_SWAY, phi_v, nu[1:, 1]), (_YAW, phi_r, nu[1:, 2])):
        # Column scaling keeps the thrust column (tens of N) and velocity columns comparable.
        scale = np.linalg.norm(phi, axis=0)
        scale[scale == 0] = 1.0
        sol, *_ = np.linalg.lstsq(phi / scale, target, rcond=None)
        theta[cols] = sol / scale
    return theta


# --------------------------------------------------------------------------------------------
# identifiability: can the record determine the 13 parameters at all?

# Regressor diagnostics of Belsley, Kuh & Welsch (Regression Diagnostics, 1980, ch. 3): each
# equation's regressors scaled to unit length, not centred (eq. 3.1 has no intercept); condition
# index eta_k = s_max / s_k of that matrix; a parameter takes part in near-dependency k when more
# than half of its estimate's variance comes from it. BKW read eta > 30 as a moderate-to-strong
# dependency and eta ~ 1000 as one that leaves the parameters involved with no reliable digit.
# The thesis excitation (`collect`, seeds 0-11, noise 0 and 0.1) gives eta 5-20 on 120-764 s records,
# up to 27 on 40-60 s ones.
COND_WARN = 30.0  # above: the parameters involved are poorly excited (a warning naming them)
COND_ERROR = 1e3  # above: they are unidentifiable (an error)
ZERO_REGRESSOR_RMS = 1e-9  # a regressor whose RMS is below this is zero in every row
REGRESSORS = ("u", "|u|u", "v r", "r^2", "F_left + F_right", "v", "|v|v", "u r",
              "r", "|r|r", "u v", "u r", "F_left - F_right")  # of each parameter, in PARAM_NAMES order
EQUATIONS = (("surge", _SURGE), ("sway", _SWAY), ("yaw", _YAW))
# The parameters whose regressor holds a signal that the dataset's excitation check looks at.
_SIGNAL_PARAMS = {
    "F_left": ("alpha5", "gamma5"), "F_right": ("alpha5", "gamma5"),
    "F_left + F_right": ("alpha5",), "F_left - F_right": ("gamma5",),
    "u": ("alpha1", "alpha2", "beta3", "gamma3", "gamma4"), "v": ("alpha3", "beta1", "beta2", "gamma3"),
    "r": ("alpha3", "alpha4", "beta3", "gamma1", "gamma2", "gamma4"),
}


def _names(idx) -> str:
    return ", ".join(PARAM_NAMES[i] for i in idx)


def _ordered(params) -> list[str]:
    return [n for n in PARAM_NAMES if n in set(params)]


def regressor_diagnostics(nu: np.ndarray, tau: np.ndarray) -> dict:
    """Per equation: zero regressors, condition number and the near-dependencies (BKW, above).

    {"surge": {"condition": float, "zero": [param], "dependencies": [{"condition_index", "params"}]}, ...}
    """
    phis = regressors(nu[:-1], tau[:-1])
    out = {}
    for (eq, cols), phi in zip(EQUATIONS, phis):
        idx = np.arange(N_PARAMS)[cols]
        rms = np.sqrt(np.mean(phi ** 2, axis=0))
        live = rms >= ZERO_REGRESSOR_RMS
        entry = {"zero": [PARAM_NAMES[i] for i in idx[~live]], "condition": math.inf if not live.any() else 1.0,
                 "dependencies": []}
        if live.sum() >= 2:
            X = phi[:, live] / np.linalg.norm(phi[:, live], axis=0)
            _, sv, vt = np.linalg.svd(X, full_matrices=False)
            with np.errstate(divide="ignore"):
                cond_idx = sv[0] / sv
                share = vt.T ** 2 / sv ** 2  # (param, k): variance of parameter j from component k
            share = np.nan_to_num(share, nan=0.0, posinf=1e300)
            share /= share.sum(axis=1, keepdims=True)
            entry["condition"] = float(cond_idx[-1])
            for k in range(1, len(sv)):
                if cond_idx[k] > COND_WARN:
                    involved = np.flatnonzero(share[:, k] > 0.5)
                    if len(involved) < 2:  # the dependency's variance is split: name its two largest shares
                        involved = np.sort(np.argsort(share[:, k])[-2:])
                    entry["dependencies"].append({"condition_index": float(cond_idx[k]),
                                                  "params": [PARAM_NAMES[i] for i in idx[live][involved]]})
        out[eq] = entry
    return out


def identifiability(ds, what: str = "training") -> dict:
    """Check that a record can identify the 13 parameters; ExcitationError if it cannot.

    Returns {"excitation": dataset report, "regressors": diagnostics, "warnings": [str]}; a warning
    names the poorly excited parameters.
    """
    nu, tau = np.asarray(ds.nu, float), np.asarray(ds.tau, float)
    rep = excitation_report(ds)
    diag = regressor_diagnostics(nu, tau)
    errors, warnings, lost = [], [], set()
    for sig in rep.still:
        lost.update(_SIGNAL_PARAMS.get(sig, ()))
    errors += rep.errors
    for eq, d in diag.items():  # what the regressors add to the signals the excitation report names
        zero = [n for n in d["zero"] if n not in lost]
        if zero:
            regs = ", ".join(REGRESSORS[PARAM_NAMES.index(n)] for n in zero)
            errors.append(f"{eq} regressor{'s' if len(zero) > 1 else ''} {regs} "
                          f"{'are' if len(zero) > 1 else 'is'} zero in every row")
            lost.update(zero)
        bad = [dep for dep in d["dependencies"] if dep["condition_index"] > COND_ERROR]
        collinear = _ordered({n for dep in bad for n in dep["params"]})
        if any(n not in lost for n in collinear):
            regs = ", ".join(REGRESSORS[PARAM_NAMES.index(n)] for n in collinear)
            errors.append(f"{eq} regressors {regs} are (nearly) collinear (condition number "
                          f"{d['condition']:.3g} > {COND_ERROR:g})")
        lost.update(collinear)
        for dep in d["dependencies"]:
            if dep["condition_index"] <= COND_ERROR:
                i = [PARAM_NAMES.index(n) for n in dep["params"]]
                warnings.append(f"{eq} parameters {_names(i)} are poorly excited: regressors "
                                f"{', '.join(REGRESSORS[j] for j in i)} nearly collinear "
                                f"(condition index {dep['condition_index']:.3g} > {COND_WARN:g})")
    if errors:
        tail = f"; unidentifiable: {', '.join(_ordered(lost))}" if lost else ""
        raise ExcitationError(f"{records_label(ds, what + ' dataset')}: cannot identify the Fossen model: "
                              + "; ".join(errors) + tail)
    data_warnings = []
    for w, sig in zip(rep.warnings, _weak_signals(rep)):
        hit = _ordered(_SIGNAL_PARAMS.get(sig, ()))
        data_warnings.append(w + (f": {', '.join(hit)} poorly excited" if hit else ""))
    warnings = data_warnings + warnings
    return {"excitation": rep.to_json(), "regressors": diag, "warnings": warnings}


def _weak_signals(rep) -> list:
    """The signal each of the report's warnings is about (None for duration / moving fraction)."""
    out = []
    for w in rep.warnings:
        out.append(next((s for s in rep.weak if w.startswith(s + " ")), None))
    return out


# --------------------------------------------------------------------------------------------
# output-error identification


def _check_record(ds, what: str) -> tuple[np.ndarray, np.ndarray]:
    nu = np.asarray(ds.nu, float)
    tau = np.asarray(ds.tau, float)
    if nu.ndim != 2 or nu.shape[1] != 3 or tau.shape != (len(nu), 2):
        raise ValueError(f"{what} dataset: expected nu (N, 3) and tau (N, 2), got {nu.shape} and {tau.shape}")
    if len(nu) < 2 * N_PARAMS:
        raise ValueError(f"{what} dataset: {len(nu)} samples is too short to identify {N_PARAMS} parameters")
    for name, arr in (("nu", nu), ("tau", tau)):
        if not np.all(np.isfinite(arr)):
            row = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
            raise ValueError(f"{what} dataset: sample {row} (0-based) of {name} is not finite")
    return nu, tau


def _record_summary(theta: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> dict:
    """Free-run simulation of the whole record vs the measurement: fit (eq. 4.8) and MSE."""
    sim = simulate_theta(theta, nu[0], tau, bound=_bound(nu, 1e3))
    fits = fit_percent(nu, sim)
    return {
        "fit": {n: float(f) for n, f in zip(NU_NAMES, fits)},  # NaN where the measured state is constant
        "fit_note": {n: fit_note(f"the measured {n}") for n, f in zip(NU_NAMES, fits) if not fit_defined(f)},
        "mse": joint_mse(nu, sim),
        "mse_per_state": {n: float(m) for n, m in zip(NU_NAMES, mse_per_state(nu, sim))},
    }


def _bound(nu: np.ndarray, factor: float) -> np.ndarray:
    return max(factor, 1.0) * np.maximum(np.max(np.abs(nu), axis=0), 1.0)


class _Progress:
    """tqdm counter of model simulations (the number of passes and iterations is not known ahead),
    with the current pass and cost; shown only on a TTY and when asked."""

    def __init__(self, enabled: bool, desc: str):
        from ..utils.progress import progress_bar

        self.pass_no = 1
        self.bar = progress_bar(total=None, desc=desc, unit="sim", enabled=enabled, mininterval=0.2)

    def update(self, cost: float) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix({"pass": self.pass_no, "cost": f"{cost:.5g}"}, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def output_error_fit(nu: np.ndarray, tau: np.ndarray, theta0: np.ndarray, cfg: FossenFitConfig,
                     progress: bool = True, fallback: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Minimize sum_k e_k W e_k' with e_k = simulated - measured nu_k, k = 1 .. N-1, from theta0.

    W follows `cfg.weighting`. For "noise", W = (E'E/N)^-1 from the previous pass: the fixed
    point of this reweighting is the minimizer of det(E'E) (MATLAB's 'noise' OutputWeight).
    A search that starts or ends in a diverging simulation (states clipped at the bound) is
    retried from `fallback` (the one-step estimate); if that diverges too, RuntimeError.
    """
    bound = _bound(nu, cfg.divergence_bound)
    if cfg.weighting not in ("noise", "std", "none"):
        raise ValueError(f"unknown weighting '{cfg.weighting}'; expected 'noise', 'std' or 'none'")

    def diverges(theta) -> bool:
        X = simulate_theta(theta, nu[0], tau, bound)
        return bool(np.any(np.abs(X) >= bound * (1 - 1e-12)))

    bar = _Progress(progress, "Fossen output-error fit")
    try:
        start = "given"
        if fallback is not None and diverges(theta0):
            theta0, fallback, start = fallback, None, "one-step least squares (given start diverges)"
        theta, info = _search(nu, tau, theta0, cfg, bound, bar)
        if diverges(theta) and fallback is not None:
            theta, info = _search(nu, tau, fallback, cfg, bound, bar)
            start = "one-step least squares (search from the given start diverged)"
    finally:
        bar.close()
    if diverges(theta):
        raise RuntimeError("Fossen identification: the simulation diverges for the identified parameters "
                           "(record too short or not exciting enough, or not from a stable vessel?)")
    info.update(weighting=cfg.weighting, start=start)
    return theta, info


def _search(nu, tau, theta0, cfg: FossenFitConfig, bound, bar: "_Progress") -> tuple[np.ndarray, dict]:
    from scipy.optimize import least_squares

    y = nu[1:]
    std = np.std(nu, axis=0)
    std[std == 0] = 1.0
    L = np.eye(3) if cfg.weighting == "none" else np.diag(1.0 / std)
    passes = cfg.noise_iterations if cfg.weighting == "noise" else 1
    prev_logdet = math.inf
    theta = np.array(theta0, float)
    info: dict = {"passes": 0, "nfev": 0, "njev": 0}
    for p in range(passes):
        bar.pass_no = p + 1

        def residuals(th, L=L):
            X = simulate_theta(th, nu[0], tau, bound)
            res = ((X[1:] - y) @ L).ravel()
            bar.update(0.5 * float(res @ res))
            return res

        def jacobian(th, L=L):
            _, S = simulate_theta(th, nu[0], tau, bound, sensitivity=True)
            return np.einsum("ji,kjp->kip", L, S[1:]).reshape(-1, N_PARAMS)

        sol = least_squares(residuals, theta, jac=jacobian, method=cfg.method, x_scale="jac",
                            ftol=cfg.tol, xtol=cfg.tol, gtol=cfg.tol, max_nfev=cfg.max_nfev)
        theta = sol.x
        info["passes"] += 1
        info["nfev"] += int(sol.nfev)
        info["njev"] += int(sol.njev or 0)
        info["status"] = int(sol.status)
        info["message"] = str(sol.message)
        if cfg.weighting != "noise":
            break
        X = simulate_theta(theta, nu[0], tau, bound)
        if np.any(np.abs(X) >= bound * (1 - 1e-12)):
            break  # diverged: reweighting from here is meaningless
        E = X[1:] - y
        # Floor keeps W finite on (near) noise-free data, where E'E -> 0.
        lam = E.T @ E / len(E) + np.diag(np.maximum(1e-12 * std ** 2, 1e-30))
        logdet = float(np.linalg.slogdet(lam)[1])
        info["log_det_criterion"] = logdet
        if p > 0 and abs(logdet - prev_logdet) < cfg.noise_tol:
            break
        prev_logdet = logdet
        L = np.linalg.cholesky(np.linalg.inv(lam))
        L /= np.linalg.norm(L)  # the scale of W does not change the minimizer
    return theta, info


# --------------------------------------------------------------------------------------------
# the Predictor


@register
class FossenModel(Predictor):
    """Discrete Fossen model (thesis eq. 3.1), a one-step predictor rolled out recursively."""

    name = "fossen"
    info = ModelInfo(label="Fossen", color="tab:red", order=30, horizon_free=True)
    vel_history = 1
    thrust_history = 0
    trained_horizon = None

    def __init__(self, params: dict | None = None):
        self.params: dict[str, float] | None = None if params is None else check_params(params)
        self.summary: dict = {}
        self.train_hash: str | None = None
        self.boat: BoatRecord | None = None  # the boat of the training data (models/boat.py)

    @classmethod
    def thesis(cls) -> "FossenModel":
        """The thesis's identified model (Table 4.2)."""
        return cls(dict(THESIS_FOSSEN_PARAMS))

    @property
    def theta(self) -> np.ndarray:
        if self.params is None:
            raise RuntimeError("FossenModel has no parameters: fit() it, load() one, or pass params=")
        return params_to_vector(self.params)

    # ---- NumPy model -----------------------------------------------------------------------

    def step(self, nu, tau) -> np.ndarray:
        """(B, 3), (B, 2) -> (B, 3): nu_{k+1} by eq. (3.1), vectorized over the batch."""
        nu = np.asarray(nu, float)
        tau = np.asarray(tau, float)
        if nu.shape[-1:] != (3,) or tau.shape[-1:] != (2,) or nu.shape[:-1] != tau.shape[:-1]:
            raise ValueError(f"step: expected nu (B, 3) and tau (B, 2), got {nu.shape} and {tau.shape}")
        return step_theta(self.theta, nu, tau)

    def simulate(self, nu0, tau_seq) -> np.ndarray:
        """Free run from nu0 (3,) under tau_seq (N, 2): (N+1, 3) = nu_0 .. nu_N."""
        nu0 = np.asarray(nu0, float)
        tau_seq = np.asarray(tau_seq, float)
        if nu0.shape != (3,) or tau_seq.ndim != 2 or tau_seq.shape[1] != 2:
            raise ValueError(f"simulate: expected nu0 (3,) and tau_seq (N, 2), got {nu0.shape} and {tau_seq.shape}")
        # simulate_theta returns len(tau) states and ignores the last thrust row: pad by one.
        return simulate_theta(self.theta, nu0, np.vstack([tau_seq, np.zeros((1, 2))]))

    def predict(self, nu_hist, tau_hist, tau_future) -> np.ndarray:
        """(B, 1, 3), (B, 0, 2), (B, H, 2) -> (B, H, 3); a loop over the horizon, not the batch."""
        nu_hist = np.asarray(nu_hist, float)
        tau_future = np.asarray(tau_future, float)
        if nu_hist.ndim != 3 or nu_hist.shape[1] < 1 or nu_hist.shape[2] != 3:
            raise ValueError(f"predict: nu_hist must be (B, {self.vel_history}, 3), got {nu_hist.shape}")
        if tau_future.ndim != 3 or tau_future.shape[0] != nu_hist.shape[0] or tau_future.shape[2] != 2:
            raise ValueError(f"predict: tau_future must be (B, H, 2) with B = {nu_hist.shape[0]}, "
                             f"got {tau_future.shape}")
        theta = self.theta
        B, H = tau_future.shape[:2]
        out = np.empty((B, H, 3))
        x = nu_hist[:, -1, :]
        for j in range(H):
            x = step_theta(theta, x, tau_future[:, j, :])
            out[:, j] = x
        return out

    # ---- identification ----------------------------------------------------------------------

    def fit(self, train, val=None, progress: bool = True, config: FossenFitConfig | None = None,
            init: dict | None = None) -> "FossenModel":
        """Identify the 13 parameters on `train` (output error, see module docstring).

        init: starting parameters for the output-error search; default the one-step LS estimate.
        """
        cfg = config or FossenFitConfig()
        nu, tau = _check_record(train, "training")
        if val is not None:
            nu_val, tau_val = _check_record(val, "validation")
        excitation = identifiability(train, "training")
        t0 = time.perf_counter()
        theta_ls = one_step_least_squares(nu, tau)
        theta0 = theta_ls if init is None else params_to_vector(check_params(init, "init"))
        info: dict = {"weighting": cfg.weighting}
        theta = theta0
        if cfg.output_error:
            theta, info = output_error_fit(nu, tau, theta0, cfg, progress=progress,
                                           fallback=None if init is None else theta_ls)
            if init is None:
                info["start"] = "one-step least squares"
        elapsed = time.perf_counter() - t0
        self.params = check_params(vector_to_params(theta), "identified parameters")
        self.train_hash = train.content_hash() if hasattr(train, "content_hash") else None
        if hasattr(train, "nu"):
            self.boat = boat_from_data([train])
            if val is not None:
                check_data_boat(self.boat, val, "the validation set", self.name)
        tr = _record_summary(theta, nu, tau)
        summary = {
            "params": dict(self.params),
            "fit_train": tr["fit"],
            **({"fit_train_note": tr["fit_note"]} if tr["fit_note"] else {}),
            "mse_train": tr["mse"],
            "mse_train_per_state": tr["mse_per_state"],
            "one_step_ls_params": vector_to_params(theta_ls),
            "method": {"criterion": "output error" if cfg.output_error else "one-step least squares",
                       "samples": int(len(nu)), "seconds": round(elapsed, 3), **info},
            "excitation": {k: excitation[k] for k in ("excitation", "regressors")},
            "warnings": excitation["warnings"],
        }
        if val is not None:
            va = _record_summary(theta, nu_val, tau_val)
            summary.update(fit_val=va["fit"], mse_val=va["mse"], mse_val_per_state=va["mse_per_state"])
            if va["fit_note"]:
                summary["fit_val_note"] = va["fit_note"]
        self.summary = summary
        return self

    # ---- CasADi --------------------------------------------------------------------------------

    def _casadi_expr(self):
        import casadi as ca

        p = vector_to_params(self.theta)  # raises the clear error when unfitted
        nu = ca.MX.sym("nu", 3)
        tau = ca.MX.sym("tau", 2)
        u, v, r = nu[0], nu[1], nu[2]
        f1, f2 = tau[0], tau[1]
        nxt = ca.vertcat(
            p["alpha1"] * u + p["alpha2"] * ca.fabs(u) * u + p["alpha3"] * v * r + p["alpha4"] * r * r
            + p["alpha5"] * (f1 + f2),
            p["beta1"] * v + p["beta2"] * ca.fabs(v) * v + p["beta3"] * u * r,
            p["gamma1"] * r + p["gamma2"] * ca.fabs(r) * r + p["gamma3"] * u * v + p["gamma4"] * u * r
            + p["gamma5"] * (f1 - f2),
        )
        return nu, tau, nxt

    def casadi_step(self):
        """casadi.Function('fossen', [nu (3), tau (2)], [nu_next (3)])."""
        import casadi as ca

        nu, tau, nxt = self._casadi_expr()
        return ca.Function("fossen", [nu, tau], [nxt], ["nu", "tau"], ["nu_next"])

    def transition(self, horizon: int) -> Transition:
        self.check_horizon(horizon)
        nu, tau, nxt = self._casadi_expr()
        return Transition(
            structure="recursive", x=nu, u=tau, x_next=nxt, nu=nu,
            initial_state=lambda nu_hist, tau_hist: np.asarray(nu_hist, float).reshape(-1, 3)[-1].copy(),
            name=self.name,
        )

    # ---- artifacts -----------------------------------------------------------------------------

    def artifact_hash(self) -> str:
        return sha256_json({n: float(self.theta[i]) for i, n in enumerate(PARAM_NAMES)})

    def save(self, path) -> Path:
        path = Path(path)
        meta = {"model": self.name, "params": vector_to_params(self.theta), "summary": self.summary,
                "train_hash": self.train_hash, "version": __version__,
                "boat": None if self.boat is None else self.boat.to_dict()}
        with atomic_directory(path) as stage:
            (stage / ARTIFACT_META).write_text(dumps_json(meta))
        return path

    @classmethod
    def load(cls, path) -> "FossenModel":
        path = Path(path)
        meta_file = path / ARTIFACT_META
        if not meta_file.is_file():
            raise FileNotFoundError(f"{path}: not a model folder (no {ARTIFACT_META})")
        meta = read_json(meta_file, "model metadata")
        if not isinstance(meta, dict) or meta.get("model") != cls.name:
            found = meta.get("model") if isinstance(meta, dict) else meta
            raise ValueError(f"{meta_file}: model is {found!r}, expected '{cls.name}'")
        if "params" not in meta:
            raise ValueError(f"{meta_file}: no 'params' entry")
        model = cls(check_params(meta["params"], str(meta_file)))
        model.summary = meta.get("summary") or {}
        model.train_hash = meta.get("train_hash")
        model.boat = BoatRecord.from_dict(meta["boat"], str(meta_file)) if meta.get("boat") else None
        return model


def identify_fossen(train, val=None, progress: bool = True,
                    config: FossenFitConfig | None = None) -> tuple[FossenModel, dict]:
    """Fit a FossenModel on `train` and return it with its summary (params, fits, MSEs)."""
    model = FossenModel().fit(train, val, progress=progress, config=config)
    return model, model.summary


# --------------------------------------------------------------------------------------------
# report tables


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_fossen_tables(summary: dict) -> str:
    """Markdown: our parameters beside Table 4.2, our training fit and MSE beside Table 4.3."""
    params = summary["params"]
    lines = ["| Parameter | ours | thesis (Table 4.2) | difference | difference (%) |",
             "|---|---:|---:|---:|---:|"]
    for n in PARAM_NAMES:
        ours, ref = params[n], THESIS_FOSSEN_PARAMS[n]
        rel = 100.0 * (ours - ref) / abs(ref) if ref else None
        lines.append(f"| {n} | {ours:.6g} | {ref:.6g} | {ours - ref:+.3g} | {_fmt(rel, '+.1f')} |")
    fit_tr, fit_val = summary.get("fit_train", {}), summary.get("fit_val")
    names = {"u": "Surge", "v": "Sway", "r": "Yaw rate"}
    head = "| State | fit train (%) ours | thesis (Table 4.3) | difference |"
    rule = "|---|---:|---:|---:|"
    if fit_val is not None:
        head += " fit val (%) ours |"
        rule += "---:|"
    lines += ["", head, rule]
    for n in NU_NAMES:
        ours, ref = fit_tr.get(n), THESIS_FOSSEN_FIT[n]
        diff = format_fit(ours - ref, "+.2f", "") if fit_defined(ours) else format_fit(ours, unit="")
        row = f"| {names[n]} | {format_fit(ours, unit='')} | {ref:.2f} | {diff} |"
        if fit_val is not None:
            row += f" {format_fit(fit_val.get(n), unit='')} |"
        lines.append(row)
    mse = summary.get("mse_train")
    row = (f"| joint MSE | {_fmt(mse, '.6f')} | {THESIS_FOSSEN_MSE:.6f} | "
           f"{_fmt(None if mse is None else mse - THESIS_FOSSEN_MSE, '+.6f')} |")
    if fit_val is not None:
        row += f" {_fmt(summary.get('mse_val'), '.6f')} |"
    lines.append(row)
    return "\n".join(lines) + "\n"

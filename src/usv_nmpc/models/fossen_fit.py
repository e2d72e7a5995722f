"""Output-error (simulation-error) identification of the Fossen model, as MATLAB idnlgrey (thesis 4.3).

Starts from a given estimate (the one-step least squares) and minimizes the free-run simulation
error of the whole record by scipy least squares, with the exact forward-sensitivity Jacobian of
`simulate_theta`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .fossen_dynamics import N_PARAMS, simulate_theta, state_bound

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
    bound = state_bound(nu, cfg.divergence_bound)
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

"""Error measures shared by identification, evaluation and the report.

- `fit_percent`: thesis eq. (4.8), the normalized-RMSE fit of a response to a reference, with
  the mean taken of the reference (eq. 4.9). Same formula as MATLAB's `compare`/NRMSE fit.
- `horizon_mse`: thesis eq. (4.7), the mean over windows and horizon steps of the squared
  2-norm of the (u, v, r) error.
- `joint_mse`: the mean over samples of the squared 2-norm of the error of a whole simulated
  record, i.e. eq. (4.7) with one window spanning the record. MATLAB's estimation report
  (`Report.Fit.MSE`, (1/N) sum e(t)' e(t)) uses this definition; it is what Table 4.3 calls
  "the overall MSE computed jointly over surge, sway, and yaw".
- `mse_per_state`: mean squared error of each column.
"""
from __future__ import annotations

import numpy as np


CONSTANT_RTOL = 1e-12  # a reference varying less than this relative to its norm is constant (fit undefined)


def _pair(y_ref, y, what: str) -> tuple[np.ndarray, np.ndarray]:
    y_ref = np.asarray(y_ref, dtype=float)
    y = np.asarray(y, dtype=float)
    if y_ref.shape != y.shape:
        raise ValueError(f"{what}: reference shape {y_ref.shape} and response shape {y.shape} differ")
    if y_ref.size == 0:
        raise ValueError(f"{what}: empty signals")
    return y_ref, y


def fit_percent(y_ref, y, axis: int = 0):
    """Eq. (4.8): 100 (1 - ||y_ref - y|| / ||y_ref - mean(y_ref)||) over `axis`.

    A 1-D pair gives a float; an (N, m) pair gives one fit per column. 100 is a perfect match,
    0 is no better than the reference's own mean, and it is unbounded below. For a constant
    reference the denominator is zero and the fit is undefined: NaN (see `format_fit`, `fit_note`).
    """
    y_ref, y = _pair(y_ref, y, "fit_percent")
    num = np.linalg.norm(y_ref - y, axis=axis)
    den = np.linalg.norm(y_ref - y_ref.mean(axis=axis, keepdims=True), axis=axis)
    # Constant up to rounding: the mean of a constant is off by ~1e-16 relative, den is then not 0.
    constant = den <= CONSTANT_RTOL * np.linalg.norm(y_ref, axis=axis)
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = 100.0 * (1.0 - num / den)
    fit = np.where(constant, np.nan, fit)
    return float(fit) if np.ndim(fit) == 0 else fit


def fit_defined(fit) -> bool:
    return fit is not None and bool(np.isfinite(fit))


def format_fit(fit, spec: str = ".2f", unit: str = " %") -> str:
    """A fit for people: '92.67 %', or 'undefined' (NaN / None: eq. 4.8 on a constant reference)."""
    if not fit_defined(fit):
        return "undefined"
    return format(fit if isinstance(fit, float) else float(fit), spec) + unit  # a float subclass: its own format


def fit_note(what: str = "the reference") -> str:
    """The reason written beside an undefined (null) fit in JSON."""
    return f"undefined: {what} is constant, so eq. (4.8) divides by zero"


def horizon_mse(pred, target) -> float:
    """Eq. (4.7): mean over windows s and steps j of ||target[s, j] - pred[s, j]||_2^2.

    pred, target: (N, H, 3) (or (N, 3), read as H = 1), physical units.
    """
    target, pred = _pair(target, pred, "horizon_mse")
    if pred.ndim == 2:
        pred, target = pred[:, None, :], target[:, None, :]
    if pred.ndim != 3:
        raise ValueError(f"horizon_mse: expected (N, H, 3) arrays, got shape {pred.shape}")
    return float(np.mean(np.sum((target - pred) ** 2, axis=-1)))


def joint_mse(y_ref, y) -> float:
    """Mean over samples of the squared 2-norm of the error of (N, m) signals (Table 4.3 MSE)."""
    y_ref, y = _pair(y_ref, y, "joint_mse")
    if y.ndim != 2:
        raise ValueError(f"joint_mse: expected (N, m) arrays, got shape {y.shape}")
    return float(np.mean(np.sum((y_ref - y) ** 2, axis=1)))


def mse_per_state(y_ref, y) -> np.ndarray:
    """Mean squared error of each column of (N, m) signals."""
    y_ref, y = _pair(y_ref, y, "mse_per_state")
    return np.mean((y_ref - y) ** 2, axis=0)

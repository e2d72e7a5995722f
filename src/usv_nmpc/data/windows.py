"""Sliding windows for multi-step predictors (thesis 3.2.2.1, eq. 3.2).

Row k of a dataset holds nu_k (velocity at t_k) and tau_k (thrust held over [t_k, t_k + Ts)),
so nu_{k+1} follows from nu_k and tau_k, as in eq. (3.1). A window anchored at k holds

    nu_hist    = nu_{k-Hv+1} ... nu_k          (Hv rows, ends at the current velocity)
    tau_hist   = tau_{k-Hu} ... tau_{k-1}      (Hu rows, the thrusts already applied)
    tau_future = tau_k ... tau_{k+H-1}         (H rows, the planned thrusts)
    target     = nu_{k+1} ... nu_{k+H}         (H rows, what the model must predict)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


@dataclass(frozen=True)
class Windows:
    nu_hist: np.ndarray  # (N, Hv, 3)
    tau_hist: np.ndarray  # (N, Hu, 2)
    tau_future: np.ndarray  # (N, H, 2)
    target: np.ndarray  # (N, H, 3)
    anchor: np.ndarray  # (N,) row index k of each window

    def __len__(self) -> int:
        return len(self.anchor)

    def subset(self, idx) -> "Windows":
        return Windows(self.nu_hist[idx], self.tau_hist[idx], self.tau_future[idx], self.target[idx], self.anchor[idx])


def _win(a: np.ndarray, length: int, starts: np.ndarray) -> np.ndarray:
    """Rows a[s : s + length] for every s in starts, as an (N, length, dim) array."""
    if length == 0:
        return np.zeros((len(starts), 0, a.shape[1]))
    view = sliding_window_view(a, length, axis=0)  # (T-length+1, dim, length)
    return np.ascontiguousarray(view[starts].transpose(0, 2, 1))


def make_windows(nu: np.ndarray, tau: np.ndarray, vel_history: int, thrust_history: int, horizon: int,
                 stride: int = 1) -> Windows:
    """All windows of a record; a window exists where every sample it needs is inside the record."""
    nu = np.asarray(nu, float)
    tau = np.asarray(tau, float)
    if nu.ndim != 2 or nu.shape[1] != 3 or tau.shape != (len(nu), 2):
        raise ValueError(f"expected nu (T, 3) and tau (T, 2), got {nu.shape} and {tau.shape}")
    if vel_history < 1 or thrust_history < 0 or horizon < 1:
        raise ValueError(f"need vel_history >= 1, thrust_history >= 0, horizon >= 1; got "
                         f"{vel_history}, {thrust_history}, {horizon}")
    T = len(nu)
    k0 = max(vel_history - 1, thrust_history)
    k1 = T - 1 - horizon  # last anchor with nu_{k+H} inside
    if k1 < k0:
        raise ValueError(f"record of {T} samples is too short for history {k0} + horizon {horizon}")
    k = np.arange(k0, k1 + 1, stride)
    return Windows(
        nu_hist=_win(nu, vel_history, k - vel_history + 1),
        tau_hist=_win(tau, thrust_history, k - thrust_history),
        tau_future=_win(tau, horizon, k),
        target=_win(nu, horizon, k + 1),
        anchor=k,
    )

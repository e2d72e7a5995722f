"""The preparation's x0 map as a C function compiled into the solver library (ctypes side)."""
from __future__ import annotations

import numpy as np


class CInitialState:
    """x0 = initial_state(nu_hist, tau_hist) through a C function compiled into the solver library.

    The C is `int f(const double* nu_hist, const double* tau_hist, double* x0, const double* W)` (e.g.
    the Seq2Seq encoder pass, codegen/kernels.EncoderKernel: ~5 us instead of ~30-70 us of NumPy), W
    the address of the model's weight block in the library (codegen/weights.py). Histories of other
    shapes than the compiled ones go to `fallback` (the Transition's own initial_state).
    """

    def __init__(self, library: str, symbol: str, nx: int, vel_history: int, thrust_history: int, fallback,
                 weights: int = 0):
        import ctypes

        self._fun = getattr(ctypes.CDLL(library, mode=ctypes.RTLD_GLOBAL), symbol)
        self._fun.argtypes = [ctypes.c_void_p] * 4
        self._fun.restype = ctypes.c_int
        if not weights:
            raise ValueError(f"{library}: the x0 map {symbol} needs the address of its weight block")
        self._nu = np.zeros((vel_history, 3))
        self._tau = np.zeros((max(thrust_history, 1), 2))
        self._x0 = np.zeros(nx)
        self._ptrs = (self._nu.ctypes.data, self._tau.ctypes.data, self._x0.ctypes.data, int(weights))
        self._shapes = ((vel_history, 3), (thrust_history, 2))
        self.fallback = fallback

    def __call__(self, nu_hist, tau_hist) -> np.ndarray:
        nu, tau = np.asarray(nu_hist, dtype=float), np.asarray(tau_hist, dtype=float)
        if nu.shape != self._shapes[0] or tau.shape != self._shapes[1]:
            return self.fallback(nu_hist, tau_hist)
        self._nu[...] = nu
        self._tau[:len(tau)] = tau
        if self._fun(*self._ptrs):
            return self.fallback(nu_hist, tau_hist)
        return self._x0.copy()

"""From a Transition's `CodegenHooks` to the C sources the solvers compile.

Each function returns None when the model offers no hook for it; the OCP then uses CasADi's
generated code (AD of the MX expressions), which is all a model without hooks needs. A new kind
of hand-written step (another cell, another structure) adds its descriptor to models/base.py and
one branch here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ..models.base import CodegenHooks
from . import lstm


@dataclass(frozen=True)
class X0Source:
    """C of the x0 map: source(function_name) -> `int f(nu_hist, tau_hist, x0)`, and the history
    shapes it was written for."""

    source: Callable[[str], str]
    vel_history: int
    thrust_history: int


def model_step_source(hooks: CodegenHooks) -> Callable[..., str] | None:
    """(function_name, jac_layout=None) -> C of the model step and its transposed Jacobian (CasADi ABI:
    (x, u, p) -> (x_next, (d x_next / d [u; x])^T)), or None."""
    if hooks.lstm_step is not None:
        step = hooks.lstm_step

        def source(name: str, jac_layout: tuple[int, int] | None = None) -> str:
            return lstm.decoder_c_source(name, step, jac_layout=jac_layout)

        return source
    return None


def x0_source(hooks: CodegenHooks) -> X0Source | None:
    """The C twin of Transition.initial_state, or None."""
    if hooks.lstm_encoder is not None:
        enc = hooks.lstm_encoder
        return X0Source(lambda name: lstm.encoder_c_source(name, enc), enc.history, enc.history)
    return None

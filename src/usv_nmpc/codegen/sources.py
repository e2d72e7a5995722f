"""From a Transition's `CodegenHooks` to the C sources the solvers compile and the weight block they read.

A model that declares its network as standard layers (models/layers.py) gets C from the layer
kernels (codegen/kernels.py: the recursive step with its Jacobian and the x0 map; codegen/
multistep.py: the condensed horizon prediction with its Jacobian). The C holds the architecture
only; its numbers are one block (`ModelCode.weights`) that the solver reads at load time. A model
without such hooks uses CasADi's generated code (AD of the MX expressions), which is all it needs;
then its numbers are compiled in.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..models.base import CodegenHooks
from .kernels import EncoderKernel, StepKernel
from .weights import Packer


@dataclass(frozen=True)
class X0Source:
    """C of the x0 map: source(function_name) -> `int f(nu_hist, tau_hist, x0, W)` (W: the model's
    weight block), and the history shapes it was written for."""

    source: Callable[[str], str]
    vel_history: int
    thrust_history: int


@dataclass(frozen=True, eq=False)
class ModelCode:
    """The generated C a model's hooks give a solver, and the weight block all of it reads.

    step(name, jac_layout=None): C of (x, u, W) -> (x_next, (d x_next / d [u; x])^T), CasADi ABI;
    x0: the x0 map; multistep: the condensed prediction's kernel (codegen/multistep.py);
    parametric: the MX parameter column CasADi's code of x_next reads (values in `weights`)."""

    step: Callable[..., str] | None = None
    x0: X0Source | None = None
    multistep: object | None = None
    parametric: object | None = None
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))


def model_code(hooks: CodegenHooks) -> ModelCode:
    """The C of every hook the model offers, laid out in one weight block (the step first)."""
    pk = Packer()
    step = x0 = ms = par = None
    if hooks.step is not None:
        k = StepKernel(hooks.step, pk)
        step = k.source
    if hooks.encoder is not None:
        e = EncoderKernel(hooks.encoder, pk)
        x0 = X0Source(e.source, hooks.encoder.history, hooks.encoder.history)
    if hooks.multistep is not None:
        from .multistep import MultiStepKernel

        ms = MultiStepKernel(hooks.multistep, pk)
    if hooks.parametric is not None and step is None:
        pk.add(hooks.parametric.values)
        par = hooks.parametric.symbol
    return ModelCode(step, x0, ms, par, pk.values())


def model_step_source(hooks: CodegenHooks) -> Callable[..., str] | None:
    """(function_name, jac_layout=None) -> C of the model step and its transposed Jacobian (CasADi ABI:
    (x, u, W) -> (x_next, (d x_next / d [u; x])^T), W = `model_code(hooks).weights`), or None."""
    return model_code(hooks).step


def x0_source(hooks: CodegenHooks) -> X0Source | None:
    """The C twin of Transition.initial_state (reading `model_code(hooks).weights`), or None."""
    return model_code(hooks).x0

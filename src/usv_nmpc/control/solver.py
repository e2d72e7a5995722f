"""What the velocity and position OCP builders share: the acados set-up of an AcadosOcp, the
cache key and build of a solver with its codegen additions, the compiled x0 wiring, and the
solve / read-back calls of a compiled OCP (`CompiledOcp`, the base of both OCP classes)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..codegen import sources
from ..codegen.generate import SolverCode, StageDims, generate_solver, x0_symbol
from ..codegen.acados_patches import CodegenError
from ..codegen.stage_io import StageIO
from ..codegen.weights import WeightBlocks
from ..codegen.x0 import CInitialState
from ..models.base import Transition
from . import acados_env
from .options import AcadosOptions


def apply_acados_options(ocp, options: AcadosOptions, N: int, sqp: bool) -> None:
    """The shared acados set-up (Appendix A) on an AcadosOcp with N stages."""
    so = ocp.solver_options
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP" if sqp else options.nlp_solver_type
    so.hessian_approx = options.hessian_approx
    so.qp_solver = options.qp_solver
    so.qp_solver_iter_max = options.qp_solver_iter_max
    so.nlp_solver_max_iter = options.sqp_max_iter if sqp else options.nlp_solver_max_iter
    so.tol = options.tol
    so.print_level = 0
    so.qp_solver_cond_ric_alg = options.qp_solver_cond_ric_alg
    so.hpipm_mode = options.hpipm_mode
    so.ext_fun_compile_flags = options.compile_flags()
    so.tf = float(N)  # unit time steps: acados's stage-cost scaling by dt is then a no-op (eq. 3.5)
    ocp.dims.N = N


def linear_output(nu_expr, x, u):
    """If nu(x) is linear in x, the constant matrix d nu / d x; else None."""
    import casadi as ca

    J = ca.jacobian(nu_expr, x)
    if ca.depends_on(J, ca.vertcat(x, u)):
        return None
    Jnum = ca.Function("J", [x, u], [J])(np.zeros(x.shape[0]), np.zeros(u.shape[0]))
    off = ca.Function("o", [x, u], [nu_expr - ca.mtimes(J, x)])(np.zeros(x.shape[0]), np.zeros(u.shape[0]))
    if np.any(np.abs(np.asarray(off)) > 0):
        return None  # affine with an offset: keep NONLINEAR_LS
    return np.asarray(Jnum, dtype=float)


def model_x0_source(tr: Transition, options: AcadosOptions, has_step: bool) -> sources.X0Source | None:
    """The compiled x0 map a recursive OCP gets: the model's C x0 when it also has the C step
    (the x0 C goes into the step's file) and the solver runs Gauss-Newton."""
    if not (has_step and options.gauss_newton and tr.structure == "recursive"):
        return None
    return sources.x0_source(tr.hooks)


def solver_key(ocp: str, tr: Transition, options: AcadosOptions, model_hash: str, code: SolverCode,
               sqp: bool = False, **shape) -> dict:
    """The one cache key of a compiled OCP: which OCP, the model (structure, name, sizes in `shape`),
    the compiled options and the codegen additions. The model's artifact hash only when its numbers
    are compiled in: with its weights as data (code.weights_as_data) the generated sources' text
    (in code.cache_key()) holds its architecture, and every model of that architecture shares the solver."""
    return {"ocp": ocp, "model": "weights as data" if code.weights_as_data else model_hash,
            "structure": tr.structure, "name": tr.name, **shape, "options": options.solver_key(), "sqp": bool(sqp),
            **code.cache_key()}


def weight_code(tr: Transition, options: AcadosOptions) -> sources.ModelCode:
    """The generated C of the model's hooks and its weight block (none without Gauss-Newton: then
    acados's own code generation runs on the MX expressions)."""
    return sources.model_code(tr.hooks) if options.gauss_newton else sources.ModelCode()


def weight_fields(mc: sources.ModelCode, compiled_cost_free: bool) -> dict:
    """The SolverCode fields of a model's weight block: the slot is the last acados parameter of every
    stage (index 0 of a recursive OCP's p); weights as data when every compiled function reads its
    numbers there (compiled_cost_free: the cost holds none of them, e.g. LINEAR_LS)."""
    if mc.step is None and mc.parametric is None:
        return {}
    return {"slot_index": 0, "weight_symbol": mc.parametric, "weights_as_data": bool(compiled_cost_free)}


def condensed_cost(tr: Transition, mc: sources.ModelCode, H: int, ts: float):
    """(model name) -> our EXTERNAL cost C of the condensed position OCP (codegen/multistep.py), when the
    model declares its network as layers and nu_k is linear in its histories; else None."""
    if mc.multistep is None:
        return None
    V = linear_output(tr.nu, tr.x, tr.u)
    if V is None:
        return None
    from functools import partial

    from ..codegen.multistep import position_cost_sources

    return partial(position_cost_sources, stages=("initial", "path"), kernel=mc.multistep, n_hist=int(tr.x.shape[0]),
                   V=V, ts=float(ts))


def set_stage_params(solver, N: int, p: np.ndarray) -> None:
    """The same parameters p on every stage 0..N (the weight slot of a recursive OCP)."""
    for i in range(N + 1):
        solver.set(i, "p", p)


@dataclass
class Built:
    """A loaded solver with its one-call stage I/O and compiled x0 map (when it has them)."""

    handle: acados_env.SolverHandle
    io: StageIO | None
    x0: CInitialState | None
    slot: int = 0  # the model's weight block in the solver library (0: none)


def build_solver(key: dict, make_ocp: Callable[[str], object], options: AcadosOptions, code: SolverCode,
                 n_model_x: int, fallback_x0: Callable, weights: np.ndarray | None = None) -> Built:
    """Compile (or load from the cache) the solver with its codegen additions; register the model's
    weight block in it (when code.slot_index is set); wire the stage I/O and the compiled x0 map (n_model_x
    states of the model, fallback: the Transition's own x0)."""

    def hook(ocp, json_file):
        try:
            generate_solver(code, acados_env.template().AcadosOcpSolver.generate)(ocp, json_file)
        except CodegenError as e:
            raise acados_env.AcadosBuildError(str(e)) from None

    handle = acados_env.get_solver(key, make_ocp, options.use_cython, hook)
    name = handle.meta["model_name"]
    lib = str(handle.directory / f"libacados_ocp_solver_{name}.so")
    slot = 0
    if code.slot_index is not None:
        slot = WeightBlocks.slot(lib, name, np.zeros(0) if weights is None else weights)
    io = None
    if code.stage_io is not None:
        d = code.stage_io
        io = StageIO(handle.solver, d.N, d.nx, d.nu, d.ny_x, slot)
    x0 = None
    if code.x0 is not None:
        x0 = CInitialState(lib, x0_symbol(name), n_model_x, int(code.x0.vel_history), int(code.x0.thrust_history),
                           fallback_x0, WeightBlocks.address(lib, name, slot))
    return Built(handle, io, x0, slot)


def stage_dims(options: AcadosOptions, N: int, nx: int, ny: int, ny_x: int) -> StageDims | None:
    return StageDims(N=N, nx=nx, nu=2, ny=ny, ny_x=ny_x) if options.c_stage_io else None


def rti_step_for(options: AcadosOptions, recursive: bool) -> bool:
    """Our SQP_RTI step (codegen/rti_step.py) goes into the stage I/O's file: recursive OCPs with it."""
    return bool(options.c_rti_step and options.c_stage_io and recursive)


def solve_and_read(solver, structure: str, H: int, nx: int) -> tuple[int, np.ndarray, np.ndarray | None]:
    """One solver call; returns (status, plan (H, 2), state trajectory (H+1, nx) or None if condensed)."""
    status = int(solver.solve())
    if structure != "recursive":
        return status, solver.get(0, "u").reshape(H, 2), None
    plan = np.empty((H, 2))
    for i in range(H):
        plan[i] = solver.get(i, "u")
    xg = np.empty((H + 1, nx))
    for i in range(H + 1):
        xg[i] = solver.get(i, "x")
    return status, plan, xg


@dataclass
class CompiledOcp:
    """What a compiled OCP (velocity or position) holds and does the same way: its solver, the
    iterate left by the last solve and reset / solve / states / forget_states, through the
    one-call C path (`io`) when it has one, else the wrapper's get calls. With io, the OCP's
    `prepare` leaves its data in _pending for `solve`."""

    structure: str
    horizon: int
    nx: int  # acados state dimension
    handle: acados_env.SolverHandle
    options: AcadosOptions
    # keyword-only: each OCP adds its own positional fields after these
    compiled_x0: CInitialState | None = field(default=None, repr=False, kw_only=True)  # the model's x0 in C, if any
    io: StageIO | None = field(default=None, repr=False, kw_only=True)  # recursive: the one-call C path
    _x_guess: np.ndarray | None = field(default=None, init=False, repr=False)  # Python path: last state trajectory
    _iterate: bool = field(default=False, init=False, repr=False)  # the solver holds a solution to shift (C path)
    _pending: tuple | None = field(default=None, init=False, repr=False)  # C path: the prepared update

    @property
    def solver(self):
        return self.handle.solver

    def reset(self) -> None:
        self.solver.reset()  # zeroes the iterate (a position OCP's weights stay set)
        self._x_guess = None
        self._iterate = False
        self._pending = None

    def solve(self) -> tuple[int, np.ndarray]:
        """One RTI step (or full SQP); returns (status, plan (H, 2))."""
        if self.io is not None:
            pending, self._pending = self._pending, None
            if pending is not None:  # the prepared update and the RTI step in one C call
                status, plan = self.io.solve(*pending[:3], **pending[3])
            else:
                status, plan = int(self.solver.solve()), self.io.plan()
            self._iterate = True
            return status, plan
        status, plan, xg = solve_and_read(self.solver, self.structure, self.horizon, self.nx)
        if xg is not None:
            self._x_guess = xg
        return status, plan

    def update(self, x0_part, ref, nu_hist=None, tau_hist=None, warm: bool = False) -> tuple[int, np.ndarray]:
        """prepare + solve in one C call (needs `io`): x0 = [x0_part; the compiled x0 map of the
        histories] (or x0_part alone without a map), with `warm` the last solution shifted by one
        (its inputs clipped to the box); returns (status, plan (H, 2) clipped to the box)."""
        self._pending = None
        status, plan = self.io.update(x0_part, ref, nu_hist, tau_hist, warm=warm and self._iterate)
        self._iterate = True
        return status, plan

    def states(self) -> np.ndarray | None:
        """Recursive only: the state trajectory of the last solve (H+1, nx); call it before the next prepare."""
        if self.io is not None:
            return self.io.states() if self._iterate else None
        return self._x_guess

    def forget_states(self) -> None:
        self._x_guess = None
        self._iterate = False

"""What one solver adds to acados's generated code (`SolverCode`) and the generation with it.

Both OCP builders (velocity, position) describe their additions as a `SolverCode` and pass
`generate_solver(code)` to control.acados_env.get_solver as its generation hook; the same object
gives the part of the solver cache key that the additions change (`cache_key`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import os

from . import acados_patches, dynamics, rti_step, stage_io
from .output_condensing import OutputCondensing
from .sources import X0Source

CODEGEN = 10  # bump when the generated code changes in a way the other key parts do not show


@dataclass(frozen=True)
class StageDims:
    """Dimensions of the one-call stage I/O (codegen/stage_io.py): H stages, state nx, input nu,
    stage output ny of which the first ny_x are referenced (the rest: inputs, reference 0)."""

    N: int
    nx: int
    nu: int
    ny: int
    ny_x: int


@dataclass(frozen=True)
class SolverCode:
    """The extensions of one solver's generated code.

    jacobian: MX d x_next / d [x; u] in the acados model's symbols (else CasADi's AD).
    step_source: (function_name) -> C of `<name>_dyn_disc_phi_fun_jac` (value + transposed Jacobian,
        CasADi ABI), replacing CasADi's code of the per-stage hot function.
    x0: the compiled x0 map (in the dynamics' C file; it comes with step_source).
    gauss_newton: our derivative generation applies (the C step and the custom Jacobian cover
        value + Jacobian only, not exact Hessians).
    cond_alg: HPIPM full-condensing algorithm (0 "N2-nx3", acados's fixed choice; 1 "N3-nx2").
    stage_io: dimensions of the custom_update stage I/O, or None.
    rti_step: our SQP_RTI step in place of acados's (codegen/rti_step.py; it lives in the stage
        I/O's custom-update file, so it needs stage_io).
    slot_index: index in the acados parameters of the model's weight-block slot (codegen/weights.py): the C
        step and CasADi's code of a parametric x_next (weight_symbol) read the model's numbers there.
    external_cost: (model name) -> {file name: C} of an EXTERNAL cost (codegen/multistep.py), else
        acados's generation.
    weights_as_data: no model number is compiled in (the solver serves every model of its architecture).
    condensing: the RTI step condensed on the cost outputs instead (codegen/output_condensing.py;
        it falls back to rti_step's, so it needs rti_step).
    """

    jacobian: object | None = None
    step_source: Callable[[str], str] | None = None
    x0: X0Source | None = None
    gauss_newton: bool = True
    cond_alg: int | None = None
    stage_io: StageDims | None = None
    rti_step: bool = False
    slot_index: int | None = None
    weight_symbol: object | None = None
    external_cost: Callable[[str], dict] | None = None
    weights_as_data: bool = False
    condensing: OutputCondensing | None = None

    def __post_init__(self):
        if not self.gauss_newton and (self.step_source is not None or self.x0 is not None):
            raise ValueError("the C step and x0 map need Gauss-Newton (they carry no exact Hessian)")
        if self.x0 is not None and self.step_source is None:
            raise ValueError("the compiled x0 map comes with a C step: give step_source too")
        if self.rti_step and self.stage_io is None:
            raise ValueError("the RTI step is compiled into the stage I/O's custom update: give stage_io too")
        if self.condensing is not None and not self.rti_step:
            raise ValueError("the condensed RTI step falls back to our RTI step: give rti_step too")

    def cache_key(self) -> dict:
        """What these additions change in the compiled solver (sources by their text)."""
        from ..utils.io import sha256_json

        key = {"codegen": CODEGEN, "custom_jacobian": self.jacobian is not None,
               "stage_io": stage_io.CODEGEN if self.stage_io is not None else 0}
        if self.rti_step:
            key["rti_step"] = rti_step.CODEGEN
        if self.condensing is not None:
            key["output_condensing"] = sha256_json(self.condensing.key())[:20]
        if self.step_source is not None:
            key["c_fun_jac"] = sha256_json({"src": self.step_source("f")})[:20]  # a fixed name: the code itself
        if self.weights_as_data:
            key["weights"] = "data"
        if self.external_cost is not None:
            key["ext_cost"] = sha256_json(self.external_cost("f"))[:20]
        if self.weight_symbol is not None:
            key["parametric"] = int(self.weight_symbol.shape[0])
        if self.x0 is not None:
            key["c_initial_state"] = sha256_json({"src": self.x0.source("f0"), "nv": self.x0.vel_history,
                                                  "nt": self.x0.thrust_history})[:20]
        return key


def x0_symbol(model_name: str) -> str:
    """Name of the compiled x0 function in the solver library."""
    return f"{model_name}_initial_state"


def generate_solver(code: SolverCode, template_generate: Callable) -> Callable:
    """The generation hook (ocp, json_file) for acados_env.get_solver: acados_template's generation
    (`template_generate`, i.e. AcadosOcpSolver.generate) with these additions."""

    def hook(ocp, json_file):
        if code.stage_io is not None:
            stage_io.enable(ocp)  # acados's custom_update extension point
        gn = code.gauss_newton and ocp.solver_options.hessian_approx == "GAUSS_NEWTON"
        cwd = os.getcwd()
        try:
            if gn:  # acados's generic dynamics extension point: it copies the source from the cwd
                dynamics.use_generic(ocp.model)
                dynamics.write_source(ocp.code_export_directory, ocp.model, code.jacobian, code.step_source,
                                      None if code.x0 is None else code.x0.source, x0_symbol(ocp.model.name),
                                      code.slot_index, code.weight_symbol)
                os.chdir(ocp.code_export_directory)
            with acados_patches.template_generation(gn, None if code.external_cost is None else code.external_cost(ocp.model.name)):
                template_generate(ocp, json_file=json_file)
        finally:
            os.chdir(cwd)
        if code.cond_alg and ocp.solver_options.qp_solver == "FULL_CONDENSING_HPIPM":
            acados_patches.patch_cond_alg(ocp.code_export_directory, ocp.model.name, code.cond_alg)
        if code.stage_io is not None:
            d = code.stage_io
            stage_io.write_sources(ocp.code_export_directory, ocp.model.name,
                                   dict(N=d.N, nx=d.nx, nu=d.nu, ny=d.ny, ny_x=d.ny_x), rti_step=code.rti_step,
                                   condensing=code.condensing, x0_map=None if code.x0 is None else (
                                       x0_symbol(ocp.model.name), code.x0.vel_history, code.x0.thrust_history))

    return hook

"""What acados_template 0.2 offers no extension point for, in one place.

- `template_generation`: while acados_template generates a solver, its NONLINEAR_LS cost generator
  is swapped for ours (and its CasADi-version warning silenced: the wheel pins CasADi 3.6.7
  itself). Why: acados_template always generates and compiles the exact cost Hessian, even under
  Gauss-Newton, which never evaluates it; ours writes structural zeros (less code to compile).
  The dynamics need no swap: they use the generic extension point (codegen/dynamics.py).
  The swap is scoped to one generation (a context manager), never left in place. So is the swap
  of its EXTERNAL cost generator for our C of a cost (codegen/multistep.py), when we give one.
- `patch_cond_alg`: HPIPM's full-condensing algorithm, which acados 0.2 fixes to "N2-nx3", set in
  the generated solver C (no option exists).
"""
from __future__ import annotations

import contextlib
import os


class CodegenError(RuntimeError):
    """The generated code does not have the layout a patch expects."""


def nls_cost_generator(model, cost_name, stage_type, opts):
    """acados_template's NONLINEAR_LS code generation without the (unused under GN) Hessian."""
    import casadi as ca

    x, z, p, u = model.x, model.z, model.p, model.u
    if stage_type == "terminal":
        middle, u, y_expr = "_cost_y_e", ca.MX.sym("u", 0, 0), model.cost_y_expr_e
    elif stage_type == "initial":
        middle, y_expr = "_cost_y_0", model.cost_y_expr_0
    else:
        middle, y_expr = "_cost_y", model.cost_y_expr
    cost_dir = os.path.join(opts["code_export_directory"], f"{model.name}_cost")
    os.makedirs(cost_dir, exist_ok=True)
    ny = y_expr.shape[0]
    ux = ca.vertcat(u, x)
    jac = ca.jacobian(y_expr, ux).T
    y = ca.MX.sym("y", ny, 1)
    cwd = os.getcwd()
    os.chdir(cost_dir)
    try:
        co = dict(mex=False, casadi_int="int", casadi_real="double")
        base = cost_name + middle
        ca.Function(base + "_fun", [x, u, z, p], [y_expr]).generate(base + "_fun", co)
        ca.Function(base + "_fun_jac_ut_xt", [x, u, z, p], [y_expr, jac, ca.jacobian(y_expr, z)]).generate(
            base + "_fun_jac_ut_xt", co)
        nux = ux.shape[0]
        ca.Function(base + "_hess", [x, u, z, y, p], [ca.MX(nux, nux)]).generate(base + "_hess", co)
    finally:
        os.chdir(cwd)


COND_ALG_MARK = "/* usv_nmpc: HPIPM condensing algorithm */"


def patch_cond_alg(code_dir: str, model_name: str, cond_alg: int) -> None:
    """Make the generated solver set HPIPM's full-condensing algorithm (not exposed by acados 0.2).

    The call goes between acados's option set-up and the solver creation (the condensing workspace
    size depends on the algorithm). The path to HPIPM's argument struct is typed through acados's
    own headers: SQP and SQP_RTI options both start with `ocp_nlp_opts *`, whose xcond QP options
    hold the full-condensing options, whose first field is HPIPM's d_cond_qp_arg.
    """
    path = os.path.join(code_dir, f"acados_solver_{model_name}.c")
    with open(path) as fh:
        src = fh.read()
    call = f"    {model_name}_acados_create_6_set_opts(capsule);\n"
    if src.count(call) != 1 or '#include "acados_c/ocp_nlp_interface.h"' not in src:
        raise CodegenError(f"{path}: unexpected generated solver layout; cannot set the condensing "
                           f"algorithm (use the OCP option hpipm_cond_alg=0)")
    inc = ('#include "acados_c/ocp_nlp_interface.h"\n' + COND_ALG_MARK + "\n"
           '#include "acados/ocp_nlp/ocp_nlp_common.h"\n#include "acados/ocp_qp/ocp_qp_xcond_solver.h"\n'
           '#include "acados/ocp_qp/ocp_qp_full_condensing.h"\n#include "hpipm/include/hpipm_d_cond.h"\n')
    patch = (call + "    {  " + COND_ALG_MARK + "\n"
             "        ocp_nlp_opts *nlp_o = *(ocp_nlp_opts **) capsule->nlp_opts;\n"
             "        ocp_qp_full_condensing_opts *fc = nlp_o->qp_solver_opts->xcond_opts;\n"
             f"        d_cond_qp_arg_set_cond_alg({int(cond_alg)}, fc->hpipm_cond_opts);\n    }}\n")
    src = src.replace('#include "acados_c/ocp_nlp_interface.h"\n', inc, 1).replace(call, patch, 1)
    with open(path, "w") as fh:
        fh.write(src)


def external_cost_writer(sources: dict):
    """A stand-in for acados_template's EXTERNAL cost generation that writes our C files instead
    ({file name: C}, e.g. codegen/multistep.py's cost with its Gauss-Newton Hessian)."""

    def write(model, stage_type, opts):
        cost_dir = os.path.join(opts["code_export_directory"], f"{model.name}_cost")
        os.makedirs(cost_dir, exist_ok=True)
        mid = {"initial": "_cost_ext_cost_0", "path": "_cost_ext_cost", "terminal": "_cost_ext_cost_e"}[stage_type]
        names = [f for f in sources if f.startswith(model.name + mid + "_fun")]
        if len(names) != 3:
            raise CodegenError(f"no C for the {stage_type} EXTERNAL cost of {model.name}")
        for fname in names:
            with open(os.path.join(cost_dir, fname), "w") as fh:
                fh.write(sources[fname])

    return write


@contextlib.contextmanager
def template_generation(gauss_newton: bool = True, external_cost: dict | None = None):
    """acados_template's generation with our NONLINEAR_LS cost generator (Gauss-Newton only; see the
    module docstring) and, with `external_cost` ({file name: C}), our EXTERNAL cost files; restored on exit."""
    import acados.acados_template.acados_ocp_solver as aos

    saved = aos.generate_c_code_nls_cost, aos.check_casadi_version, aos.generate_c_code_external_cost
    aos.check_casadi_version = lambda: None
    if gauss_newton:
        aos.generate_c_code_nls_cost = nls_cost_generator
    if external_cost is not None:
        aos.generate_c_code_external_cost = external_cost_writer(external_cost)
    try:
        yield
    finally:
        aos.generate_c_code_nls_cost, aos.check_casadi_version, aos.generate_c_code_external_cost = saved

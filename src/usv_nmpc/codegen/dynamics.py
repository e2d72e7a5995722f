"""The discrete dynamics of a Gauss-Newton OCP through acados's generic extension point.

acados_template 0.2 compiles `model.dyn_generic_source` when `model.dyn_ext_fun_type = "generic"`
and calls `model.dyn_disc_fun` (value) and `model.dyn_disc_fun_jac` (value + (d x_next / d [u; x])^T)
with blasfeo arguments: in = (x, u) as `blasfeo_dvec_args`, out = (x_next as `blasfeo_dvec_args`,
the transposed Jacobian as `blasfeo_dmat_args`, (nu + nx) x nx1). We write that one file:

1. CasADi's code of x_next (and of its Jacobian, when there is no C step: the model's own MX
   Jacobian or CasADi's AD of x_next), compiled with the template's flags as before;
2. or the model's generated C step (CasADi ABI, codegen/kernels.py) for both, when it has one,
   and the compiled x0 map;
3. the library's weight-block registry (codegen/weights.py): the C step, and CasADi's code of a
   parametric x_next, read the model's numbers from a block whose slot is an acados parameter;
4. two small adapters from the generic calls to those CasADi-ABI functions: the state and input
   are read in place (and the parameters, and the weight block), the Jacobian is packed into
   acados's matrix with one blasfeo_pack_dmat (what acados's casadi wrapper does for a dense output).
Exact Hessians are not generated (Gauss-Newton never evaluates them).
"""
from __future__ import annotations

import os
from typing import Callable

from . import weights

SOURCE = "usv_nmpc_dynamics.c"


def fun_name(model_name: str) -> str:
    return f"{model_name}_dyn_disc_phi_fun"


def fun_jac_name(model_name: str) -> str:
    return f"{model_name}_dyn_disc_phi_fun_jac"


def _adapter(generic: str, target: str, nx: int, nu: int, nx1: int, jac: bool, n_out: int, w_arg: int | None,
             slot: int | None) -> str:
    """generic(in, out, params) -> target(x, u, [p,] W): out[0] the value, out[1] (jac) the packed
    transposed Jacobian. n_out: target's outputs (a C step has 2 even when only its value is asked for);
    w_arg: the argument that gets the weight block (None: no block); slot: its index in the parameters."""
    n_res = max(n_out, 2 if jac else 1)
    jac_c = (f"  double J[{(nu + nx) * nx1}];\n  res[1] = J;\n" if jac else
             ("  res[1] = 0;\n" if n_out > 1 else ""))
    pack = (f"  struct blasfeo_dmat_args* ja = (struct blasfeo_dmat_args*) out[1];\n"
            f"  blasfeo_pack_dmat({nu + nx}, {nx1}, J, {nu + nx}, ja->A, ja->ai, ja->aj);\n" if jac else "")
    w_c = ""
    if w_arg is not None:  # no block (the slot never set): NaN, a failed solve, never other numbers
        nan = f"for (int q = 0; q < {nx1}; ++q) fa->x->pa[fa->xi + q] = NAN;"
        if jac:
            nan += (f" struct blasfeo_dmat_args* jn = (struct blasfeo_dmat_args*) out[1];"
                    f" blasfeo_dgese({nu + nx}, {nx1}, NAN, jn->A, jn->ai, jn->aj);")
        w_c = (f"  arg[{w_arg}] = {weights.GET}((int) ((const double*) params)[{slot}]);\n"
               f"  if (!arg[{w_arg}]) {{ {nan} return 1; }}\n")
    return f"""
int {generic}(void** in, void** out, void* params) {{
  struct blasfeo_dvec_args* xa = (struct blasfeo_dvec_args*) in[0];
  struct blasfeo_dvec_args* ua = (struct blasfeo_dvec_args*) in[1];
  struct blasfeo_dvec_args* fa = (struct blasfeo_dvec_args*) out[0];
  int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
  {target}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const double* arg[sz_arg > 4 ? sz_arg : 4];
  double* res[sz_res > {n_res} ? sz_res : {n_res}];
  int iw[sz_iw > 1 ? sz_iw : 1];
  double w[sz_w > 1 ? sz_w : 1];
  arg[0] = xa->x->pa + xa->xi;
  arg[1] = ua->x->pa + ua->xi;
  arg[2] = (const double*) params;
{w_c}  res[0] = fa->x->pa + fa->xi;
{jac_c}  if ({target}(arg, res, iw, w, 0)) return 1;
{pack}  return 0;
}}
"""


def write_source(directory: str, model, jac_xu=None, step_source: Callable[[str], str] | None = None,
                 x0_source: Callable[[str], str] | None = None, x0_symbol: str | None = None,
                 slot: int | None = None, weight_symbol=None) -> str:
    """Write SOURCE for the acados `model` (x, u, p, disc_dyn_expr, name) into `directory` and point
    the model at it (dyn_ext_fun_type = "generic"); returns the file's path.

    jac_xu: MX d x_next / d [x; u] (else CasADi's AD), used when there is no step_source;
    step_source(name): C of the value + transposed Jacobian (CasADi ABI (x, u, W)) named `name`, used
        for the value too (no CasADi code of x_next then);
    x0_source(name): C of the x0 map, written under x0_symbol;
    slot: index in the acados parameters p of the model's weight block (codegen/weights.py), which
        the C step gets as its third argument; weight_symbol: the MX parameter column that x_next
        (CasADi's code) reads from that block. The library's block registry is always written."""
    import casadi as ca

    x, u, p, phi = model.x, model.u, model.p, model.disc_dyn_expr
    nx, nu, nx1 = x.shape[0], u.shape[0], phi.shape[0]
    if p is None or (hasattr(p, "shape") and p.shape[0] == 0) or isinstance(p, list):
        p = ca.MX.sym("p", 0, 1)
    if (step_source is not None or weight_symbol is not None) and slot is None:
        raise ValueError("a C step or parametric x_next reads a weight block: give its slot")
    if weight_symbol is not None and not ca.depends_on(phi, weight_symbol):
        raise ValueError(f"{model.name}: x_next does not read the parametric weights; give its parametric form")
    n = model.name
    value, value_jac = fun_name(n), fun_jac_name(n)
    parts = []
    ins = [x, u, p] + ([weight_symbol] if weight_symbol is not None else [])
    if step_source is None:
        cg = ca.CodeGenerator(SOURCE, dict(mex=False, casadi_int="int", casadi_real="double", with_header=False))
        # dense outputs: the adapters read them as dense column-major arrays (structural zeros written out)
        cg.add(ca.Function(value, ins, [ca.densify(phi)]))
        if jac_xu is None:
            jac_ux_T = ca.jacobian(phi, ca.vertcat(u, x)).T
        else:  # given as d phi / d [x; u]: acados wants (d phi / d [u; x])^T
            jac_ux_T = ca.horzcat(jac_xu[:, nx:], jac_xu[:, :nx]).T
        cg.add(ca.Function(value_jac, ins, [ca.densify(phi), ca.densify(jac_ux_T)]))
        parts.append(cg.dump())  # CasADi's code first: the hand-written C below may raise the optimization level
    else:
        parts.append(step_source(value_jac))
    if x0_source is not None:
        parts.append(x0_source(x0_symbol))
    parts.append(weights.registry_source(n))
    parts.append('\n#include <math.h>\n#include "acados/utils/external_function_generic.h"\n'
                 '#include "blasfeo/include/blasfeo_d_aux.h"\n')
    if step_source is not None:  # value and Jacobian from the one C step (the value without its Jacobian)
        parts.append(_adapter(model.dyn_disc_fun, value_jac, nx, nu, nx1, False, 2, 2, slot))
        parts.append(_adapter(model.dyn_disc_fun_jac, value_jac, nx, nu, nx1, True, 2, 2, slot))
    else:
        w_arg = 3 if weight_symbol is not None else None
        parts.append(_adapter(model.dyn_disc_fun, value, nx, nu, nx1, False, 1, w_arg, slot))
        parts.append(_adapter(model.dyn_disc_fun_jac, value_jac, nx, nu, nx1, True, 2, w_arg, slot))
    path = os.path.join(directory, SOURCE)
    with open(path, "w") as fh:
        fh.write("".join(parts))
    return path


def use_generic(model) -> None:
    """Point the acados model at SOURCE (before generation)."""
    model.dyn_ext_fun_type = "generic"
    model.dyn_generic_source = SOURCE
    model.dyn_disc_fun = f"{model.name}_usv_dyn_fun"
    model.dyn_disc_fun_jac = f"{model.name}_usv_dyn_fun_jac"

"""Which condensing an OCP gets: ours on the cost outputs where it applies, else HPIPM's, per
(state size, horizon) by the rule measured for it.

Output condensing (`output_plan`, codegen/output_condensing.py): a recursive OCP whose cost is
linear in the state (LINEAR_LS; the Seq2Seq, GRU and Fossen velocity and position OCPs), under
Gauss-Newton SQP_RTI with FULL_CONDENSING_HPIPM and our RTI step, is condensed in that step on
the few states the cost reads, exploiting the structural sparsity of d x_next / d x; the QP in
the 2H inputs is solved by HPIPM's dense IPM with acados's options. The same QP as HPIPM's full
condensing, fewer multiply-adds (docs/speed.md): at every horizon, so there is no rule to choose.
`VelocityOcpOptions(output_condensing=False)` keeps HPIPM's.

HPIPM's full condensing (the one-stage condensed MS-MLP form, the OCPs above with output
condensing off, non-linear outputs). Every OCP here is fully condensed (FULL_CONDENSING_HPIPM): the QP has 2H inputs against nx = 3 to
71 states, so a Riccati recursion per IPM iteration (PARTIAL_CONDENSING_HPIPM) costs more than
condensing once. Measured (docs/speed.md, same process, interleaved): PARTIAL was slower for the
Seq2Seq at H = 20 with every qp_solver_cond_N (1, 2, 5, 10, 20: 1.1x to 12x the full-condensing
update) and for Fossen at H = 20 and 40 (1.6x, 1.3x); at Fossen H = 80 it ties with the full
condensing chosen below.

What varies is HPIPM's full-condensing algorithm: "N3-nx2" (1) forms the condensed Hessian from the
explicit Gamma blocks, O(N^3 nu^2 nx); "N2-nx3" (0, acados's fixed choice) runs a Riccati-like
recursion, O(N nx^3). So N2-nx3 wins once nu N is large against nx. Measured update times of
N2-nx3 / N3-nx2 (thread CPU, medians): Seq2Seq (nx 67) 1.31 at H = 20, 1.17 at 40, 1.05 at 60, 0.93
at 80; Fossen (nx 3) 0.99 at 20, 0.86 at 40, 0.78 at 80; GRU (nx 35) 1.00 at 20, 0.96 at 40, 1.01 at
80 (near the crossover the two are within the noise of a shared machine). The rule: N2-nx3 when nu N >= 2 nx and N >= 40,
else N3-nx2; the N >= 40 part keeps the thesis's horizons (5, 12, 20), where the two never
differed by more than the noise, on the algorithm their results were computed with.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..codegen.output_condensing import OutputCondensing

N2_NX3, N3_NX2 = 0, 1


def cond_alg_for(nx: int, nu: int, N: int) -> int:
    """HPIPM's full-condensing algorithm for N stages of nx states and nu inputs (the rule above)."""
    return N2_NX3 if N >= 40 and nu * N >= 2 * nx else N3_NX2


def resolve(options, nx: int, nu: int, N: int):
    """`options` with hpipm_cond_alg set by the rule when it is None (the default), else as given."""
    if options.hpipm_cond_alg is not None:
        return options
    return replace(options, hpipm_cond_alg=cond_alg_for(nx, nu, N))


def state_pattern(x_next, x) -> np.ndarray:
    """Structural sparsity of d x_next / d x (bool, nx_next x nx) of a CasADi expression."""
    import casadi as ca

    sp = ca.jacobian_sparsity(x_next, x)
    rows, cols = sp.get_triplet()
    P = np.zeros(sp.shape, dtype=bool)
    P[np.asarray(rows, int), np.asarray(cols, int)] = True
    return P


def output_plan(options, x, x_next, Vx, Vx_e, N: int, sqp: bool = False) -> OutputCondensing | None:
    """The condensed step's plan for a recursive OCP with the linear stage / terminal outputs
    y = Vx x + Vu u, y_e = Vx_e x (None for a non-linear output), or None when it does not apply."""
    if Vx is None or Vx_e is None or sqp or not getattr(options, "output_condensing", False):
        return None
    if not (options.gauss_newton and options.nlp_solver_type == "SQP_RTI"
            and options.qp_solver == "FULL_CONDENSING_HPIPM" and options.c_stage_io and options.c_rti_step):
        return None
    return OutputCondensing.build(N, state_pattern(x_next, x), 2, Vx, Vx_e)

"""Which HPIPM condensing an OCP gets, per (state size, horizon), and the measurements behind the rule.

Every OCP here is fully condensed (FULL_CONDENSING_HPIPM): the QP has 2H inputs against nx = 3 to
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

N2_NX3, N3_NX2 = 0, 1


def cond_alg_for(nx: int, nu: int, N: int) -> int:
    """HPIPM's full-condensing algorithm for N stages of nx states and nu inputs (the rule above)."""
    return N2_NX3 if N >= 40 and nu * N >= 2 * nx else N3_NX2


def resolve(options, nx: int, nu: int, N: int):
    """`options` with hpipm_cond_alg set by the rule when it is None (the default), else as given."""
    if options.hpipm_cond_alg is not None:
        return options
    return replace(options, hpipm_cond_alg=cond_alg_for(nx, nu, N))

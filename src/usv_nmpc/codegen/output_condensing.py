"""The SQP_RTI step condensed on the cost outputs: C for the recursive OCPs with a linear output cost.

acados's full condensing (HPIPM, N3-nx2) forms the sensitivities Gamma of all nx states to all
inputs and Gamma^T Q Gamma with the dense (nu + nx)^2 stage Hessians: ~4.0 M multiply-adds for the
Seq2Seq at H = 20 (nx = 67), though the cost reads 3 of the 67 states. This step uses what HPIPM
cannot see:

- the cost is linear in the state (LINEAR_LS, y = Vx x + Vu u): only the rows of the output
  sensitivities C Gamma enter the condensed Hessian, (C Gamma)^T W (C Gamma) (a few rows, not nx);
- d x_next / d x is structurally sparse (the Seq2Seq: the nu columns are zero, d c'/d c and the
  c-part of d h'/d c diagonal). The sparsity pattern (from the model's CasADi expression) is turned
  at generation time into a short list of BLASFEO calls per stage (`propagation_plan`): dense
  blocks become dgemm, diagonal ones dgemm_nd; zero blocks cost nothing.

Per update (rti_phase 0, as acados's SQP_RTI): each stage's dynamics and Jacobian through acados's
model function (its A, B blocks land in acados's own QP memory), the forward propagation of the
input sensitivities of the states, the condensed Hessian and gradient accumulated output by output,
the QP in the inputs solved by HPIPM's dense IPM with acados's own solver arguments (mode,
tolerances, iteration limit), then the expansion: states by the linearized dynamics, dynamics
multipliers by the adjoint recursion, bound multipliers and slacks from the dense solution, and
acados's own line search and variable update. The QP is the one acados's full condensing builds
(the same variables, x0 eliminated), so the solution agrees to rounding and the QP tolerance, not
bit for bit.

`c_sources` returns the C pieces the stage I/O's custom-update file compiles (codegen/stage_io.py):
the step needs codegen/rti_step.py's step as its fallback (other RTI phases, a stage-0 state bound
that is not an equality, an OCP the checks at creation reject).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rti_step import STEP_TAIL

CODEGEN = 1  # bump when the C below changes (part of the solver cache keys)

GAP_ROWS = 3  # zero rows bridged inside one dense block (cheaper than another BLASFEO call)
HESSIAN_GROUP = 8  # stages per rank-update of the condensed Hessian (one pass over it per group, not per stage)


@dataclass(frozen=True)
class Op:
    """One BLASFEO call of the propagation Gn[:, rows] += G[:, cols] A^T[cols, rows].

    kind "gemm": cols j0 .. j0+L-1 (dense), rows r0 .. r0+R-1; "diag": A[r0 + t, j0 + t], t < L."""

    kind: str
    j0: int
    L: int
    r0: int
    R: int

    @property
    def madds(self) -> int:
        """Multiply-adds per propagated sensitivity row."""
        return self.L * self.R if self.kind == "gemm" else self.L


def ranges(indices, gap: int = 0, forbidden=frozenset()) -> list[tuple[int, int]]:
    """Sorted indices as (start, length) runs, bridging gaps of at most `gap` indices not in `forbidden`."""
    out: list[list[int]] = []
    for i in sorted(indices):
        if out:
            s, n = out[-1]
            hole = range(s + n, i)
            if len(hole) <= gap and not forbidden.intersection(hole):
                out[-1][1] = i - s + 1
                continue
        out.append([i, 1])
    return [(s, n) for s, n in out]


def propagation_plan(pattern: np.ndarray, gap: int = GAP_ROWS) -> tuple[Op, ...]:
    """BLASFEO calls of one propagation step from the structural pattern of d x_next / d x.

    pattern[r, j]: x_next_r depends on x_j. Columns are grouped into runs whose row supports are
    `fixed rows` (the same in every column) plus `moving rows` that shift by one per column (a
    diagonal); fixed rows become dense blocks (gemm), each moving row a diagonal (gemm_nd). Every
    structural nonzero is covered exactly once; rows bridged inside a dense block are structural
    zeros of every column of the run."""
    P = np.asarray(pattern, dtype=bool)
    nx1, nx = P.shape
    rows = [frozenset(np.flatnonzero(P[:, j]).tolist()) for j in range(nx)]
    ops: list[Op] = []
    j = 0
    while j < nx:
        if not rows[j]:
            j += 1
            continue
        L, fixed, moving = 1, rows[j], ()
        if j + 1 < nx and rows[j + 1]:
            f2 = rows[j] & rows[j + 1]
            m2 = tuple(sorted(rows[j] - f2))
            if all(m + 1 < nx1 for m in m2) and frozenset(m + 1 for m in m2) == rows[j + 1] - f2:
                fixed, moving, L = f2, m2, 2
                while (j + L < nx and all(m + L < nx1 for m in moving)
                       and rows[j + L] == fixed | frozenset(m + L for m in moving)):
                    L += 1
        taken = frozenset(m + t for m in moving for t in range(L))
        for r0, R in ranges(fixed, gap, taken):
            ops.append(Op("gemm", j, L, r0, R))
        for m in moving:
            ops.append(Op("diag", j, L, m, L))
        j += L
    # a dense block over every row goes first and overwrites (beta = 0): no zeroing pass
    ops.sort(key=lambda o: not (o.kind == "gemm" and o.r0 == 0 and o.R == nx1))
    return tuple(ops)


def restrict(ops: tuple[Op, ...], keep: frozenset) -> tuple[Op, ...]:
    """The calls of `ops` that produce the rows in `keep` (the last stage needs only the terminal
    cost's states)."""
    out = []
    for o in ops:
        if o.kind == "gemm":
            rows = [r for r in range(o.r0, o.r0 + o.R) if r in keep]
            out += [Op("gemm", o.j0, o.L, s, n) for s, n in ranges(rows)]
        else:
            ts = [t for t in range(o.L) if o.r0 + t in keep]
            out += [Op("diag", o.j0 + s, n, o.r0 + s, n) for s, n in ranges(ts)]
    return tuple(out)


def output_states(V: np.ndarray) -> tuple[tuple[int, int], ...]:
    """(start, length) runs of the states a linear output y = V x reads (the nonzero columns of V)."""
    return tuple(ranges(np.flatnonzero(np.any(np.asarray(V) != 0, axis=0)).tolist()))


@dataclass(frozen=True)
class OutputCondensing:
    """What the condensed step is generated for: H stages, nx states, nu inputs, ny stage outputs
    (ny_e terminal), the states the stage / terminal outputs read and the propagation plan."""

    N: int
    nx: int
    nu: int
    ny: int
    ny_e: int
    out_states: tuple[tuple[int, int], ...]
    out_states_e: tuple[tuple[int, int], ...]
    ops: tuple[Op, ...]

    @classmethod
    def build(cls, N: int, pattern: np.ndarray, nu: int, Vx: np.ndarray, Vx_e: np.ndarray) -> "OutputCondensing":
        P = np.asarray(pattern, dtype=bool)
        if P.shape[0] != P.shape[1]:
            raise ValueError(f"output condensing: d x_next / d x must be square, got {P.shape}")
        Vx, Vx_e = np.atleast_2d(Vx), np.atleast_2d(Vx_e)
        if Vx.shape[1] != P.shape[0] or Vx_e.shape[1] != P.shape[0]:
            raise ValueError(f"output condensing: Vx {Vx.shape} / Vx_e {Vx_e.shape} do not match nx = {P.shape[0]}")
        return cls(int(N), int(P.shape[0]), int(nu), int(Vx.shape[0]), int(Vx_e.shape[0]), output_states(Vx),
                   output_states(Vx_e), propagation_plan(P))

    @property
    def last_ops(self) -> tuple[Op, ...]:
        keep = frozenset(s + i for s, n in self.out_states_e for i in range(n))
        return restrict(self.ops, keep)

    def madds(self) -> dict:
        """Multiply-adds of one update by part, and HPIPM's Gamma propagation for the same OCP (N3-nx2:
        the dense nx x nx A on every column)."""
        per_row = sum(o.madds for o in self.ops)
        last = sum(o.madds for o in self.last_ops)
        N, nu, nx = self.N, self.nu, self.nx
        rows = [nu * k + 1 for k in range(N)]  # input sensitivities and the free response, stage k -> k + 1
        prop = sum(r * per_row for r in rows[:-1]) + rows[-1] * last
        n_out = sum(n for _, n in self.out_states)
        hess, g, cols = 0, min(HESSIAN_GROUP, N + 1), 0
        for k in range(N + 1):
            m, ny = nu * k + (nu if k < N else 0), self.ny if k < N else self.ny_e
            hess += nu * k * n_out * ny + m * ny * ny  # E (the read states' rows of G), F = E W
            cols += ny
            if (k + 1) % g == 0 or k == N:  # one rank-(g ny) update of the Hessian and the gradient
                hess += m * (m + 1) // 2 * cols + m * cols
                cols = 0
        expand = N * (per_row + nu * nx)  # dx by the dynamics; pi by the adjoint: the same again
        return {"per_row": per_row, "dense_per_row": nx * nx, "propagation": prop, "hessian": hess,
                "expansion": 2 * expand, "total": prop + hess + 2 * expand,
                "hpipm_propagation": sum((nu * k + 1) * nx * nx for k in range(1, N))}

    def key(self) -> dict:
        """What the compiled step depends on: its C (the plan written out) and the codegen version."""
        from ..utils.io import sha256_json

        return {"codegen": CODEGEN, "src": sha256_json({"src": step_source(self)})[:20]}


def _ops_c(ops: tuple[Op, ...], nu: int, nx: int, zero=None) -> str:
    """C body: Gn[0:m, :] = G[0:m, :] A^T by the plan (BAbt = [B^T; A^T], A^T row j = nu + j); zero:
    the (start, length) column runs to clear first (default: all, unless the first call covers them)."""
    lines = []
    full_first = bool(ops) and ops[0].kind == "gemm" and ops[0].r0 == 0 and ops[0].R == nx and zero is None
    if not full_first:
        lines += [f"    blasfeo_dgese(m, {n}, 0.0, Gn, 0, {s});" for s, n in (zero or ((0, nx),))]
    for i, o in enumerate(ops):
        beta = "0.0" if (i == 0 and full_first) else "1.0"
        if o.kind == "gemm":
            lines.append(f"    blasfeo_dgemm_nn(m, {o.R}, {o.L}, 1.0, G, 0, {o.j0}, BAbt, {nu + o.j0}, {o.r0}, {beta}, "
                         f"Gn, 0, {o.r0}, Gn, 0, {o.r0});")
        else:
            lines.append(f"    blasfeo_ddiaex({o.L}, 1.0, BAbt, {nu + o.j0}, {o.r0}, dg, 0);")
            lines.append(f"    blasfeo_dgemm_nd(m, {o.L}, 1.0, G, 0, {o.j0}, dg, 0, {beta}, Gn, 0, {o.r0}, Gn, 0, {o.r0});")
    return "\n".join(lines)


def _av_c(ops: tuple[Op, ...], nu: int) -> str:
    """C body: z[zi + r] += sum_j A[r, j] v[vi + j] by the plan."""
    out = []
    for o in ops:
        if o.kind == "gemm":
            out.append(f"    blasfeo_dgemv_t({o.L}, {o.R}, 1.0, BAbt, {nu + o.j0}, {o.r0}, v, vi + {o.j0}, 1.0, z, zi + {o.r0}, "
                       f"z, zi + {o.r0});")
        else:
            out.append(f"    for (int t = 0; t < {o.L}; t++) BLASFEO_DVECEL(z, zi + {o.r0} + t) += "
                       f"BLASFEO_DMATEL(BAbt, {nu + o.j0} + t, {o.r0} + t) * BLASFEO_DVECEL(v, vi + {o.j0} + t);")
    return "\n".join(out) or "    (void) BAbt; (void) v; (void) vi; (void) z; (void) zi;"


def _atv_c(ops: tuple[Op, ...], nu: int) -> str:
    """C body: w[wi + j] += sum_r A[r, j] p[r] by the plan."""
    out = []
    for o in ops:
        if o.kind == "gemm":
            out.append(f"    blasfeo_dgemv_n({o.L}, {o.R}, 1.0, BAbt, {nu + o.j0}, {o.r0}, p, {o.r0}, 1.0, w, wi + {o.j0}, "
                       f"w, wi + {o.j0});")
        else:
            out.append(f"    for (int t = 0; t < {o.L}; t++) BLASFEO_DVECEL(w, wi + {o.j0} + t) += "
                       f"BLASFEO_DMATEL(BAbt, {nu + o.j0} + t, {o.r0} + t) * BLASFEO_DVECEL(p, {o.r0} + t);")
    return "\n".join(out) or "    (void) BAbt; (void) p; (void) w; (void) wi;"


def _rows_c(runs, row0: int, stmt: str) -> str:
    """C loops running `stmt` over the rows row0 + i of the states i in `runs`."""
    return "\n".join(f"            for (r = {row0 + s}; r < {row0 + s + n}; r++) {stmt.format(row='r')}" for s, n in runs)


def _outputs_c(runs, row0: int, ny: int) -> str:
    """C body: E[0:m, c0:c0+ny] = G[0:m, states] Cyt[row0 + states, :]."""
    if not runs:
        return f"    blasfeo_dgese(m, {ny}, 0.0, E, 0, c0);"
    return "\n".join(f"    blasfeo_dgemm_nn(m, {ny}, {n}, 1.0, G, 0, {s}, Cyt, {row0 + s}, 0, {'0.0' if i == 0 else '1.0'}, "
                     f"E, 0, c0, E, 0, c0);" for i, (s, n) in enumerate(runs))


INCLUDES = """#include <stdlib.h>
#include "acados/ocp_nlp/ocp_nlp_dynamics_disc.h"
#include "acados/ocp_nlp/ocp_nlp_cost_ls.h"
#include "acados/ocp_nlp/ocp_nlp_constraints_bgh.h"
#include "acados/dense_qp/dense_qp_hpipm.h"
#include "acados/utils/external_function_generic.h"
#include "blasfeo/include/blasfeo_d_aux.h"
#include "blasfeo/include/blasfeo_d_blas.h"
#include "hpipm/include/hpipm_d_dense_qp.h"
#include "hpipm/include/hpipm_d_dense_qp_sol.h"
#include "hpipm/include/hpipm_d_dense_qp_ipm.h"
"""

_STEP = r"""
/* usv_nmpc: the SQP_RTI step condensed on the cost outputs (codegen/output_condensing.py) */
#define UC_N @N@
#define UC_NX @NX@
#define UC_NU @NU@
#define UC_NY @NY@
#define UC_NYE @NYE@
#define UC_NV (UC_N * UC_NU)
#define UC_NYM (UC_NY > UC_NYE ? UC_NY : UC_NYE)
#define UC_G @G@  /* stages whose outputs go into one rank-(UC_G ny) update of the condensed Hessian */
#define UC_MAX 16  /* solver instances of this library in one process */
#define UC_NVEC (UC_NU + UC_NX > UC_G * UC_NYM ? UC_NU + UC_NX : UC_G * UC_NYM)

void ocp_nlp_reg_noreg_regularize_hessian(void *config, ocp_nlp_reg_dims *dims, void *opts, void *memory);

/* a cheap clock to split the interleaved linearization from the condensing (the time-stamp counter:
   no system call; elsewhere the model calls count as condensing) */
#if defined(__x86_64__) || defined(__i386__)
#define UC_CLOCK_T unsigned long long
#define UC_CLOCK() __builtin_ia32_rdtsc()
#else
#define UC_CLOCK_T unsigned long long
#define UC_CLOCK() 0ULL
#endif

typedef struct
{
    void *config;  /* the solver instance (its nlp_config) this workspace belongs to */
    void *raw;
    struct blasfeo_dmat G[2];  /* ((UC_NV + 1) x UC_NX) sensitivities of the states to the inputs and, in the row
                                  after them, the free response of the states (inputs at the iterate); ping-pong */
    struct blasfeo_dmat E, F, Ws;  /* output sensitivities of UC_G stages side by side (UC_NV + UC_NU rows,
                                      UC_G UC_NYM columns), weighted; the weight */
    struct blasfeo_dvec dg, uxs, f, phi, w;  /* a diagonal; [u; x]; output residual; weighted (UC_G stages); gradient */
    struct d_dense_qp_dim dim;
    struct d_dense_qp qp;
    struct d_dense_qp_sol sol;
    struct d_dense_qp_ipm_ws ipm;
    struct d_dense_qp_ipm_arg *arg;  /* acados's own dense HPIPM arguments */
    int nbd;  /* input bounds in the dense QP */
    int *bk, *bi;  /* dense bound -> (stage, index among the stage's bounds) */
    int nb[UC_N + 1];
} usv_cond_ws;

static usv_cond_ws *usv_cond_table[UC_MAX];

static usv_cond_ws *usv_cond_find(void *config)
{
    for (int i = 0; i < UC_MAX; i++)
        if (usv_cond_table[i] && usv_cond_table[i]->config == config) return usv_cond_table[i];
    return 0;
}

/* Gn[0:m, :] = G[0:m, :] A^T, the structure of A written out (codegen/output_condensing.py) */
static void usv_cond_propagate(int m, struct blasfeo_dmat *G, struct blasfeo_dmat *Gn, struct blasfeo_dmat *BAbt,
                               struct blasfeo_dvec *dg)
{
    if (m <= 0) return;
@PROPAGATE@
}

/* the same for the states the terminal cost reads only (the last stage) */
static void usv_cond_propagate_last(int m, struct blasfeo_dmat *G, struct blasfeo_dmat *Gn, struct blasfeo_dmat *BAbt,
                                    struct blasfeo_dvec *dg)
{
    if (m <= 0) return;
@PROPAGATE_LAST@
}

/* z[zi:] += A v[vi:] (A^T = the x rows of BAbt), the structure of A written out */
static void usv_cond_Av(struct blasfeo_dmat *BAbt, struct blasfeo_dvec *v, int vi, struct blasfeo_dvec *z, int zi)
{
@AV@
}

/* w[wi:] += A^T p */
static void usv_cond_Atv(struct blasfeo_dmat *BAbt, struct blasfeo_dvec *p, struct blasfeo_dvec *w, int wi)
{
@ATV@
}

/* E[0:m, c0:] = G[0:m, read states] Cyt[read states, :]: the stage outputs' sensitivities */
static void usv_cond_outputs(int m, struct blasfeo_dmat *G, struct blasfeo_dmat *Cyt, struct blasfeo_dmat *E, int c0)
{
    if (m <= 0) return;
@OUTPUTS@
}

static void usv_cond_outputs_e(int m, struct blasfeo_dmat *G, struct blasfeo_dmat *Cyt, struct blasfeo_dmat *E, int c0)
{
    if (m <= 0) return;
@OUTPUTS_E@
}

/* f = Cyt^T v - yref over the rows the outputs read (the inputs', the states' at nu + i) */
static void usv_cond_residual(int k, struct blasfeo_dmat *Cyt, struct blasfeo_dvec *v, struct blasfeo_dvec *yref,
                              struct blasfeo_dvec *f)
{
    int r, j;
    if (k < UC_N)
        for (j = 0; j < UC_NY; j++)
        {
            double a = -BLASFEO_DVECEL(yref, j);
            for (r = 0; r < UC_NU; r++) a += BLASFEO_DMATEL(Cyt, r, j) * BLASFEO_DVECEL(v, r);
@RES_STAGE@
            BLASFEO_DVECEL(f, j) = a;
        }
    else
        for (j = 0; j < UC_NYE; j++)
        {
            double a = -BLASFEO_DVECEL(yref, j);
@RES_TERM@
            BLASFEO_DVECEL(f, j) = a;
        }
}

/* w = Cyt phi (zero on the rows the outputs do not read) */
static void usv_cond_gradient(int k, struct blasfeo_dmat *Cyt, struct blasfeo_dvec *phi, struct blasfeo_dvec *w)
{
    int r, j;
    blasfeo_dvecse(UC_NU + UC_NX, 0.0, w, 0);
    if (k < UC_N)
        for (j = 0; j < UC_NY; j++)
        {
            double p = BLASFEO_DVECEL(phi, j);
            for (r = 0; r < UC_NU; r++) BLASFEO_DVECEL(w, r) += BLASFEO_DMATEL(Cyt, r, j) * p;
@GRAD_STAGE@
        }
    else
        for (j = 0; j < UC_NYE; j++)
        {
            double p = BLASFEO_DVECEL(phi, j);
@GRAD_TERM@
        }
}

static size_t usv_cond_align(size_t n) { return (n + 63) / 64 * 64; }

/* 0: the OCP has the form this step is written for and its workspace is made; else 1 (acados's
   condensing is used): LINEAR_LS costs, discrete dynamics, bounds on the inputs and, at stage 0,
   the whole state (x0) only, no slacks, no algebraic states, no regularization or LM term */
static int usv_cond_create(ocp_nlp_config *config, ocp_nlp_dims *dims, ocp_nlp_in *in, void *opts_)
{
    ocp_nlp_opts *nlp_opts = *(ocp_nlp_opts **) opts_;
    int N = dims->N, k, i;
    if (N != UC_N || nlp_opts->levenberg_marquardt != 0.0 || nlp_opts->globalization != FIXED_STEP
        || config->regularize->regularize_hessian != &ocp_nlp_reg_noreg_regularize_hessian)
        return 1;
    int free_slot = -1;
    for (i = 0; i < UC_MAX; i++) if (!usv_cond_table[i]) { free_slot = i; break; }
    if (free_slot < 0) return 1;
    for (k = 0; k <= N; k++)
    {
        if (dims->nx[k] != UC_NX || dims->nu[k] != (k < N ? UC_NU : 0) || dims->nz[k] != 0 || dims->ns[k] != 0)
            return 1;
        if (config->cost[k]->update_qp_matrices != &ocp_nlp_cost_ls_update_qp_matrices
            || config->constraints[k]->update_qp_matrices != &ocp_nlp_constraints_bgh_update_qp_matrices)
            return 1;
        if (k < N && config->dynamics[k]->update_qp_matrices != &ocp_nlp_dynamics_disc_update_qp_matrices)
            return 1;
        ocp_nlp_cost_ls_dims *cd = dims->cost[k];
        if (cd->ny != (k < N ? UC_NY : UC_NYE) || cd->nz != 0 || cd->ns != 0) return 1;
        ocp_nlp_constraints_bgh_dims *bd = dims->constraints[k];
        if (bd->ng || bd->nh || bd->ns || bd->nbx != (k == 0 ? UC_NX : 0) || bd->nb != bd->nbu + bd->nbx) return 1;
        if (k == N && bd->nb) return 1;
        /* the cost reads only the states it was generated for */
        ocp_nlp_cost_ls_model *cm = in->cost[k];
        int nu = dims->nu[k], ny = cd->ny;
        for (i = 0; i < UC_NX; i++)
        {
            int read = 0;
@READ_CHECK@
            if (!read)
                for (int j = 0; j < ny; j++)
                    if (BLASFEO_DMATEL(&cm->Cyt, nu + i, j) != 0.0) return 1;
        }
    }
    int nbd = 0;
    for (k = 0; k < N; k++) nbd += ((ocp_nlp_constraints_bgh_dims *) dims->constraints[k])->nbu;

    ocp_qp_xcond_solver_opts *xo = nlp_opts->qp_solver_opts;
    struct d_dense_qp_ipm_arg *arg = ((dense_qp_hpipm_opts *) xo->qp_solver_opts)->hpipm_opts;
    struct d_dense_qp_dim dim;
    char dim_mem[256];
    if (d_dense_qp_dim_memsize() > sizeof(dim_mem)) return 1;
    d_dense_qp_dim_create(&dim, dim_mem);
    d_dense_qp_dim_set_all(UC_NV, 0, nbd, 0, 0, 0, &dim);

    size_t sz = 64 + 2 * usv_cond_align(blasfeo_memsize_dmat(UC_NV + 1, UC_NX))
        + 2 * usv_cond_align(blasfeo_memsize_dmat(UC_NV + UC_NU, UC_G * UC_NYM))
        + usv_cond_align(blasfeo_memsize_dmat(UC_NYM, UC_NYM))
        + 5 * usv_cond_align(blasfeo_memsize_dvec(UC_NVEC))
        + usv_cond_align(d_dense_qp_dim_memsize()) + usv_cond_align(d_dense_qp_memsize(&dim))
        + usv_cond_align(d_dense_qp_sol_memsize(&dim)) + usv_cond_align(d_dense_qp_ipm_ws_memsize(&dim, arg))
        + usv_cond_align(2 * (size_t) (nbd + 1) * sizeof(int));
    usv_cond_ws *uc = calloc(1, sizeof(usv_cond_ws));
    void *raw = calloc(1, sz);
    if (!uc || !raw) { free(uc); free(raw); return 1; }
    char *c = (char *) (((size_t) raw + 63) / 64 * 64);
    int nye = UC_NYM;
    for (i = 0; i < 2; i++)
    {
        blasfeo_create_dmat(UC_NV + 1, UC_NX, &uc->G[i], c);
        c += usv_cond_align(blasfeo_memsize_dmat(UC_NV + 1, UC_NX));
    }
    blasfeo_create_dmat(UC_NV + UC_NU, UC_G * nye, &uc->E, c);
    c += usv_cond_align(blasfeo_memsize_dmat(UC_NV + UC_NU, UC_G * nye));
    blasfeo_create_dmat(UC_NV + UC_NU, UC_G * nye, &uc->F, c);
    c += usv_cond_align(blasfeo_memsize_dmat(UC_NV + UC_NU, UC_G * nye));
    blasfeo_create_dmat(nye, nye, &uc->Ws, c); c += usv_cond_align(blasfeo_memsize_dmat(nye, nye));
    struct blasfeo_dvec *vecs[5] = {&uc->dg, &uc->uxs, &uc->f, &uc->phi, &uc->w};
    for (i = 0; i < 5; i++)
    {
        blasfeo_create_dvec(UC_NVEC, vecs[i], c);
        blasfeo_dvecse(UC_NVEC, 0.0, vecs[i], 0);
        c += usv_cond_align(blasfeo_memsize_dvec(UC_NVEC));
    }
    d_dense_qp_dim_create(&uc->dim, c); c += usv_cond_align(d_dense_qp_dim_memsize());
    d_dense_qp_dim_set_all(UC_NV, 0, nbd, 0, 0, 0, &uc->dim);
    d_dense_qp_create(&uc->dim, &uc->qp, c); c += usv_cond_align(d_dense_qp_memsize(&uc->dim));
    d_dense_qp_sol_create(&uc->dim, &uc->sol, c); c += usv_cond_align(d_dense_qp_sol_memsize(&uc->dim));
    d_dense_qp_ipm_ws_create(&uc->dim, arg, &uc->ipm, c); c += usv_cond_align(d_dense_qp_ipm_ws_memsize(&uc->dim, arg));
    uc->bk = (int *) c;
    uc->bi = uc->bk + nbd + 1;
    uc->arg = arg;
    uc->nbd = nbd;
    int jj = 0;
    for (k = 0; k <= N; k++)
    {
        ocp_nlp_constraints_bgh_dims *bd = dims->constraints[k];
        ocp_nlp_constraints_bgh_model *bm = in->constraints[k];
        uc->nb[k] = bd->nb;
        for (i = 0; i < bd->nb; i++)
            if (k < N && bm->idxb[i] < UC_NU)
            {
                uc->bk[jj] = k;
                uc->bi[jj] = i;
                uc->qp.idxb[jj] = k * UC_NU + bm->idxb[i];
                jj++;
            }
    }
    blasfeo_dvecse(2 * nbd, 0.0, uc->qp.m, 0);
    uc->config = config;
    uc->raw = raw;
    usv_cond_table[free_slot] = uc;
    return 0;
}

static void usv_cond_free(void *config)
{
    for (int i = 0; i < UC_MAX; i++)
        if (usv_cond_table[i] && usv_cond_table[i]->config == config)
        {
            free(usv_cond_table[i]->raw);
            free(usv_cond_table[i]);
            usv_cond_table[i] = 0;
        }
}

/* Ws = scaling * W, symmetric from W's lower triangle (what acados's LINEAR_LS cost reads) */
static void usv_cond_weight(int ny, ocp_nlp_cost_ls_model *cm, struct blasfeo_dmat *Ws)
{
    for (int i = 0; i < ny; i++)
        for (int j = 0; j <= i; j++)
        {
            double v = cm->scaling * BLASFEO_DMATEL(&cm->W, i, j);
            BLASFEO_DMATEL(Ws, i, j) = v;
            BLASFEO_DMATEL(Ws, j, i) = v;
        }
}

static int usv_cond_step(void *config_, void *dims_, void *nlp_in_, void *nlp_out_, void *opts_, void *mem_, void *work_)
{
    ocp_nlp_config *config = config_;
    ocp_nlp_dims *dims = dims_;
    ocp_nlp_in *nlp_in = nlp_in_;
    ocp_nlp_out *nlp_out = nlp_out_;
    ocp_nlp_sqp_rti_opts *opts = opts_;
    ocp_nlp_opts *nlp_opts = opts->nlp_opts;
    ocp_nlp_sqp_rti_memory *mem = mem_;
    ocp_nlp_memory *nlp_mem = mem->nlp_mem;
    ocp_nlp_sqp_rti_workspace *work = work_;
    usv_cond_ws *uc = usv_cond_find(config_);
    if (!uc || opts->rti_phase != 0 || opts->ext_qp_res || nlp_opts->print_level > 0)
        return usv_rti_step(config_, dims_, nlp_in_, nlp_out_, opts_, mem_, work_);
    int k, i, jj;
    const int N = UC_N;
    /* x0: the stage-0 state bounds, an equality (else acados's condensing handles the OCP) */
    ocp_nlp_constraints_bgh_model *b0 = nlp_in->constraints[0];
    int nb0 = uc->nb[0];
    for (i = 0; i < nb0; i++)
        if (b0->idxb[i] >= UC_NU && BLASFEO_DVECEL(&b0->d, i) != BLASFEO_DVECEL(&b0->d, nb0 + i))
            return usv_rti_step(config_, dims_, nlp_in_, nlp_out_, opts_, mem_, work_);

    union { acados_timer t; double room[8]; } tm0, tm1;
    acados_timer *timer0 = &tm0.t, *timer1 = &tm1.t;
    mem->time_tot = 0.0;
    acados_tic(timer0);
    /* no workspace cast: what this step calls of acados's (the fixed-step line search, the variable
       update) does not read it (FIXED_STEP is checked at creation) */
    ocp_nlp_workspace *nlp_work = work->nlp_work;
    usv_rti_iter = 0;
    nlp_mem->sqp_iter = &usv_rti_iter;
    ocp_qp_in *qp_in = nlp_mem->qp_in;
    ocp_qp_out *qp_out = nlp_mem->qp_out;
    struct blasfeo_dvec *ux = nlp_out->ux;

    /* linearization and condensing, stage by stage (the stage's A, B are condensed while in cache):
       each stage's model function through acados's interface, into acados's QP memory; the time
       of the model calls is told apart by the cycle counter where there is one */
    acados_tic(timer1);
    ext_fun_arg_t tin[2] = {BLASFEO_DVEC_ARGS, BLASFEO_DVEC_ARGS}, tout[2] = {BLASFEO_DVEC_ARGS, BLASFEO_DMAT_ARGS};
    UC_CLOCK_T t_dyn = 0, t_start = UC_CLOCK();
    struct d_dense_qp *qp = &uc->qp;
    blasfeo_dgese(UC_NV + 1, UC_NV, 0.0, qp->Hv, 0, 0);
    blasfeo_dvecse(UC_NV, 0.0, qp->gz, 0);
    int cur = 0, g = 0, c0 = 0;  /* stages in the current group, their output columns */
    blasfeo_dgese(1, UC_NX, 0.0, &uc->G[0], 0, 0);
    for (i = 0; i < nb0; i++)  /* the free response at stage 0: x0 - x_0 of the iterate */
        if (b0->idxb[i] >= UC_NU)
            BLASFEO_DMATEL(&uc->G[0], 0, b0->idxb[i] - UC_NU) = BLASFEO_DVECEL(&b0->d, i) - BLASFEO_DVECEL(ux, b0->idxb[i]);
    for (k = 0; k <= N; k++)
    {
        ocp_nlp_cost_ls_model *cm = nlp_in->cost[k];
        int nu = k < N ? UC_NU : 0, ny = k < N ? UC_NY : UC_NYE, m = k * UC_NU, mE = m + nu;
        struct blasfeo_dmat *G = &uc->G[cur];
        /* the outputs' sensitivities (rows: inputs so far; below: zero up to the group's last stage) */
        if (k < N)
        {
            usv_cond_outputs(m, G, &cm->Cyt, &uc->E, c0);
            blasfeo_dgecp(UC_NU, UC_NY, &cm->Cyt, 0, 0, &uc->E, m, c0);  /* d y_k / d u_k */
        }
        else
            usv_cond_outputs_e(m, G, &cm->Cyt, &uc->E, c0);
        int mcap = mE + (UC_G - 1 - g) * UC_NU;
        if (mcap > UC_NV) mcap = UC_NV;
        /* the outputs' residual along the free response (row m of G): Cyt^T ([u; x] + [0; s]) - yref */
        blasfeo_drowex(UC_NX, 1.0, G, m, 0, &uc->uxs, nu);
        blasfeo_daxpy(UC_NX, 1.0, ux + k, nu, &uc->uxs, nu, &uc->uxs, nu);
        blasfeo_dveccp(nu, ux + k, 0, &uc->uxs, 0);
        usv_cond_residual(k, &cm->Cyt, &uc->uxs, &cm->y_ref, &uc->f);
        usv_cond_weight(ny, cm, &uc->Ws);
        blasfeo_dgemm_nn(mE, ny, ny, 1.0, &uc->E, 0, c0, &uc->Ws, 0, 0, 0.0, &uc->F, 0, c0, &uc->F, 0, c0);
        if (mcap > mE)
        {
            blasfeo_dgese(mcap - mE, ny, 0.0, &uc->E, mE, c0);
            blasfeo_dgese(mcap - mE, ny, 0.0, &uc->F, mE, c0);
        }
        blasfeo_dgemv_n(ny, ny, 1.0, &uc->Ws, 0, 0, &uc->f, 0, 0.0, &uc->phi, c0, &uc->phi, c0);
        c0 += ny;
        if (++g == UC_G || k == N)  /* Hv += E F^T, gz += E phi over the group's stages */
        {
            blasfeo_dsyrk_ln(mE, c0, 1.0, &uc->E, 0, 0, &uc->F, 0, 0, 1.0, qp->Hv, 0, 0, qp->Hv, 0, 0);
            blasfeo_dgemv_n(mE, c0, 1.0, &uc->E, 0, 0, &uc->phi, 0, 1.0, qp->gz, 0, qp->gz, 0);
            g = c0 = 0;
        }
        if (k == N) break;
        /* the model at stage k: x_k+1 = f(x_k, u_k) and [B^T; A^T]; b = f(x_k, u_k) - x_k+1 */
        UC_CLOCK_T t0 = UC_CLOCK();
        {
            struct blasfeo_dvec_args x_in = {ux + k, UC_NU}, u_in = {ux + k, 0}, f_out = {qp_in->b + k, 0};
            struct blasfeo_dmat_args j_out = {qp_in->BAbt + k, 0, 0};
            void *fin[2] = {&x_in, &u_in}, *fout[2] = {&f_out, &j_out};
            ocp_nlp_dynamics_disc_model *dm = nlp_in->dynamics[k];
            dm->disc_dyn_fun_jac->evaluate(dm->disc_dyn_fun_jac, tin, fin, tout, fout);
            blasfeo_daxpy(UC_NX, -1.0, ux + k + 1, k + 1 < N ? UC_NU : 0, qp_in->b + k, 0, qp_in->b + k, 0);
        }
        t_dyn += UC_CLOCK() - t0;
        /* to stage k + 1: [G; s] <- [G; s] A^T, the free response (+ b) moves down past the new rows B^T */
        int nxt = 1 - cur;
        struct blasfeo_dmat *Gn = &uc->G[nxt];
        if (k < N - 1)
            usv_cond_propagate(m + 1, G, Gn, qp_in->BAbt + k, &uc->dg);
        else
            usv_cond_propagate_last(m + 1, G, Gn, qp_in->BAbt + k, &uc->dg);
        blasfeo_dgecp(1, UC_NX, Gn, m, 0, Gn, m + UC_NU, 0);
        blasfeo_drowad(UC_NX, 1.0, qp_in->b + k, 0, Gn, m + UC_NU, 0);
        blasfeo_dgecp(UC_NU, UC_NX, qp_in->BAbt + k, 0, 0, Gn, m, 0);
        cur = nxt;
    }
    /* the input bounds, relative to the iterate (HPIPM stores -ub) */
    for (jj = 0; jj < uc->nbd; jj++)
    {
        k = uc->bk[jj];
        i = uc->bi[jj];
        ocp_nlp_constraints_bgh_model *bm = nlp_in->constraints[k];
        double u = BLASFEO_DVECEL(ux + k, bm->idxb[i]);
        BLASFEO_DVECEL(qp->d, jj) = BLASFEO_DVECEL(&bm->d, i) - u;
        BLASFEO_DVECEL(qp->d, uc->nbd + jj) = -(BLASFEO_DVECEL(&bm->d, uc->nb[k] + i) - u);
    }
    double t_both = acados_toc(timer1);
    UC_CLOCK_T t_all = UC_CLOCK() - t_start;
    mem->time_lin = t_all > 0 ? t_both * (double) t_dyn / (double) t_all : 0.0;
    mem->time_reg = 0.0;
    double t_cond = t_both - mem->time_lin;

    /* the dense QP: HPIPM's IPM with acados's arguments (acados's dense_qp_hpipm does the same) */
    ocp_qp_xcond_solver_config *qp_solver = config->qp_solver;
    if (!opts->warm_start_first_qp && uc->arg->warm_start != 0)  /* what acados sets each call, if not set */
    {
        int tmp_int = 0;
        qp_solver->opts_set(qp_solver, nlp_opts->qp_solver_opts, "warm_start", &tmp_int);
    }
    acados_tic(timer1);
    blasfeo_dvecse(UC_NV, 0.0, uc->sol.v, 0);
    d_dense_qp_ipm_solve(qp, &uc->sol, uc->arg, &uc->ipm);
    int hpipm_status = 0, qp_iter = 0;
    d_dense_qp_ipm_get_status(&uc->ipm, &hpipm_status);
    d_dense_qp_ipm_get_iter(&uc->ipm, &qp_iter);
    mem->time_qp_solver_call = acados_toc(timer1);
    int qp_status = hpipm_status == 0 ? ACADOS_SUCCESS : hpipm_status == 1 ? ACADOS_MAXITER
                    : hpipm_status == 2 ? ACADOS_MINSTEP : hpipm_status;

    /* expansion: [du; dx] by the linearized dynamics, pi by the adjoint recursion, lam and t */
    acados_tic(timer1);
    for (k = 0; k < N; k++)
        blasfeo_dveccp(UC_NU, uc->sol.v, k * UC_NU, qp_out->ux + k, 0);
    for (i = 0; i < nb0; i++)  /* dx_0 = x0 - x_0 */
        if (b0->idxb[i] >= UC_NU)
            BLASFEO_DVECEL(qp_out->ux, b0->idxb[i]) = BLASFEO_DVECEL(&b0->d, i) - BLASFEO_DVECEL(ux, b0->idxb[i]);
    for (k = 0; k < N; k++)  /* dx_k+1 = b + B du_k + A dx_k */
    {
        struct blasfeo_dvec *z = qp_out->ux + k + 1;
        int zi = k + 1 < N ? UC_NU : 0;
        blasfeo_dgemv_t(UC_NU, UC_NX, 1.0, qp_in->BAbt + k, 0, 0, qp_out->ux + k, 0, 1.0, qp_in->b + k, 0, z, zi);
        usv_cond_Av(qp_in->BAbt + k, qp_out->ux + k, UC_NU, z, zi);
    }
    /* pi by the adjoint recursion */
    for (k = N; k >= 0; k--)
    {
        ocp_nlp_cost_ls_model *cm = nlp_in->cost[k];
        int nu = k < N ? UC_NU : 0, ny = k < N ? UC_NY : UC_NYE;
        /* w = d cost_k / d [u; x] at the QP solution, + [B^T; A^T] pi_k */
        blasfeo_daxpy(nu + UC_NX, 1.0, qp_out->ux + k, 0, ux + k, 0, &uc->uxs, 0);
        usv_cond_residual(k, &cm->Cyt, &uc->uxs, &cm->y_ref, &uc->f);
        usv_cond_weight(ny, cm, &uc->Ws);
        blasfeo_dgemv_n(ny, ny, 1.0, &uc->Ws, 0, 0, &uc->f, 0, 0.0, &uc->phi, 0, &uc->phi, 0);
        usv_cond_gradient(k, &cm->Cyt, &uc->phi, &uc->w);
        if (k < N)
        {
            blasfeo_dgemv_n(UC_NU, UC_NX, 1.0, qp_in->BAbt + k, 0, 0, qp_out->pi + k, 0, 1.0, &uc->w, 0, &uc->w, 0);
            usv_cond_Atv(qp_in->BAbt + k, qp_out->pi + k, &uc->w, UC_NU);
        }
        if (k > 0)
            blasfeo_dveccp(UC_NX, &uc->w, nu, qp_out->pi + k - 1, 0);
    }
    for (i = 0; i < nb0; i++)  /* x0: lam_lb - lam_ub = d cost / d x_0 + A_0^T pi_0 */
        if (b0->idxb[i] >= UC_NU)
        {
            double v = BLASFEO_DVECEL(&uc->w, b0->idxb[i]);
            BLASFEO_DVECEL(qp_out->lam, i) = v > 0.0 ? v : 0.0;
            BLASFEO_DVECEL(qp_out->lam, nb0 + i) = v < 0.0 ? -v : 0.0;
            BLASFEO_DVECEL(qp_out->t, i) = 0.0;
            BLASFEO_DVECEL(qp_out->t, nb0 + i) = 0.0;
        }
    for (jj = 0; jj < uc->nbd; jj++)
    {
        k = uc->bk[jj];
        i = uc->bi[jj];
        BLASFEO_DVECEL(qp_out->lam + k, i) = BLASFEO_DVECEL(uc->sol.lam, jj);
        BLASFEO_DVECEL(qp_out->lam + k, uc->nb[k] + i) = BLASFEO_DVECEL(uc->sol.lam, uc->nbd + jj);
        BLASFEO_DVECEL(qp_out->t + k, i) = BLASFEO_DVECEL(uc->sol.t, jj);
        BLASFEO_DVECEL(qp_out->t + k, uc->nb[k] + i) = BLASFEO_DVECEL(uc->sol.t, uc->nbd + jj);
    }
    qp_info *info = (qp_info *) qp_out->misc;
    info->num_iter = qp_iter;
    info->t_computed = 1;
    mem->time_qp_xcond = t_cond + acados_toc(timer1);
    mem->time_qp_sol = mem->time_qp_xcond + mem->time_qp_solver_call;
    mem->time_glob = 0.0;
""" + STEP_TAIL

INSTALL = """    if (capsule->nlp_config->evaluate == &usv_rti_step
        && usv_cond_create(capsule->nlp_config, capsule->nlp_dims, capsule->nlp_in, capsule->nlp_opts) == 0)
        capsule->nlp_config->evaluate = &usv_cond_step;  /* codegen/output_condensing.py */
"""

TERMINATE = "    usv_cond_free(capsule->nlp_config);\n"

KIND = "config->evaluate == &usv_cond_step ? 2 : "


def step_source(plan: OutputCondensing) -> str:
    """The C of the condensed step for this plan (after codegen/rti_step.py's STEP in the file)."""
    read = [f"            if (k < N ? ({' || '.join(f'(i >= {s} && i < {s + n})' for s, n in plan.out_states) or '0'})"
            f" : ({' || '.join(f'(i >= {s} && i < {s + n})' for s, n in plan.out_states_e) or '0'})) read = 1;"]
    subs = {"@G@": str(min(HESSIAN_GROUP, plan.N + 1)), "@N@": str(plan.N), "@NX@": str(plan.nx), "@NU@": str(plan.nu), "@NY@": str(plan.ny),
            "@NYE@": str(plan.ny_e),
            "@PROPAGATE@": _ops_c(plan.ops, plan.nu, plan.nx),
            "@PROPAGATE_LAST@": _ops_c(plan.last_ops, plan.nu, plan.nx, plan.out_states_e),
            "@AV@": _av_c(plan.ops, plan.nu), "@ATV@": _atv_c(plan.ops, plan.nu),
            "@OUTPUTS@": _outputs_c(plan.out_states, plan.nu, plan.ny),
            "@OUTPUTS_E@": _outputs_c(plan.out_states_e, 0, plan.ny_e),
            "@READ_CHECK@": "\n".join(read),
            "@RES_STAGE@": _rows_c(plan.out_states, plan.nu, "a += BLASFEO_DMATEL(Cyt, {row}, j) * BLASFEO_DVECEL(v, {row});"),
            "@RES_TERM@": _rows_c(plan.out_states_e, 0, "a += BLASFEO_DMATEL(Cyt, {row}, j) * BLASFEO_DVECEL(v, {row});"),
            "@GRAD_STAGE@": _rows_c(plan.out_states, plan.nu, "BLASFEO_DVECEL(w, {row}) += BLASFEO_DMATEL(Cyt, {row}, j) * p;"),
            "@GRAD_TERM@": _rows_c(plan.out_states_e, 0, "BLASFEO_DVECEL(w, {row}) += BLASFEO_DMATEL(Cyt, {row}, j) * p;")}
    src = _STEP
    for k, v in subs.items():
        src = src.replace(k, v)
    return src

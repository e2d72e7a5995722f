"""acados's SQP_RTI step without its per-call re-creation of a temporary QP.

acados 0.2's `ocp_nlp_sqp_rti` casts its workspace twice per call (preparation and feedback), and
each cast re-creates a temporary QP in and out (`ocp_qp_in_assign` -> HPIPM's `d_ocp_qp_create`,
which zeroes the whole QP memory: ~21 x (69 x 67 + 69 x 69) doubles for the Seq2Seq at H = 20).
That temporary QP is only read by `eval_param_sens` (solution sensitivities), which casts it
itself. `step_source` is the same RTI step (rti_phase 0: preparation + feedback, the calls and
their order as in acados's ocp_nlp_sqp_rti.c, the same timers) with one workspace cast per call
and no temporary QP. It is compiled into the custom-update file (codegen/stage_io.py) and put in
place of the solver config's `evaluate` by the custom update's init function, which acados calls
once when it creates the solver. Other phases, external QP residuals or printing go to acados's
own function.
"""
from __future__ import annotations

CODEGEN = 2  # bump when the C below changes (part of the solver cache keys)

INCLUDES = """#include "acados/ocp_nlp/ocp_nlp_common.h"
#include "acados/ocp_nlp/ocp_nlp_sqp_rti.h"
#include "acados/ocp_nlp/ocp_nlp_reg_common.h"
#include "acados/ocp_qp/ocp_qp_common.h"
#include "acados/ocp_qp/ocp_qp_xcond_solver.h"
#include "acados/utils/timing.h"
#include "acados/utils/types.h"
#include "acados_c/ocp_qp_interface.h"
"""

# The end of an RTI step: QP status, line search (a full step in RTI), update, timing; the output-
# condensed step (codegen/output_condensing.py) ends the same way.
STEP_TAIL = """    mem->stat[mem->stat_n * 1 + 0] = qp_status;
    mem->stat[mem->stat_n * 1 + 1] = qp_iter;
    if ((qp_status != ACADOS_SUCCESS) & (qp_status != ACADOS_MAXITER))
    {
        mem->status = ACADOS_QP_FAILURE;
    }
    else
    {
        acados_tic(timer1);
        double alpha = ocp_nlp_line_search(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work, 0);
        mem->time_glob += acados_toc(timer1);
        ocp_nlp_update_variables_sqp(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work, alpha);
        mem->status = ACADOS_SUCCESS;
    }
    mem->time_tot = acados_toc(timer0);
    return mem->status;
}
"""

STEP = """
/* usv_nmpc: acados's SQP_RTI step, one workspace cast, no temporary QP (codegen/rti_step.py) */
static int (*usv_rti_acados)(void *, void *, void *, void *, void *, void *, void *) = 0;
static int usv_rti_iter = 0;

static int usv_rti_step(void *config_, void *dims_, void *nlp_in_, void *nlp_out_, void *opts_,
                        void *mem_, void *work_)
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
    ocp_qp_xcond_solver_config *qp_solver = config->qp_solver;
    if (opts->rti_phase != 0 || opts->ext_qp_res || nlp_opts->print_level > 0)
        return usv_rti_acados(config_, dims_, nlp_in_, nlp_out_, opts_, mem_, work_);

    /* libacados is built with MEASURE_TIMINGS (a 32-byte timer); without it the header's acados_timer
       is one double: hold the timers in room enough for either */
    union { acados_timer t; double room[8]; } tm0, tm1;
    acados_timer *timer0 = &tm0.t, *timer1 = &tm1.t;
    double tmp_time;
    mem->time_tot = 0.0;
    acados_tic(timer0);
    work->nlp_work = ocp_nlp_workspace_assign(config, dims, nlp_opts, nlp_mem,
                                              (char *) work + sizeof(ocp_nlp_sqp_rti_workspace));
    ocp_nlp_workspace *nlp_work = work->nlp_work;

    /* preparation */
    mem->time_lin = 0.0;
    mem->time_reg = 0.0;
    ocp_nlp_alias_memory_to_submodules(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work);
    ocp_nlp_initialize_submodules(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work);
    usv_rti_iter = 0;
    nlp_mem->sqp_iter = &usv_rti_iter;
    acados_tic(timer1);
    ocp_nlp_approximate_qp_matrices(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work);
    mem->time_lin += acados_toc(timer1);

    /* feedback */
    int qp_iter = 0, qp_status = 0;
    mem->time_qp_sol = 0.0;
    mem->time_qp_solver_call = 0.0;
    mem->time_qp_xcond = 0.0;
    mem->time_glob = 0.0;
    ocp_nlp_embed_initial_value(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work);
    ocp_nlp_approximate_qp_vectors_sqp(config, dims, nlp_in, nlp_out, nlp_opts, nlp_mem, nlp_work);
    acados_tic(timer1);
    config->regularize->regularize_hessian(config->regularize, dims->regularize, nlp_opts->regularize,
                                           nlp_mem->regularize_mem);
    mem->time_reg += acados_toc(timer1);
    if (!opts->warm_start_first_qp)
    {
        int tmp_int = 0;
        qp_solver->opts_set(qp_solver, nlp_opts->qp_solver_opts, "warm_start", &tmp_int);
    }
    acados_tic(timer1);
    qp_status = qp_solver->evaluate(qp_solver, dims->qp_solver, nlp_mem->qp_in, nlp_mem->qp_out,
                                    nlp_opts->qp_solver_opts, nlp_mem->qp_solver_mem, nlp_work->qp_work);
    mem->time_qp_sol += acados_toc(timer1);
    qp_solver->memory_get(qp_solver, nlp_mem->qp_solver_mem, "time_qp_solver_call", &tmp_time);
    mem->time_qp_solver_call += tmp_time;
    qp_solver->memory_get(qp_solver, nlp_mem->qp_solver_mem, "time_qp_xcond", &tmp_time);
    mem->time_qp_xcond += tmp_time;
    acados_tic(timer1);
    config->regularize->correct_dual_sol(config->regularize, dims->regularize, nlp_opts->regularize,
                                         nlp_mem->regularize_mem);
    mem->time_reg += acados_toc(timer1);
    qp_info *qp_info_;
    ocp_qp_out_get(nlp_mem->qp_out, "qp_info", &qp_info_);
    qp_iter = qp_info_->num_iter;
""" + STEP_TAIL

INSTALL = """    /* usv_nmpc: our RTI step in place of acados's (codegen/rti_step.py) */
    if (capsule->nlp_config->evaluate == &ocp_nlp_sqp_rti)
    {
        usv_rti_acados = capsule->nlp_config->evaluate;
        capsule->nlp_config->evaluate = &usv_rti_step;
    }
"""

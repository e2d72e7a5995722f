"""One C call per update for the per-stage data of the recursive OCPs (acados `custom_update`).

Each RTI update of an H-stage OCP sets x0, H + 1 output references and the warm start (H inputs,
H + 1 states), and reads the H planned inputs back: about 4H + 5 wrapper calls, ~1 us each through
the Cython interface (~9 us through ctypes), i.e. ~0.1 ms of a Seq2Seq update at H = 20. acados's
`custom_update` hook compiles a user C function into the solver library with the solver's handle;
ours takes one flat buffer and does all of it with acados's C setters:

    prepare  [0, flags, x0 (nx), ref (H+1, ny_x), u_guess (H, nu)?, x_traj (H+1, nx)?]
    solve    [3, the same]  prepare, the RTI step, then [0, status, plan (H, nu), ...] in place
    update   [5, flags, slot, x0 prefix, nu_hist (n_vel, 3), tau_hist (n_thr, 2), ref (H+1, ny_x)]  the
             whole update: x0 = [prefix; the model's compiled x0 map of the histories, reading the
             weight block `slot` of the library (codegen/weights.py)] (without a map: the prefix is
             x0, there are no histories and the slot is not read), `solve`, the plan clipped to the
             input box
    step     [4, out]             out = 2 / 1 if the solver runs our condensed / our RTI step, 0 acados's
    plan     [1, out (H, nu)]         the solution's inputs, written in place
    states   [2, out (H+1, nx)]       the solution's states, written in place

Stage i's output reference is [ref_i, 0 (ny - ny_x)] (zero input reference), the terminal one
ref_H. The shift of the warm start (x_i <- x_{i+1}, x_H kept; with U_SHIFT the inputs too,
u_i <- u_{i+1} clipped to the input box, u_{H-1} kept: the previous plan as the controller clips
it) runs on the solver's own iterate, so neither trajectory crosses into Python. A buffer of the
wrong length sets data[0] = -1.
"""
from __future__ import annotations

import os

import numpy as np

from . import output_condensing as _cond
from . import rti_step as _rti
from . import weights as _weights

SOURCE = "usv_nmpc_stage_io.c"
HEADER = "usv_nmpc_stage_io.h"
CODEGEN = 6  # bump when the C below changes (part of the solver cache keys)

SET_X0_GUESS = 1  # x_0 of the iterate = x0
SHIFT = 2  # x_i <- x_{i+1} (i = 1..H-1), x_H kept: the previous solution shifted by one
TRAJ = 4  # x_traj (H+1, nx) follows in the buffer
U_GUESS = 8  # u_guess (H, nu) follows in the buffer
U_SHIFT = 16  # u_i <- clip(u_{i+1}) (i < H-1), u_{H-1} <- clip(u_{H-1}): the previous plan shifted by one

_OP_PREPARE, _OP_PLAN, _OP_STATES, _OP_SOLVE, _OP_UPDATE = 0.0, 1.0, 2.0, 3.0, 5.0


def enable(ocp) -> None:
    """Point an AcadosOcp at our custom update (before generation; `write_sources` after it)."""
    so = ocp.solver_options
    so.custom_update_filename = SOURCE
    so.custom_update_header_filename = HEADER
    so.custom_update_copy = False  # we write them into the export directory ourselves


def write_sources(code_dir: str, name: str, dims: dict, rti_step: bool = False, condensing=None, x0_map=None) -> None:
    """Write the C files into the code export directory (after generation, before `make`);
    rti_step: also our SQP_RTI step (codegen/rti_step.py), installed by the init function;
    condensing: an OutputCondensing, our step condensed on the cost outputs in its place
    (codegen/output_condensing.py; it needs rti_step, its fallback); x0_map: (symbol, n_vel, n_thr)
    of the model's compiled x0 map in the solver library, for the update op."""
    header, source = c_sources(name, **dims, rti_step=rti_step, condensing=condensing, x0_map=x0_map)
    for fname, text in ((HEADER, header), (SOURCE, source)):
        with open(os.path.join(code_dir, fname), "w") as fh:
            fh.write(text)


def c_sources(name: str, N: int, nx: int, nu: int, ny: int, ny_x: int, rti_step: bool = False,
              condensing=None, x0_map: tuple[str, int, int] | None = None) -> tuple[str, str]:
    """(header, source) of the custom update for solver `name` with these dimensions (and, with
    rti_step, the RTI step of codegen/rti_step.py put in place by the init function; with
    condensing, the step of codegen/output_condensing.py in its place when the solver fits it)."""
    if not 0 < ny_x <= ny:
        raise ValueError(f"stage I/O: need 0 < ny_x <= ny, got ny_x={ny_x}, ny={ny}")
    if condensing is not None and not rti_step:
        raise ValueError("stage I/O: the condensed step falls back to our RTI step: give rti_step=True too")
    cap = f"{name}_solver_capsule"
    step_inc, step_c, step_init = (_rti.INCLUDES, _rti.STEP, _rti.INSTALL) if rti_step else ("", "", "")
    step_end, kind = "", "config->evaluate == &usv_rti_step" if rti_step else "0"
    if condensing is not None:
        step_inc += _cond.INCLUDES
        step_c += _cond.step_source(condensing)
        step_init += _cond.INSTALL
        step_end, kind = _cond.TERMINATE, _cond.KIND + kind
    if x0_map is not None:
        sym, n_vel, n_thr = x0_map
        x0_decl = (f"int {sym}(const double* nu_hist, const double* tau_hist, double* x0, const double* W);\n"
                   + _weights.declare())
        n_hist = 3 * int(n_vel) + 2 * int(n_thr)
        x0_call = f"{sym}(hist, hist + {3 * int(n_vel)}, x0buf + n_pre, {_weights.GET}((int) data[2]))"
    else:
        x0_decl, n_hist, x0_call = "", 0, "0"
    header = f"""#ifndef USV_NMPC_STAGE_IO_{name}
#define USV_NMPC_STAGE_IO_{name}
#include "acados_solver_{name}.h"
/* hidden: every solver library defines these names, and ours are loaded RTLD_GLOBAL side by side */
#define USV_NMPC_LOCAL __attribute__((visibility("hidden")))
USV_NMPC_LOCAL int custom_update_init_function({cap}* capsule);
USV_NMPC_LOCAL int custom_update_function({cap}* capsule, double* data, int data_len);
USV_NMPC_LOCAL int custom_update_terminate_function({cap}* capsule);
#endif
"""
    source = f"""/* usv_nmpc: per-stage data of one RTI update in one call (codegen/stage_io.py) */
#include <string.h>
#include "acados_c/ocp_nlp_interface.h"
#include "{HEADER}"
{step_inc}{step_c}
#define N_ {N}
#define NX_ {nx}
#define NU_ {nu}
#define NY_ {ny}
#define NYX_ {ny_x}
#define NHIST_ {n_hist}  /* histories of the update op (0: no compiled x0 map, x0 is given) */
{x0_decl}
int custom_update_init_function({cap}* capsule)
{{
    (void) capsule;
{step_init}    return 0;
}}
int custom_update_terminate_function({cap}* capsule)
{{
    (void) capsule;
{step_end}    return 0;
}}

int custom_update_function({cap}* capsule, double* data, int data_len)
{{
    ocp_nlp_config *config = capsule->nlp_config;
    ocp_nlp_dims *dims = capsule->nlp_dims;
    ocp_nlp_in *in = capsule->nlp_in;
    ocp_nlp_out *out = capsule->nlp_out;
    int op = (int) data[0], i;
    if (op == 1 || op == 2) {{
        int width = op == 1 ? NU_ : NX_, n = op == 1 ? N_ : N_ + 1;
        if (data_len != 1 + n * width) {{ data[0] = -1; return 1; }}
        for (i = 0; i < n; i++)
            ocp_nlp_out_get(config, dims, out, i, op == 1 ? "u" : "x", data + 1 + i * width);
        data[0] = 0;
        return 0;
    }}
    if (op == 4 && data_len == 2) {{  /* which RTI step the solver runs: 2 condensed on the outputs
                                        (codegen/output_condensing.py), 1 ours (codegen/rti_step.py), 0 acados's */
        data[1] = {kind};
        data[0] = 0;
        return 0;
    }}
    if ((op != 0 && op != 3 && op != 5) || data_len < 2) {{ data[0] = -1; return 1; }}
    int flags = (int) data[1];
    double x0buf[NX_], *x0, *ref, *next;
    if (op == 5) {{
        int n_pre = data_len - 3 - NHIST_ - (N_ + 1) * NYX_;
        if (n_pre < 0 || n_pre > NX_ || (NHIST_ == 0 && n_pre != NX_) || (flags & ({U_GUESS} | {TRAJ}))) {{
            data[0] = -1; return 1;
        }}
        double *hist = data + 3 + n_pre;
        memcpy(x0buf, data + 3, n_pre * sizeof(double));
        if (NHIST_ > 0 && {x0_call}) {{ data[0] = -1; return 1; }}
        x0 = x0buf;
        ref = hist + NHIST_;
        next = ref + (N_ + 1) * NYX_;
    }} else {{
        int expected = 2 + NX_ + (N_ + 1) * NYX_ + ((flags & {U_GUESS}) ? N_ * NU_ : 0)
                       + ((flags & {TRAJ}) ? (N_ + 1) * NX_ : 0);
        if (data_len != expected) {{ data[0] = -1; return 1; }}
        x0 = data + 2;
        ref = x0 + NX_;
        next = ref + (N_ + 1) * NYX_;
    }}
    double lo[NU_], hi[NU_];  /* the input box (stage 0's, as every stage's) for U_SHIFT and the update's plan */
    if ((flags & {U_SHIFT}) || op == 5) {{
        ocp_nlp_constraints_model_get(config, dims, in, 0, "lbu", lo);
        ocp_nlp_constraints_model_get(config, dims, in, 0, "ubu", hi);
    }}
    ocp_nlp_constraints_model_set(config, dims, in, 0, "lbx", x0);
    ocp_nlp_constraints_model_set(config, dims, in, 0, "ubx", x0);
    double yref[NY_];
    memset(yref, 0, sizeof(yref));
    for (i = 0; i < N_; i++) {{
        memcpy(yref, ref + i * NYX_, NYX_ * sizeof(double));
        ocp_nlp_cost_model_set(config, dims, in, i, "yref", yref);
    }}
    ocp_nlp_cost_model_set(config, dims, in, N_, "yref", ref + N_ * NYX_);
    if (flags & {U_SHIFT}) {{
        double ub[NU_];
        for (i = 0; i < N_; i++) {{
            ocp_nlp_out_get(config, dims, out, i + 1 < N_ ? i + 1 : i, "u", ub);
            for (int j = 0; j < NU_; j++) ub[j] = ub[j] < lo[j] ? lo[j] : (ub[j] > hi[j] ? hi[j] : ub[j]);
            ocp_nlp_out_set(config, dims, out, i, "u", ub);
        }}
    }}
    if (flags & {U_GUESS}) {{
        for (i = 0; i < N_; i++)
            ocp_nlp_out_set(config, dims, out, i, "u", next + i * NU_);
        next += N_ * NU_;
    }}
    if (flags & {SHIFT}) {{
        double xb[NX_];
        for (i = 1; i < N_; i++) {{
            ocp_nlp_out_get(config, dims, out, i + 1, "x", xb);
            ocp_nlp_out_set(config, dims, out, i, "x", xb);
        }}
    }}
    if (flags & {TRAJ}) {{
        for (i = 0; i <= N_; i++)
            ocp_nlp_out_set(config, dims, out, i, "x", next + i * NX_);
    }}
    if (flags & {SET_X0_GUESS})
        ocp_nlp_out_set(config, dims, out, 0, "x", x0);
    if (op == 3 || op == 5) {{  /* and the RTI step, the plan written over the (consumed) inputs */
        data[1] = (double) {name}_acados_solve(capsule);
        for (i = 0; i < N_; i++)
            ocp_nlp_out_get(config, dims, out, i, "u", data + 2 + i * NU_);
        if (op == 5)  /* clipped to the box (a NaN stays NaN) */
            for (i = 0; i < N_ * NU_; i++) {{
                double v = data[2 + i];
                data[2 + i] = v < lo[i % NU_] ? lo[i % NU_] : (v > hi[i % NU_] ? hi[i % NU_] : v);
            }}
    }}
    data[0] = 0;
    return 0;
}}
"""
    return header, source


class StageIO:
    """Python side of the custom update for one compiled recursive OCP."""

    def __init__(self, solver, horizon: int, nx: int, nu: int, ny_x: int, slot: int = 0):
        self.solver, self.H, self.nx, self.nu, self.ny_x = solver, horizon, nx, nu, ny_x
        self.slot = int(slot)  # this solver's weight block in its library (the update's x0 map reads it)
        self._plan = np.empty(1 + horizon * nu)
        self._states = np.empty(1 + (horizon + 1) * nx)
        self._ubuf: dict[tuple, tuple] = {}  # the update's buffer and views, per shapes of its parts

    def _call(self, buf: np.ndarray, what: str) -> None:
        self.solver.custom_update(buf)  # C writes into buf: it must stay float64 and contiguous
        if buf[0] != 0:
            raise RuntimeError(f"stage I/O ({what}): the solver's custom update rejected a buffer of {buf.size} "
                               f"values (H={self.H}, nx={self.nx}, nu={self.nu}, ny_x={self.ny_x})")

    def _buffer(self, op: float, x0, ref, u_guess, shift: bool, x_traj, x0_guess: bool) -> np.ndarray:
        nx, H, ny_x, nu = self.nx, self.H, self.ny_x, self.nu
        x0, ref = np.ravel(x0), np.ravel(ref)
        flags = (SET_X0_GUESS if x0_guess else 0) | (SHIFT if shift else 0)
        n = 2 + x0.size + ref.size
        nu_g = 0 if u_guess is None else H * nu
        nx_t = 0 if x_traj is None else (H + 1) * nx
        buf = np.empty(n + nu_g + nx_t)
        buf[0] = op
        buf[2:2 + x0.size] = x0
        buf[2 + x0.size:n] = ref
        if u_guess is not None:
            flags |= U_GUESS
            buf[n:n + nu_g] = np.ravel(u_guess)
        if x_traj is not None:
            flags |= TRAJ
            buf[n + nu_g:] = np.ravel(x_traj)
        buf[1] = flags
        return buf

    def prepare(self, x0, ref, u_guess=None, shift: bool = False, x_traj=None, x0_guess: bool = False) -> None:
        """x0 (nx,); ref (H+1, ny_x); u_guess (H, nu); shift the iterate's states, or set x_traj (H+1, nx)."""
        self._call(self._buffer(_OP_PREPARE, x0, ref, u_guess, shift, x_traj, x0_guess), "prepare")

    def solve(self, x0, ref, u_guess=None, shift: bool = False, x_traj=None, x0_guess: bool = False
              ) -> tuple[int, np.ndarray]:
        """`prepare` with these arguments and the RTI step in the same C call: (status, plan (H, nu))."""
        buf = self._buffer(_OP_SOLVE, x0, ref, u_guess, shift, x_traj, x0_guess)
        self._call(buf, "solve")
        return int(buf[1]), buf[2:2 + self.H * self.nu].reshape(self.H, self.nu).copy()

    def update(self, x0_part, ref, nu_hist=None, tau_hist=None, warm: bool = False) -> tuple[int, np.ndarray]:
        """The update in one C call: x0 = [x0_part; the compiled x0 map of (nu_hist, tau_hist)] (or
        x0_part = x0 with no map), references ref (H+1, ny_x), with `warm` the last solution shifted
        (states, and inputs clipped to the box) and x_0 = x0, the RTI step; (status, plan (H, nu)
        clipped to the box). The parts are float arrays (the controller's own)."""
        if nu_hist is None:
            parts, shapes = (x0_part, ref), (x0_part.shape, ref.shape)
        else:
            parts = (x0_part, nu_hist, tau_hist, ref)
            shapes = (x0_part.shape, nu_hist.shape, tau_hist.shape, ref.shape)
        lay = self._ubuf.get(shapes)
        if lay is None:  # the buffer and its views for these shapes, made once
            lay = self._ubuf[shapes] = self._layout(shapes)
        buf, views, plan = lay
        buf[0] = _OP_UPDATE
        buf[1] = (SHIFT | SET_X0_GUESS | U_SHIFT) if warm else 0
        buf[2] = self.slot
        for v, a in zip(views, parts):
            v[...] = a
        self._call(buf, "update")
        return int(buf[1]), plan.copy()

    def _layout(self, shapes: tuple) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """The update's buffer for parts of these shapes: (buffer, a view of it shaped like each part,
        the (H, nu) view the plan comes back in)."""
        sizes = [int(np.prod(s, dtype=int)) for s in shapes]
        buf = np.empty(3 + sum(sizes))
        views, i = [], 3
        for s, n in zip(shapes, sizes):
            views.append(buf[i:i + n].reshape(s))
            i += n
        return buf, views, buf[2:2 + self.H * self.nu].reshape(self.H, self.nu)

    def runs_our_rti_step(self) -> bool:
        """Whether the solver's SQP_RTI step is one of ours (put in place at its creation)."""
        return self.step_kind() > 0

    def step_kind(self) -> int:
        """The SQP_RTI step the solver runs: 2 condensed on the outputs (codegen/output_condensing.py),
        1 codegen/rti_step.py's, 0 acados's."""
        b = np.array([4.0, 0.0])
        self._call(b, "step")
        return int(b[1])

    def plan(self) -> np.ndarray:
        """(H, nu) inputs of the last solution."""
        b = self._plan
        b[0] = _OP_PLAN
        self._call(b, "plan")
        return b[1:].reshape(self.H, self.nu).copy()

    def states(self) -> np.ndarray:
        """(H+1, nx) states of the last solution."""
        b = self._states
        b[0] = _OP_STATES
        self._call(b, "states")
        return b[1:].reshape(self.H + 1, self.nx).copy()

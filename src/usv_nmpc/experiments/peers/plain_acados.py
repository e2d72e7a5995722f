"""The velocity OCP as a user of acados_template writes it (as the thesis did): the reference peer
that the study times beside ours (Table 4.6) and benchmarks/bench_peers.py imports.

Same OCP as usv-nmpc's (model, cost weights, thrust bounds, SQP_RTI / GAUSS_NEWTON, QP solver),
written the plain way:
- the model as a CasADi MX expression `disc_dyn_expr` (the predictor's Transition), derivatives
  by acados_template's own code generation (CasADi AD, exact Hessians generated but unused);
- NONLINEAR_LS cost y = [nu(x); tau], W = diag(Q, R), W_e = diag(Q_f), tf = H Ts (acados weighs
  each stage by its time step Ts, the terminal cost by 1: what usv-nmpc writes as stage_cost_scale);
  the one-stage multi-step form (MS-MLP) with the histories as parameter p, as usv-nmpc;
- the ctypes `AcadosOcpSolver`, per-stage `set` calls for x0, the references and the warm start
  (previous solution shifted by one), per-stage `get` calls for the plan and the states;
- the encoder (x0 from the histories) in NumPy: `Transition.initial_state`;
- the model's numbers as acados parameters p (`model_weights`: a network declared as standard layers,
  a parametric physics model), set once per stage when the solver is loaded: the compiled solver is the
  architecture's, shared by every trained network of it (seeds, retrained networks). A model without
  that form has its numbers compiled in.
Built into its own folder <cache>/bench-peers/<key> (keyed by the architecture, or the model's artifact
hash when its numbers are compiled in, H and options).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STATS = ("time_tot", "time_lin", "time_sim", "time_qp", "time_qp_xcond", "time_qp_solver_call", "time_reg")


class quiet_fd:
    """Send C-level stdout (and stderr) of a block to a file (acados prints on load and build)."""

    def __init__(self, log: Path | None = None, fds=(1,)):
        self.log, self.fds = log, fds

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self.saved = [os.dup(fd) for fd in self.fds]
        target = os.open(str(self.log) if self.log else os.devnull, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        for fd in self.fds:
            os.dup2(target, fd)
        os.close(target)

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip(self.fds, self.saved):
            os.dup2(saved, fd)
            os.close(saved)


def _cache_dir() -> Path:
    from ...control import acados_env

    return acados_env.cache_root() / "bench-peers"


def _thrust_bounds(ocp, n: int, opts: dict) -> None:
    ocp.constraints.lbu = np.full(n, opts["thrust_min"])
    ocp.constraints.ubu = np.full(n, opts["thrust_max"])
    ocp.constraints.idxbu = np.arange(n)


def _rti_options(ocp, opts: dict) -> None:
    """SQP_RTI / GAUSS_NEWTON on the discrete model, opts' QP solver (and cond_N, qp_solver_iter_max)."""
    so = ocp.solver_options
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP_RTI"
    so.hessian_approx = "GAUSS_NEWTON"
    so.qp_solver = opts["qp_solver"]
    if opts.get("cond_N") is not None:
        so.qp_solver_cond_N = int(opts["cond_N"])
    so.qp_solver_iter_max = int(opts.get("qp_solver_iter_max", 50))
    if opts.get("compile_flags"):  # e.g. "-O2 -march=native": acados built for this CPU, as usv-nmpc is
        so.ext_fun_compile_flags = str(opts["compile_flags"])
    so.print_level = 0


def nls_ocp(m, H: int, weights, nx: int, opts: dict, Ts: float):
    """The H-stage plain OCP of model m (x, u = 2 thrusts, disc_dyn_expr, cost_y_expr(_e) set):
    NONLINEAR_LS with W = diag(Q, R), W_e = diag(Qf) for weights (Q, R, Qf), the thrust box, tf = H Ts."""
    from ...control import acados_env

    Q, R, Qf = weights
    ocp = acados_env.template().AcadosOcp()
    ocp.model = m
    ocp.dims.N = H
    ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([Q, R]))
    ocp.cost.W_e = np.diag(Qf)
    ocp.cost.yref, ocp.cost.yref_e = np.zeros(len(Q) + len(R)), np.zeros(len(Qf))
    _thrust_bounds(ocp, 2, opts)
    ocp.constraints.x0 = np.zeros(nx)
    ocp.solver_options.tf = H * Ts
    _rti_options(ocp, opts)
    return ocp


def model_weights(tr):
    """(symbol, values, expression) of the model's numbers as an MX parameter column: x_next of a recursive
    Transition, nu_horizon of a condensed one; None when the model has no such form (numbers compiled in)."""
    from ...models.layers_mx import multistep_with_weights, step_with_weights

    h = tr.hooks
    if tr.structure == "recursive" and h.step is not None:
        w = step_with_weights(h.step, tr.x, tr.u)
        return w.symbol, w.values, w.expr
    if tr.structure == "recursive" and h.parametric is not None:
        return h.parametric.symbol, h.parametric.values, h.parametric.x_next
    if tr.structure == "condensed" and h.multistep is not None:
        w = multistep_with_weights(h.multistep, tr.x, tr.u)
        return w.symbol, w.values, w.expr
    return None


def architecture_key(model, tr, weights) -> str:
    """The solver's model identity: the CasADi graph with the numbers as an input (the same text for every
    network of one architecture), else the artifact hash (numbers compiled in)."""
    import casadi as ca

    if weights is None:
        return model.artifact_hash()
    sym, _, expr = weights
    graph = ca.Function("arch", [tr.x, tr.u, sym], [expr, tr.nu]).serialize()
    return "graph " + hashlib.sha256(graph.encode()).hexdigest()


def _make_ocp(tr, H: int, opts: dict, name: str, Ts: float, weights=None):
    import casadi as ca

    from ...control import acados_env

    at = acados_env.template()
    m = at.AcadosModel()
    m.name = name
    Q, R, Qf = (np.asarray(opts[k], float) for k in ("Q", "R", "Qf"))
    if tr.structure == "recursive":
        m.x, m.u = tr.x, tr.u
        m.disc_dyn_expr = tr.x_next if weights is None else weights[2]
        m.cost_y_expr = ca.vertcat(tr.nu, tr.u)
        m.cost_y_expr_e = tr.nu
        if weights is not None:
            m.p = weights[0]
        ocp = nls_ocp(m, H, (Q, R, Qf), tr.x.shape[0], opts, Ts)
        if weights is not None:
            ocp.parameter_values = np.asarray(weights[1], float)
        return ocp
    # one stage, u = the whole plan, histories (and the numbers) as the parameter (eq. 3.20)
    hist = ca.MX.sym("hist", tr.x.shape[0])
    plan = ca.MX.sym("plan", 2 * H)
    if weights is None:
        f = ca.Function(f"{name}_horizon", [tr.x, tr.u], [tr.nu_horizon])
        nu_h, p = f(hist, plan), hist
    else:
        f = ca.Function(f"{name}_horizon", [tr.x, tr.u, weights[0]], [weights[2]])
        w = ca.MX.sym("w", weights[0].shape[0])
        nu_h, p = f(hist, plan, w), ca.vertcat(hist, w)
    dummy = ca.MX.sym("x", 1)
    m.x, m.u, m.p = dummy, plan, p
    m.disc_dyn_expr = dummy
    m.cost_y_expr = ca.vertcat(nu_h, plan)
    ocp = at.AcadosOcp()
    ocp.model = m
    ocp.dims.N = 1
    q = np.tile(Q, H)
    q[-3:] = Qf / Ts  # nu_{k+H} is the terminal output (weighed by Ts like the whole stage)
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([q, np.tile(R, H)]))
    ocp.cost.yref = np.zeros(5 * H)
    ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.Vx_e, ocp.cost.W_e, ocp.cost.yref_e = np.ones((1, 1)), np.zeros((1, 1)), np.zeros(1)
    _thrust_bounds(ocp, 2 * H, opts)
    ocp.constraints.x0 = np.zeros(1)
    ocp.parameter_values = np.zeros(tr.x.shape[0]) if weights is None else \
        np.concatenate([np.zeros(tr.x.shape[0]), weights[1]])
    ocp.solver_options.tf = Ts
    _rti_options(ocp, opts)
    return ocp


def build_solver(model, tr, H: int, opts: dict, Ts: float, make_ocp=None, key_extra: dict | None = None,
                 weights=None):
    """(ctypes AcadosOcpSolver, build seconds, built now?) from the cache, building it on first use.
    make_ocp(name) -> AcadosOcp replaces the velocity OCP (key_extra then tells the builds apart).
    weights: `model_weights(tr)` when the OCP reads the model's numbers as parameters (the key is then
    the architecture's; the caller sets the parameters)."""
    from ...control import acados_env

    acados_env.setup()
    at = acados_env.template()
    key = hashlib.sha256(json.dumps({"model": architecture_key(model, tr, weights), "H": H, "opts": opts, "Ts": Ts,
                                     "structure": tr.structure, "name": tr.name,
                                     "acados": acados_env.acados_version(),
                                     "peer": 2, **(key_extra or {})}, sort_keys=True,
                                    default=str).encode()).hexdigest()[:16]
    root = _cache_dir()
    link = root / key
    t0 = time.perf_counter()
    built = False
    if not (link.is_symlink() and (link / "done").is_file()):
        acados_env.forbid_build(key)
        with acados_env.build_lock(root, key):  # a parallel worker's build of the same key: loaded below
            if not (link.is_symlink() and (link / "done").is_file()):
                t1 = time.perf_counter()  # the compile, not the wait for the lock
                _build(key, root, link, lambda name: _make_ocp(tr, H, opts, name, Ts, weights) if make_ocp is None
                       else make_ocp(name))
                acados_env.record_build(key, "plain acados", time.perf_counter() - t1)
                built = True
    cwd = os.getcwd()
    try:
        with quiet_fd():
            solver = at.AcadosOcpSolver(None, json_file=str(link.resolve() / "acados_ocp.json"), build=False,
                                        generate=False, verbose=False)
    finally:
        os.chdir(cwd)
    return solver, time.perf_counter() - t0, built


def uncalled_functions(ocp) -> list[str]:
    """The generated cost functions this solver compiles and never calls: the NONLINEAR_LS Hessians under
    Gauss-Newton (acados forms J^T W J and leaves nls_y_hess alone), and with N = 1 the intermediate
    stages' cost (stages 1..N-1: none; stage 0 has its own y_0 functions)."""
    if ocp.cost.cost_type != "NONLINEAR_LS":
        return []
    name = ocp.model.name
    uncalled = []
    if ocp.solver_options.hessian_approx == "GAUSS_NEWTON":
        uncalled += [f"{name}_cost_y_hess"]
        if getattr(ocp.cost, "cost_type_0", None) in (None, "NONLINEAR_LS"):
            uncalled += [f"{name}_cost_y_0_hess"]
    if ocp.dims.N == 1:
        uncalled += [f"{name}_cost_y_fun", f"{name}_cost_y_fun_jac_ut_xt"]
    return sorted(set(uncalled))


def unoptimized_uncalled(folder: Path, ocp) -> list[str]:
    """Compile the solver's never-called cost functions without optimization (gcc -O0), the rest as
    acados_template writes it (-O2). The MS-MLP's H = 20 Hessians: 2 x 70 s of gcc -O2, 2 x 6 s at -O0,
    for code the solver does not run, so its run time and numbers stay the same (docs/speed.md)."""
    make = folder / "Makefile"
    objects = [f"{ocp.model.name}_cost/{f}.o" for f in uncalled_functions(ocp)
               if (folder / f"{ocp.model.name}_cost" / f"{f}.c").is_file()]
    if objects and make.is_file():
        with make.open("a") as fh:
            fh.write("\n# never called by this solver (usv-nmpc): compiled without optimization\n")
            fh.writelines(f"{o}: CFLAGS += -O0\n" for o in objects)
    return objects


def _build(key: str, root: Path, link: Path, make_ocp) -> None:
    """Generate and compile the plain OCP of `key` into its own folder and publish it at `link`."""
    from ...control import acados_env

    at = acados_env.template()
    builds = root / "builds"
    builds.mkdir(parents=True, exist_ok=True)
    real = Path(tempfile.mkdtemp(prefix=f"{key}-", dir=builds))
    cwd = os.getcwd()
    try:
        ocp = make_ocp(f"plain_{key[:12]}")
        ocp.code_export_directory = str(real)
        with quiet_fd(real / "build.log", (1, 2)):
            at.AcadosOcpSolver.generate(ocp, json_file=str(real / "acados_ocp.json"))
            unoptimized_uncalled(real, ocp)
            at.AcadosOcpSolver.build(str(real), with_cython=False, verbose=True)
        if not any(real.glob("libacados_ocp_solver_*.so")):
            raise RuntimeError(f"plain acados build failed: see {real / 'build.log'}")
        (real / "done").write_text("ok\n")
    except BaseException:
        os.chdir(cwd)
        shutil.rmtree(real, ignore_errors=True)
        raise
    os.chdir(cwd)
    tmp = root / f".{key}.{os.getpid()}.lnk"
    tmp.unlink(missing_ok=True)
    os.symlink(real.relative_to(root), tmp)
    os.replace(tmp, link)  # publish complete builds only


def _sparse_params(solver, stage: int, n: int):
    """set(x): p[:n] = x at `stage` (AcadosOcpSolver.set_params_sparse's C call; that wrapper reads the
    OCP object, which a solver loaded from its JSON does not have)."""
    from ctypes import POINTER, c_double, c_int, c_void_p, cast

    fn = getattr(solver.shared_lib, f"{solver.model_name}_acados_update_params_sparse")
    fn.argtypes = [c_void_p, c_int, POINTER(c_int), POINTER(c_double), c_int]
    fn.restype = c_int
    idx = np.arange(n, dtype=np.intc)
    idx_ptr = cast(idx.ctypes.data, POINTER(c_int))

    def set_(x):
        x = np.ascontiguousarray(x, dtype=np.float64)
        fn(solver.capsule, stage, idx_ptr, cast(x.ctypes.data, POINTER(c_double)), n)

    set_.keep = idx  # the index array lives as long as the setter
    return set_


def solver_stats(solver) -> dict:
    """The acados timers (STATS) of the solver's last update [s]."""
    return {k: float(np.ravel(solver.get_stats(k))[0]) for k in STATS}


class PlainPeer:
    """What the plain peers share: the histories the NumPy encoder reads, the shifted warm start, the
    stage-wise references, the thrust box the plan is clipped to, the acados timers."""

    def _histories(self, model, opts: dict) -> None:
        self.n_vel = max(1, int(getattr(model, "vel_history", 1)))
        self.n_thr = max(0, int(getattr(model, "thrust_history", 0)))
        # one bound for both thrusters or a (left, right) pair (VelocityOcpOptions.thrust_box)
        self.lo, self.hi = (np.broadcast_to(np.asarray(opts[k], float), (2,)).copy()
                            for k in ("thrust_min", "thrust_max"))
        self.reset()

    def _set_weights(self) -> None:
        """The model's numbers into the solver's parameters (recursive: every stage's p; condensed:
        p = [histories; numbers], the histories set per update)."""
        w = getattr(self, "weights", None)
        if w is None:
            return
        if getattr(self, "recursive", True):
            for i in range(self.horizon + 1):
                self.solver.set(i, "p", w[1])
        else:
            self.solver.set(0, "p", np.concatenate([np.zeros(self.n_hist), w[1]]))

    def reset(self) -> None:
        self.solver.reset()
        self._set_weights()
        self.nu_hist = None
        self.tau_hist = np.zeros((self.n_thr, 2))
        self.plan = self.x_traj = None
        self.failures = 0

    def _encode(self, nu) -> np.ndarray:
        """The model's initial state (NumPy encoder) once nu joins the velocity history."""
        self.nu_hist = np.tile(nu, (self.n_vel, 1)) if self.nu_hist is None else \
            np.vstack([self.nu_hist[1:], nu[None, :]])
        return np.asarray(self.tr.initial_state(self.nu_hist, self.tau_hist), float).ravel()

    def _shifted_plan(self):
        return None if self.plan is None else np.vstack([self.plan[1:], self.plan[-1:]])

    def _set_problem(self, x0, ref) -> None:
        """x0 and the per-stage references (H+1 output rows; zero thrust references) of an H-stage OCP."""
        s, H = self.solver, self.horizon
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        for i in range(H):
            s.set(i, "yref", np.concatenate([ref[i], np.zeros(2)]))
        s.set(H, "yref", ref[H])

    def _set_shifted_states(self, x0) -> None:
        """The warm start's states: x0, then the previous solution's states shifted by one."""
        s, H = self.solver, self.horizon
        s.set(0, "x", x0)
        for i in range(1, H):
            s.set(i, "x", self.x_traj[i + 1])
        s.set(H, "x", self.x_traj[H])

    def _read_stages(self) -> np.ndarray:
        """The plan (H, 2) of an H-stage OCP; its states kept for the next warm start."""
        s, H = self.solver, self.horizon
        plan = np.array([s.get(i, "u") for i in range(H)])
        self.x_traj = np.array([s.get(i, "x") for i in range(H + 1)])
        return plan

    def _apply(self, plan) -> np.ndarray:
        """The plan clipped to the thrust box; its first thrust (returned) joins the thrust history."""
        self.plan = np.clip(plan, self.lo, self.hi)
        tau = self.plan[0].copy()
        if self.n_thr:
            self.tau_hist = np.vstack([self.tau_hist[1:], tau[None, :]])
        return tau

    def last_plan(self) -> np.ndarray:
        return self.plan.copy()

    def stats(self) -> dict:
        return solver_stats(self.solver)


class PlainAcados(PlainPeer):
    """tau = peer(nu, ref_window), reset(), stats(): the closed loop's calls."""

    name = "plain acados"

    def __init__(self, model, H: int, opts: dict, Ts: float):
        """opts: Q, R, Qf, thrust_min, thrust_max, qp_solver (and cond_N, qp_solver_iter_max, compile_flags)."""
        self.model, self.horizon, self.opts = model, H, dict(opts)
        self.tr = model.transition(H)
        self.recursive = self.tr.structure == "recursive"
        self.nx = self.n_hist = self.tr.x.shape[0]
        self.weights = model_weights(self.tr)
        self.solver, self.build_seconds, self.built = build_solver(model, self.tr, H, self.opts, Ts,
                                                                   weights=self.weights)
        self._histories(model, opts)
        if self.weights is not None and not self.recursive:
            self._set_histories = _sparse_params(self.solver, 0, self.n_hist)

    def __call__(self, nu, ref) -> np.ndarray:
        s, H = self.solver, self.horizon
        nu = np.asarray(nu, float).reshape(3)
        ref = np.asarray(ref, float)
        x0 = self._encode(nu)
        guess = self._shifted_plan()
        if self.recursive:
            self._set_problem(x0, ref)
            if guess is not None:
                for i in range(H):
                    s.set(i, "u", guess[i])
                if self.x_traj is not None:
                    self._set_shifted_states(x0)
                else:
                    s.set(0, "x", x0)
        else:
            if self.weights is None:
                s.set(0, "p", x0)
            else:  # the histories only: the numbers stay set
                self._set_histories(x0)
            s.set(0, "yref", np.concatenate([ref[1:].ravel(), np.zeros(2 * H)]))
            if guess is not None:
                s.set(0, "u", guess.ravel())
        status = s.solve()
        plan = self._read_stages() if self.recursive else s.get(0, "u").reshape(H, 2)
        if status != 0 or not np.all(np.isfinite(plan)):  # never fly a failed QP: the shifted previous plan
            self.failures += 1
            plan = np.zeros((H, 2)) if guess is None else guess
            s.reset()
            self._set_weights()
            self.x_traj = None
        return self._apply(plan)

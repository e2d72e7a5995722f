"""do-mpc + IPOPT controller serving one update per stdin line (run by peers/dompc.py in its own venv).

Same OCP as the acados peers: x_{k+1} = f(x_k, u_k) (the model, a serialized CasADi Function),
stage cost Ts [(nu_k - ref_k)' Q (nu_k - ref_k) + tau_k' R tau_k], k = 0 .. H-1, terminal
(nu_H - ref_H)' Qf (nu_H - ref_H), thrust bounds; IPOPT to convergence (tol 1e-10) each update,
warm-started by do-mpc from its previous solution. Replies one JSON line per request.
"""
import json
import sys
import time
import warnings

warnings.filterwarnings("ignore", message="The .* feature")  # do-mpc's notes on optional extras
import casadi as ca  # noqa: E402
import do_mpc  # noqa: E402
import numpy as np  # noqa: E402


def build(msg):
    f = ca.Function.deserialize(msg["f"])
    H, Ts = int(msg["H"]), float(msg["Ts"])
    Q, R, Qf = (ca.diag(ca.DM(msg[k])) for k in ("Q", "R", "Qf"))
    model = do_mpc.model.Model("discrete", "MX")
    nu = model.set_variable("_x", "nu", (3, 1))
    tau = model.set_variable("_u", "tau", (2, 1))
    ref = model.set_variable("_tvp", "ref", (3, 1))
    model.set_rhs("nu", f(nu, tau))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = H
    mpc.settings.t_step = Ts
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10}
    e = nu - ref
    mpc.set_objective(lterm=Ts * (ca.mtimes([e.T, Q, e]) + ca.mtimes([tau.T, R, tau])),
                      mterm=ca.mtimes([e.T, Qf, e]))
    mpc.set_rterm(tau=0.0)
    mpc.bounds["lower", "_u", "tau"] = np.full(2, float(msg["thrust_min"]))
    mpc.bounds["upper", "_u", "tau"] = np.full(2, float(msg["thrust_max"]))
    tvp = mpc.get_tvp_template()
    window = {"ref": np.zeros((H + 1, 3))}

    def tvp_fun(t_now):
        for k in range(H + 1):
            tvp["_tvp", k, "ref"] = window["ref"][k]
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    return mpc, window


def main():
    mpc = window = None
    first = True
    for line in sys.stdin:
        msg = json.loads(line)
        try:
            op = msg["op"]
            if op == "setup":
                t0 = time.perf_counter()
                mpc, window = build(msg)
                out = {"setup_s": time.perf_counter() - t0}
            elif op == "reset":
                mpc.reset_history()
                first = True
                out = {}
            elif op == "step":
                x0 = np.asarray(msg["nu"], float).reshape(3, 1)
                w0, c0 = time.perf_counter(), time.thread_time()
                window["ref"] = np.asarray(msg["ref"], float)
                if first:  # same start as the acados peers: u = 0; do-mpc's x guess = x0 at every stage
                    mpc.x0 = x0
                    mpc.u0 = np.zeros((2, 1))
                    mpc.set_initial_guess()
                    first = False
                u = mpc.make_step(x0)
                c1, w1 = time.thread_time(), time.perf_counter()
                plan = [np.ravel(mpc.opt_x_num["_u", k, 0]).tolist() for k in range(mpc.settings.n_horizon)]
                out = {"tau": np.ravel(u).tolist(), "plan": plan, "wall": w1 - w0, "cpu": c1 - c0,
                       "success": bool(mpc.solver_stats.get("success", True))}
            elif op == "quit":
                print(json.dumps({}), flush=True)
                return
            else:
                out = {"error": f"unknown op {op!r}"}
        except Exception as exc:  # reported to the parent, which raises it
            out = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()

"""do-mpc + IPOPT as a peer (Fossen model), run in a subprocess of its own venv.

do-mpc needs PyPI's CasADi, which would clash with the CasADi that acados's wheel brings into the
project venv; so it lives in a venv of its own, made once by

    .venv/bin/python benchmarks/bench_peers.py --setup-dompc [--dompc-venv DIR]

(default DIR: <cache>/bench-dompc-venv, <cache> = $USV_NMPC_CACHE or ~/.cache/usv-nmpc), i.e.
`python -m venv DIR && DIR/bin/pip install do-mpc==5.1.2 casadi==3.6.7 numpy==2.4.6 scipy==1.17.1`.
The worker (dompc_worker.py) receives the model as a serialized CasADi Function (same CasADi
version on both sides) and the OCP's weights and bounds, and times each update itself
(perf_counter and thread_time around the tvp update + make_step), so the pipe is not timed.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

PINS = ("do-mpc==5.1.2", "casadi==3.6.7", "numpy==2.4.6", "scipy==1.17.1")
WORKER = Path(__file__).with_name("dompc_worker.py")


def default_venv() -> Path:
    from usv_nmpc.control import acados_env

    return acados_env.cache_root() / "bench-dompc-venv"


def setup(venv: Path | None) -> int:
    venv = venv or default_venv()
    print(f"creating {venv} with {' '.join(PINS)}")
    if subprocess.run([sys.executable, "-m", "venv", str(venv)]).returncode != 0:
        print(f"could not create the venv {venv}")
        return 1
    rc = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", *PINS]).returncode
    if rc != 0:
        print(f"pip install {' '.join(PINS)} into {venv} failed (exit {rc})")
        return 1
    print(f"ok: the do-mpc peer runs from {venv}")
    return 0


class DoMpc:
    """tau = peer(nu, ref_window), reset(), stats(), close(); `last_times` = (wall, cpu) of the update."""

    name = "do-mpc"
    converged = True  # IPOPT solves the NLP: its first thrust is checked against a converged SQP

    def __init__(self, python: Path, model, H: int, opts: dict, Ts: float):
        import casadi as ca

        tr = model.transition(H)
        f = ca.Function("f", [tr.x, tr.u], [tr.x_next])
        self.horizon = H
        self.failures = 0
        self.last_times = None
        # one thread, as acados: IPOPT's linear algebra must not spread over cores thread_time does not see
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.proc = subprocess.Popen([str(python), str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1, env=env)
        reply = self._ask({"op": "setup", "f": f.serialize(), "H": H, "Ts": Ts,
                           **{k: opts[k] for k in ("Q", "R", "Qf", "thrust_min", "thrust_max")}})
        self.build_seconds = float(reply["setup_s"])
        self.lo, self.hi = float(opts["thrust_min"]), float(opts["thrust_max"])

    def _ask(self, msg: dict) -> dict:
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"do-mpc worker exited (status {self.proc.poll()})")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"do-mpc worker: {reply['error']}")
        return reply

    def reset(self) -> None:
        self._ask({"op": "reset"})
        self.last_times = None

    def __call__(self, nu, ref) -> np.ndarray:
        r = self._ask({"op": "step", "nu": np.asarray(nu, float).tolist(), "ref": np.asarray(ref, float).tolist()})
        self.last_times = (r["wall"], r["cpu"])
        self._plan = np.clip(np.asarray(r["plan"], float), self.lo, self.hi)
        if not r["success"]:
            self.failures += 1
        return np.clip(np.asarray(r["tau"], float), self.lo, self.hi)  # IPOPT may pass a bound by ~1e-9

    def last_plan(self) -> np.ndarray:
        return self._plan.copy()

    def stats(self) -> dict:
        return {}

    def close(self) -> None:
        try:
            self._ask({"op": "quit"})
        except (RuntimeError, BrokenPipeError, ValueError):
            pass
        self.proc.wait(timeout=10)


def try_peer(model, H: int, opts: dict, Ts: float, venv: Path):
    """(DoMpc, None), or (None, why it is left out)."""
    python = Path(venv) / "bin" / "python"
    if not python.exists():
        return None, (f"do-mpc peer skipped: no venv at {venv} (make it with "
                      f"`.venv/bin/python benchmarks/bench_peers.py --setup-dompc`)")
    probe = subprocess.run([str(python), "-c", "import do_mpc, casadi; print(casadi.__version__)"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return None, f"do-mpc peer skipped: {venv} has no working do-mpc ({probe.stderr.strip()[-200:]})"
    import casadi as ca

    if probe.stdout.strip() != ca.__version__:
        return None, (f"do-mpc peer skipped: CasADi {probe.stdout.strip()} in {venv}, {ca.__version__} here "
                      f"(the model is passed serialized: versions must match)")
    return DoMpc(python, model, H, opts, Ts), None

"""Velocity NMPC speed beside thesis Table 4.6, build times, and RTI vs a converged SQP solve.

    .venv/bin/python benchmarks/bench_velocity_nmpc.py [--horizons 5 12 20] [--duration 40]
        [--model-dir DIR] [--cold] [--no-sqp]

Per model and horizon: a noiseless yaw-rate tracking run (4.5.1) on the built-in Heron, time per
update = preparation (x0 incl. the Seq2Seq encoder pass, references, warm start) + SQP_RTI solve.
Models: Fossen with the thesis's Table 4.2 parameters; MS-MLP and Seq2Seq from --model-dir
(folders msmlp-H<H> / seq2seq-H<H>, or the neural stage's msmlp_H<H> / seq2seq_H<H>) if present, else random-weight stand-ins with the thesis's
shapes (tests/doubles.py: same OCP size and cost, not the same closed-loop behaviour).
--cold builds into a fresh temporary cache to time cold builds (default: the user cache).
A second table splits the median update into Python preparation (x0 incl. the encoder, references,
warm start), acados's linearization (model + cost evaluation, time_lin), condensing (HPIPM full
condensing + solution expansion, time_qp_xcond), the dense QP (time_qp_solver_call), acados's
remainder (time_tot minus those: workspace set-up, step) and the Python side of solve (getting
the plan and states back); the acados timers are read after each update, outside the timed region.
Targets (H = 20, mean incl. preparation): Fossen < 0.3 ms, MS-MLP < 1 ms, Seq2Seq < 1 ms, max < 3x mean.
The machine is shared: the max is sensitive to other load (see `os.getloadavg()` printed).
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
sys.path.insert(1, str(Path(__file__).resolve().parents[1] / "tests"))  # the random-weight stand-ins (tests/doubles.py)

TARGET_MS = {"fossen": 0.3, "msmlp": 1.0, "seq2seq": 1.0}


def get_models(H: int, model_dir: Path | None):
    from doubles import random_msmlp, random_seq2seq  # tests/doubles.py, on sys.path above
    from usv_nmpc.models import load_predictor
    from usv_nmpc.models.fossen import FossenModel

    out = {"fossen": (FossenModel.thesis(), "Table 4.2")}
    for name, synth in (("msmlp", lambda: random_msmlp(H)), ("seq2seq", lambda: random_seq2seq())):
        # `usv-nmpc train` names <model>-H<H>; the pipeline's neural stage <model>_H<H>
        folders = [] if model_dir is None else [model_dir / f"{name}-H{H}", model_dir / f"{name}_H{H}"]
        folder = next((f for f in folders if (f / "model.json").is_file()), None)
        if folder is not None:
            out[name] = (load_predictor(folder), str(folder))
        else:
            out[name] = (synth(), "random weights")
    return out


class quiet_stdout:
    """Silence C-level prints (acados's 'maximum iterations reached') for a block."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)

    def __exit__(self, *exc):
        os.dup2(self.saved, 1)
        os.close(self.saved)


_STATS = ("time_tot", "time_lin", "time_qp", "time_qp_xcond", "time_qp_solver_call")


def recording(controller_cls):
    """A controller class that reads acados's timers after each update (outside the timed region)."""

    class Recording(controller_cls):
        def reset(self):
            super().reset()
            self.acados_times = {k: [] for k in _STATS}

        def __call__(self, nu_measured, ref_window):
            tau = super().__call__(nu_measured, ref_window)
            if self.timing.solve[-1] > 0:  # a solve happened (not a skipped bad measurement)
                s = self.ocp.solver
                for k in _STATS:
                    self.acados_times[k].append(float(np.ravel(s.get_stats(k))[0]))
            return tau

    return Recording


def breakdown_ms(controller, log) -> dict:
    """Median split of an update [ms] (see the module docstring)."""
    t = {k: np.asarray(v[1:]) * 1e3 for k, v in controller.acados_times.items()}
    med = {k: float(np.median(v)) for k, v in t.items()}
    solve_py = float(np.median(log.solve_s[1:] * 1e3 - t["time_tot"])) if len(t["time_tot"]) == len(log.solve_s) - 1 \
        else float("nan")
    return {"prep": float(np.median(log.prep_s[1:]) * 1e3), "lin": med["time_lin"], "cond": med["time_qp_xcond"],
            "qp": med["time_qp_solver_call"], "acados_rest": med["time_tot"] - med["time_lin"] - med["time_qp"],
            "solve_py": solve_py, "acados_tot": med["time_tot"]}


def closed_loop_cost(log, Q, R) -> float:
    e = log.true_nu - log.ref
    return float(np.sum(e * e * np.asarray(Q)) + np.sum(log.tau ** 2 * np.asarray(R)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 12, 20])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--cold", action="store_true", help="fresh temporary solver cache (times cold builds)")
    ap.add_argument("--no-sqp", action="store_true", help="skip the converged-SQP comparison")
    args = ap.parse_args(argv)
    if args.cold:
        os.environ["USV_NMPC_CACHE"] = tempfile.mkdtemp(prefix="usv-bench-cache-")

    from usv_nmpc.config import THESIS_VEL_TIMING_MS
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.loop import run_closed_loop
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.control.references import yaw_task
    from usv_nmpc.plant.heron import HeronPlant

    print(f"load average {os.getloadavg()}, cores {os.cpu_count()}, cache {os.environ.get('USV_NMPC_CACHE', '~/.cache/usv-nmpc')}")
    rows, builds, sqp_rows, parts = [], [], [], []
    Controller = recording(RtiController)
    ref = yaw_task(args.duration)
    for H in args.horizons:
        for name, (model, source) in get_models(H, args.model_dir).items():
            opts = VelocityOcpOptions(horizon=H)
            c = Controller(model, opts)
            cold = c.ocp.handle.seconds if c.ocp.handle.built else float("nan")
            warm = RtiController(model, opts).ocp.handle.seconds
            builds.append((name, H, cold, warm, c.ocp.handle.cython))
            gc.collect()
            gc.disable()  # keep the collector out of the timed loop
            try:
                log = run_closed_loop(HeronPlant(seed=0), c, ref, args.duration)
            finally:
                gc.enable()
            tot = (log.prep_s + log.solve_s)[1:] * 1e3
            t = log.timing_ms
            parts.append((name, H, breakdown_ms(c, log)))
            rows.append((name, H, source, t, float(np.median(tot)), float(np.percentile(tot, 99)),
                         sum(log.failures.values())))
            if H == max(args.horizons) and not args.no_sqp:
                sq = RtiController(model, opts, sqp=True)
                with quiet_stdout():
                    log_sqp = run_closed_loop(HeronPlant(seed=0), sq, ref, args.duration)
                j_rti = closed_loop_cost(log, opts.Q, opts.R)
                j_sqp = closed_loop_cost(log_sqp, opts.Q, opts.R)
                sqp_rows.append((name, H, j_rti, j_sqp, 100 * (j_rti - j_sqp) / j_sqp,
                                 log_sqp.timing_ms["mean"] / t["mean"], log_sqp.timing_ms["mean"]))

    print("\nTime per update [ms] (noiseless yaw-rate tracking, %.0f s, Ts = 0.1 s) beside thesis Table 4.6" % args.duration)
    print(f"{'model':8s} {'H':>3s} {'mean':>7s} {'median':>7s} {'p99':>7s} {'max':>7s} {'prep':>7s} {'solve':>7s} "
          f"{'max/mean':>8s} {'thesis mean':>11s} {'thesis max':>10s} {'target':>6s} {'fails':>5s}  model source")
    for name, H, source, t, med, p99, fails in rows:
        th = THESIS_VEL_TIMING_MS.get(str(H), {}).get(name, (float("nan"),) * 2)
        target = TARGET_MS[name] if H == 20 else float("nan")
        ok = "" if H != 20 else (" ok" if t["mean"] < target else " MISS")
        print(f"{name:8s} {H:3d} {t['mean']:7.3f} {med:7.3f} {p99:7.3f} {t['max']:7.3f} {t['prep_mean']:7.3f} "
              f"{t['solve_mean']:7.3f} {t['max'] / t['mean']:8.1f} {th[0]:11.3f} {th[1]:10.3f} {target:6.2f}{ok:5s}"
              f" {fails:3d}  {source}")
    print("\nMedian update split [ms]: Python prep | acados lin | condensing | QP | acados rest | Python in solve"
          " (acados time_tot)")
    print(f"{'model':8s} {'H':>3s} {'prep':>7s} {'lin':>7s} {'cond':>7s} {'qp':>7s} {'rest':>7s} {'solve_py':>8s}"
          f" {'acados':>7s}")
    for name, H, b in parts:
        print(f"{name:8s} {H:3d} {b['prep']:7.3f} {b['lin']:7.3f} {b['cond']:7.3f} {b['qp']:7.3f} {b['acados_rest']:7.3f}"
              f" {b['solve_py']:8.3f} {b['acados_tot']:7.3f}")
    print("\nSolver build [s]: cold (generate + compile) / warm (load from the cache)")
    for name, H, cold, warm, cy in builds:
        print(f"{name:8s} H={H:<3d} cold {cold:6.1f}  warm {warm:6.3f}  ({'Cython' if cy else 'ctypes'} wrapper)")
    if sqp_rows:
        print("\nRTI (one SQP iteration per update) vs converged SQP (tol 1e-4, <= 30 iterations) on the same OCP,"
              " closed-loop cost sum ||nu - ref||_Q^2 + ||tau||_R^2 over the run:")
        print(f"{'model':8s} {'H':>3s} {'J RTI':>12s} {'J SQP':>12s} {'gap %':>7s} {'SQP/RTI time':>12s} {'SQP mean ms':>11s}")
        for name, H, jr, js, gap, ratio, ms in sqp_rows:
            print(f"{name:8s} {H:3d} {jr:12.1f} {js:12.1f} {gap:7.2f} {ratio:12.1f} {ms:11.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""usv-nmpc's velocity NMPC against its peers, timed side by side in one process.

    .venv/bin/python benchmarks/bench_peers.py [--models DIR] [--horizons 5 12 20 [40 80]]
        [--updates 150] [--quick] [--condensing [--cond-n 1 2 5 10]] [--position] [--json PATH]
        [--plain-native] [--block K] [--setup-dompc]

Per model and horizon, the noiseless yaw-rate task (4.5.1) on the built-in Heron, flown by each
peer in its own closed loop, the loops stepped in lockstep (one update of each peer per round,
the order rotated every round) so that the load of a shared machine falls on all of them alike
(--block K: K consecutive updates of each peer per turn instead; see "Caches" below):
- usv-nmpc: the project's controller as shipped (benchmarks/peers/usv_nmpc.py);
- plain acados: the same OCP as a user of acados_template writes it, as the thesis did
  (benchmarks/peers/plain_acados.py: MX disc_dyn_expr, NONLINEAR_LS, ctypes wrapper, per-stage set);
- do-mpc + IPOPT (Fossen only, optional): in a subprocess of its own venv (its PyPI CasADi would
  clash with acados's); `--setup-dompc` creates it (benchmarks/peers/dompc.py says where and what).
Time per update = the controller call (preparation incl. the encoder, references, warm start, the
RTI step, reading the plan), wall clock (time.perf_counter: median, mean, p90) and the calling
thread's CPU time (time.thread_time, which leaves out preemptions by other processes). The first
update (cold start) is left out. The acados timers (get_stats) are read after each update, outside
the timed region. On a shared machine the ratios are the claim, not the absolute milliseconds.

Same problem check: before the loops, every peer makes the first update of the loop (same x0,
reference, zero initial guess), and again with the reference scaled by 0.05 (an interior solution;
the task's first plan sits mostly on the thrust bounds); the first thrusts must agree to --tol
(1e-6 N), else the exit status is 1 (the whole first plan's difference is reported too).
do-mpc solves the NLP to convergence, so it is compared with usv-nmpc's converged SQP instead.
Exit status 2: some update fell back to the shifted plan (a QP failure), the run is degraded.

--position: the position NMPC (star map, 4.6.1, noiseless, from its start) of each recursive model,
usv-nmpc's PositionController against the same OCP written in plain acados
(benchmarks/peers/position.py), with the same first-thrust check (task reference and 0.05 x it).

usv-nmpc compiles its solvers for this CPU (-march=native, AcadosOptions.native_cpu; the same
numbers as a portable build); plain acados compiles with its default -O2, as a user of
acados_template gets it. --plain-native compiles the plain-acados peers for this CPU too, to say how
much of a ratio is the instruction set.

Caches: update by update, each update of one peer runs right after an update of the other and
finds the caches it left; plain acados's update touches more memory (CasADi's workspaces, its
Jacobians, HPIPM's condensing of every state) than usv-nmpc's ~1 MB (the stages' Jacobians), and
the alternation slows the faster one the most (Seq2Seq, H = 20: usv-nmpc 1.5x slower than flown
alone, plain acados 1.03x; docs/speed.md). --block 25 keeps each peer's caches warm as when it flies alone (the first update
of each turn cold, left to the median), and a round still lasts well under a second; the study's
"x plain acados" columns fly in such turns (experiments/peers/timing.py PEER_TURN). The default
stays update by update, the measure the speed targets were set on.

--condensing: FULL_CONDENSING_HPIPM against PARTIAL_CONDENSING_HPIPM with several
qp_solver_cond_N on the plain-acados OCP, and usv-nmpc's own OCP with both QP solvers (its
options have no cond_N: acados's default, N, i.e. no condensing).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0] / "src"))
sys.path.insert(0, str(HERE))

SPLIT = ("time_lin", "time_qp_xcond", "time_qp_solver_call", "time_qp", "time_sim", "time_tot")


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version(), "platform": platform.platform()}


def run_interleaved(peers: list, reference, n_updates: int, H: int, seed: int, block: int = 1) -> list[dict]:
    """Fly each peer in its own closed loop, `block` updates of each per turn (1: update by update);
    per-peer timing records."""
    from peers.loop import timed_update
    from usv_nmpc.experiments.peers.timing import interleave
    from usv_nmpc.plant.heron import HeronPlant

    plants = [HeronPlant(seed=seed) for _ in peers]
    obs = [p.reset() for p in plants]
    t0 = [float(o.t) for o in obs]
    ts = float(getattr(plants[0], "ts", 0.1))
    rec = [{"wall": [], "cpu": [], "stats": [], "tau": []} for _ in peers]
    for p in peers:
        p.reset()

    def update(j):
        def step(k):
            window = reference.window(float(obs[j].t) - t0[j], H, ts)
            obs[j] = plants[j].step(timed_update(peers[j], rec[j], obs[j].nu, window))
        return step

    interleave([update(j) for j in range(len(peers))], n_updates, block)  # order rotated, no GC pauses inside
    return rec


def summarize(r: dict) -> dict:
    w = np.asarray(r["wall"][1:]) * 1e3
    c = np.asarray(r["cpu"][1:]) * 1e3
    out = {"n": int(w.size), "median_ms": float(np.median(w)), "mean_ms": float(w.mean()),
           "p90_ms": float(np.percentile(w, 90)), "max_ms": float(w.max()),
           "cpu_median_ms": float(np.median(c)), "cpu_mean_ms": float(c.mean()),
           "first_thrust": [float(v) for v in r["tau"][0]]}
    st = r["stats"][1:]
    if st and st[0]:
        split = {k: float(np.median([s[k] for s in st]) * 1e3) for k in SPLIT if k in st[0]}
        tot = np.asarray([s["time_tot"] for s in st]) * 1e3
        split["outside_acados"] = float(np.median(w - tot))  # Python: encoder, set/get, wrapper
        split["acados_rest"] = split["time_tot"] - split["time_lin"] - split["time_qp"]
        out["split_ms"] = split
    return out


def plain_flags(args) -> dict:
    """The plain-acados peers' compile flags: acados's default (-O2), or with --plain-native this CPU's
    instruction set too, as usv-nmpc compiles its own solvers (AcadosOptions.native_cpu)."""
    return {"compile_flags": "-O2 -march=native"} if args.plain_native else {}


def make_peers(name: str, model, H: int, args, condensing: bool) -> tuple[list, list[str]]:
    from peers.plain_acados import PlainAcados
    from peers.usv_nmpc import UsvNmpc
    from usv_nmpc.config import TS

    notes = []
    usv = UsvNmpc(model, H)
    usv.label = "usv-nmpc"
    peers = [usv]
    base = dict(usv.options)
    if not condensing:
        pa = PlainAcados(model, H, dict(base, **plain_flags(args)), TS)
        pa.label = "plain acados"
        peers.append(pa)
        from usv_nmpc.models.registry import model_info

        if args.dompc and not model_info(name).is_network:  # the physics model (Fossen): the do-mpc peer
            from peers import dompc

            d, note = dompc.try_peer(model, H, base, TS, args.dompc_venv)
            if d is None:
                notes.append(note)
            else:
                d.label = "do-mpc"
                peers.append(d)
        return peers, notes
    try:
        up = UsvNmpc(model, H, qp_solver="PARTIAL_CONDENSING_HPIPM")
        up.label = "usv-nmpc partial N=N"
        peers.append(up)
    except Exception as exc:  # its options may not allow it: say so, keep the plain-acados comparison
        notes.append(f"usv-nmpc PARTIAL_CONDENSING_HPIPM not built: {type(exc).__name__}: {exc}")
    pa = PlainAcados(model, H, base, TS)
    pa.label = "plain full"
    peers.append(pa)
    n_stages = H if pa.recursive else 1  # the one-stage multi-step form has nothing to condense
    for cn in sorted({n for n in args.cond_n + [n_stages] if 1 <= n <= n_stages}):
        pp = PlainAcados(model, H, dict(base, qp_solver="PARTIAL_CONDENSING_HPIPM", cond_N=cn), TS)
        pp.label = f"plain partial N={cn}"
        peers.append(pp)
    return peers, notes


def same_ocp_check(peers: list, model, H: int, reference, seed: int) -> list[dict]:
    """First update of each peer on the loop's first problem and on one with the reference scaled
    by 0.05 (an interior solution: the task's first plan is mostly at the thrust bounds), from a
    reset (zero initial guess); per peer the max |difference| of the first thrust and of the whole
    first plan against usv-nmpc (RTI), or against usv-nmpc's converged SQP for a converged peer."""
    from peers.usv_nmpc import make_controller
    from usv_nmpc.plant.heron import HeronPlant

    plant = HeronPlant(seed=seed)
    obs = plant.reset()
    window = reference.window(0.0, H, float(getattr(plant, "ts", 0.1)))
    out = [{"first_thrust_diff": 0.0, "first_plan_diff": 0.0} for _ in peers]
    sqp = make_controller(model, H, sqp=True, tight=True) if any(getattr(p, "converged", False) for p in peers) \
        else None
    for win in (window, 0.05 * window):
        plans = []
        for p in peers:
            p.reset()
            p(obs.nu, win)
            plans.append(np.asarray(p.last_plan(), float))
            p.reset()
        conv = None
        if sqp is not None:
            sqp.reset()
            sqp(obs.nu, win)
            conv = np.asarray(sqp.plan, float)
        for o, p, plan in zip(out, peers, plans):
            base = conv if getattr(p, "converged", False) else plans[0]
            o["first_thrust_diff"] = max(o["first_thrust_diff"], float(np.max(np.abs(plan[0] - base[0]))))
            o["first_plan_diff"] = max(o["first_plan_diff"], float(np.max(np.abs(plan - base))))
            o["vs"] = "usv-nmpc converged SQP (tol 1e-10)" if getattr(p, "converged", False) else "usv-nmpc RTI"
    return out


def print_tables(results: list[dict], condensing: bool) -> None:
    if not condensing:
        print("\nTime per update [ms], wall (median / mean / p90) and thread CPU (median); ratio = usv-nmpc / peer"
              " (median wall, median CPU): < 1 means usv-nmpc is faster")
    else:
        print("\nCondensing: time per update [ms] per QP solver; ratio = this / full condensing of the same"
              " implementation (median wall, median CPU): < 1 means faster than full condensing")
    print(f"{'model':8s} {'H':>3s} {'peer':22s} {'median':>7s} {'mean':>7s} {'p90':>7s} {'cpu med':>7s} "
          f"{'ratio':>6s} {'cpu rt':>6s} {'|dF0|':>8s} {'fails':>5s}  model source")
    for res in results:
        ref = res["peers"][0]
        for p in res["peers"]:
            if condensing:  # against the full-condensing row of the same implementation
                base = next(q for q in res["peers"] if q["label"].split()[0] == p["label"].split()[0])
                rt, crt = p["median_ms"] / base["median_ms"], p["cpu_median_ms"] / base["cpu_median_ms"]
            elif p is ref:
                rt = crt = float("nan")
            else:
                rt, crt = ref["median_ms"] / p["median_ms"], ref["cpu_median_ms"] / p["cpu_median_ms"]
            d = p.get("first_thrust_diff", 0.0)
            print(f"{res['model']:8s} {res['H']:3d} {p['label']:22s} {p['median_ms']:7.3f} {p['mean_ms']:7.3f} "
                  f"{p['p90_ms']:7.3f} {p['cpu_median_ms']:7.3f} {rt:6.2f} {crt:6.2f} {d:8.1e} {p['failures']:5d}"
                  f"  {res['source'] if p is ref else ''}")
    print("\nMedian split [ms] (acados get_stats): lin = model + cost linearization, xcond = condensing + "
          "expansion, qp = QP solver call, rest = acados tot - lin - qp, outside = update - acados tot "
          "(Python: encoder, set/get calls); acados's timers are wall clock, so under load they hold preemptions")
    print(f"{'model':8s} {'H':>3s} {'peer':22s} {'lin':>7s} {'xcond':>7s} {'qp':>7s} {'rest':>7s} {'outside':>7s}"
          f" {'tot':>7s}")
    for res in results:
        for p in res["peers"]:
            s = p.get("split_ms")
            if not s:
                print(f"{res['model']:8s} {res['H']:3d} {p['label']:22s}  (no acados timers)")
                continue
            print(f"{res['model']:8s} {res['H']:3d} {p['label']:22s} {s['time_lin']:7.3f} {s['time_qp_xcond']:7.3f}"
                  f" {s['time_qp_solver_call']:7.3f} {s['acados_rest']:7.3f} {s['outside_acados']:7.3f}"
                  f" {s['time_tot']:7.3f}")


def atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog="Ratios measured in the same run are the claim; absolute ms depend on the "
                                        "machine and its load (printed beside them).")
    ap.add_argument("--models", type=Path, default=None,
                    help="folder of trained models (<model>-H<H> or <model>_H<H>, e.g. a reproduce results "
                         "folder); default: stand-ins with the thesis's shapes")
    ap.add_argument("--model-names", nargs="+", default=None, help="only these registered models")
    ap.add_argument("--horizons", type=int, nargs="+", default=None, help="default 5 12 20 (add 40 80)")
    ap.add_argument("--updates", type=int, default=150, help="updates per peer per horizon (default 150)")
    ap.add_argument("--quick", action="store_true", help="H = 5 only, 30 updates")
    ap.add_argument("--condensing", action="store_true", help="full vs partial condensing")
    ap.add_argument("--position", action="store_true", help="the position NMPC instead (star map, recursive "
                    "models; plain-acados position OCP in benchmarks/peers/position.py)")
    ap.add_argument("--cond-n", type=int, nargs="+", default=[1, 2, 5, 10], help="qp_solver_cond_N values "
                    "for --condensing (plus N; those <= N)")
    ap.add_argument("--tol", type=float, default=1e-6, help="first-thrust agreement [N] (default 1e-6)")
    ap.add_argument("--block", type=int, default=1, help="updates of one peer per turn (default 1: update by "
                    "update, each update finds the caches the other peer's update left; e.g. 25: each peer's "
                    "caches warm, as when it flies alone)")
    ap.add_argument("--seed", type=int, default=0, help="plant seed (noiseless run: initial conditions only)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--plain-native", action="store_true", help="compile the plain-acados peers for this CPU "
                    "too (-march=native, as usv-nmpc's solvers are): how much of a ratio is the instruction set")
    ap.add_argument("--no-dompc", dest="dompc", action="store_false", help="leave out the do-mpc peer")
    ap.add_argument("--dompc-venv", type=Path, default=None, help="venv of the do-mpc peer (see --setup-dompc)")
    ap.add_argument("--setup-dompc", action="store_true", help="create the do-mpc venv (pinned do-mpc, casadi, "
                    "numpy) and exit")
    args = ap.parse_args(argv)
    from peers import dompc

    if args.setup_dompc:
        return dompc.setup(args.dompc_venv)
    if args.dompc_venv is None:
        args.dompc_venv = dompc.default_venv()
    horizons = args.horizons or ([5] if args.quick else [5, 12, 20])
    n_updates = 30 if args.quick and args.updates == 150 else args.updates
    if n_updates < 3:
        ap.error(f"--updates must be >= 3, got {n_updates}")
    if args.block < 1 or args.block > n_updates:
        ap.error(f"--block must be 1 .. --updates ({n_updates}), got {args.block}")
    if any(h < 1 for h in horizons):
        ap.error(f"--horizons must be positive integers, got {horizons}")

    from peers.models import find_models
    from usv_nmpc.control.references import yaw_task
    from usv_nmpc.config import TS

    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, load average {mach['load_average']} (start)")
    print("ratios, not absolute ms, are the claim: all peers run in this process, interleaved "
          + ("update by update" if args.block == 1 else f"in turns of {args.block} updates each"))
    reference = yaw_task(n_updates * TS)
    results, notes, worst, worst_plan, fails = [], [], 0.0, 0.0, 0
    for H in horizons:
        models, mnotes = find_models(H, args.models, args.model_names)
        notes += mnotes
        for name, (model, source) in models.items():
            if args.position:
                from peers import position

                if model.transition(H).structure != "recursive":
                    notes.append(f"{name} H={H}: position peers take recursive models only: skipped")
                    continue
                mission, peers = position.make_peers(model, H, TS, plain_flags(args))
                checks = position.same_ocp_check(peers, mission, H, TS, args.seed)
                t0 = time.perf_counter()
                rec = position.run_interleaved(peers, mission, n_updates, H, TS, args.seed, args.block)
            else:
                peers, pnotes = make_peers(name, model, H, args, args.condensing)
                notes += pnotes
                checks = same_ocp_check(peers, model, H, reference, args.seed)
                t0 = time.perf_counter()
                rec = run_interleaved(peers, reference, n_updates, H, args.seed, args.block)
            rows = []
            for p, r, chk in zip(peers, rec, checks):
                row = summarize(r)
                row["label"] = p.label
                row["failures"] = int(p.failures)
                row["build_or_load_s"] = float(p.build_seconds)
                row.update(chk)
                worst = max(worst, row["first_thrust_diff"])
                worst_plan = max(worst_plan, row["first_plan_diff"])
                fails += row["failures"]
                rows.append(row)
            for p in peers:
                if hasattr(p, "close"):
                    p.close()
            results.append({"model": name, "H": H, "source": source, "peers": rows,
                            "seconds": time.perf_counter() - t0})
            print(f"  {name} H={H}: {len(peers)} peers x {n_updates} updates in {time.perf_counter() - t0:.1f} s",
                  flush=True)
    mach["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    print_tables(results, args.condensing)
    print(f"\nmachine: {mach['cpu']}, {mach['cores']} cores, load average {mach['load_average']} at start, "
          f"{mach['load_average_end']} at end; {n_updates} updates per peer (first left out), "
          f"{'update by update' if args.block == 1 else f'turns of {args.block} updates'}")
    for n in notes:
        print("note:", n)
    ok = worst <= args.tol
    print(f"first thrust: max |difference| over all peers {worst:.2e} N (tolerance {args.tol:g}): "
          f"{'same OCP' if ok else 'MISMATCH'}; whole first plan: {worst_plan:.2e} N (task reference and "
          f"0.05 x it, from a zero initial guess)")
    if fails:
        print(f"DEGRADED: {fails} updates fell back to the shifted plan (QP failure or non-finite solution)")
    if args.json:
        atomic_write(args.json, json.dumps({"machine": mach, "updates": n_updates, "tolerance": args.tol,
                                            "condensing": args.condensing, "position": args.position,
                                            "block": args.block,
                                            "statistics": "wall: perf_counter "
                                            "median/mean/p90; cpu: thread_time median/mean; first update left out",
                                            "max_first_thrust_diff": worst,
                                            "max_first_plan_diff": worst_plan, "failures": fails, "notes": notes,
                                            "results": results}, indent=1))
        print(f"wrote {args.json}")
    return 1 if not ok else (2 if fails else 0)


if __name__ == "__main__":
    sys.exit(main())

"""What compiling for this CPU gives: usv-nmpc's solvers built -march=native (the default) against
portable builds, and plain acados both ways, interleaved update by update in one process
(bench_peers.py's loop and statistics).

    .venv/bin/python benchmarks/bench_native.py [--models seq2seq gru msmlp fossen] [--horizon 20]
        [--updates 300] [--rounds 6]

Per model (a stand-in of its shapes), `--rounds` closed loops of the yaw task, each with five peers:
usv-nmpc native and portable, plain acados -O2 (its default) and native. Each pair's order in the
peer list alternates between rounds (a peer's position in the list moves its median by a few per
cent in this loop), and the figure is the median over the rounds of each round's ratio of
thread-CPU medians. The two usv-nmpc builds must fly the same thrusts bit for bit (exit status 1
if not): the native build only vectorizes, it contracts and reorders nothing.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0] / "src"))
sys.path.insert(0, str(HERE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["seq2seq", "gru", "msmlp", "fossen"],
                    help="registered models (stand-ins of their shapes)")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--updates", type=int, default=300, help="updates per peer per round")
    ap.add_argument("--rounds", type=int, default=6, help="closed loops, the pairs' order alternated")
    args = ap.parse_args(argv)
    if args.updates < 3 or args.rounds < 2:
        ap.error(f"--updates must be >= 3 and --rounds >= 2, got {args.updates} and {args.rounds}")
    import bench_peers as bp
    from peers.models import stand_in
    from peers.plain_acados import PlainAcados
    from peers.usv_nmpc import UsvNmpc
    from usv_nmpc.config import TS
    from usv_nmpc.control import cpu_target
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.control.references import yaw_task

    H = args.horizon
    print(f"{bp.machine()['cpu']}, compiler target {cpu_target.native_target()}; load "
          f"{[round(x, 2) for x in os.getloadavg()]} at start; {args.rounds} rounds x {args.updates} updates")
    print(f"{'model':8s} {'portable/native':>15s} {'plain/native':>12s} {'plain/portable':>14s} "
          f"{'plain native/native':>19s} {'plain/plain native':>18s}  thrusts")
    bad = 0
    for name in args.models:
        model, _ = stand_in(name, H)
        native = UsvNmpc(model, H)
        portable = UsvNmpc(model, H)
        portable.controller = RtiController(model, VelocityOcpOptions(horizon=H, native_cpu=False))
        plain = PlainAcados(model, H, dict(native.options), TS)
        plain_native = PlainAcados(model, H, dict(native.options, compile_flags="-O2 -march=native"), TS)
        cpu = {id(p): [] for p in (native, portable, plain, plain_native)}
        same = True
        for k in range(args.rounds):
            peers = [native, portable, plain, plain_native] if k % 2 == 0 else [portable, native, plain_native, plain]
            rec = bp.run_interleaved(peers, yaw_task(args.updates * TS), args.updates, H, 0)
            for p, r in zip(peers, rec):
                cpu[id(p)].append(bp.summarize(r)["cpu_median_ms"])
            taus = {id(p): np.asarray(r["tau"]) for p, r in zip(peers, rec)}
            same &= bool(np.array_equal(taus[id(native)], taus[id(portable)]))
        n, po, pl, pn = (np.asarray(cpu[id(p)]) for p in (native, portable, plain, plain_native))
        med = lambda a, b: float(np.median(a / b))  # noqa: E731  (per-round ratios, then their median)
        print(f"{name:8s} {med(po, n):15.3f} {med(pl, n):11.2f}x {med(pl, po):13.2f}x {med(pn, n):18.2f}x "
              f"{med(pl, pn):18.3f}  {'identical' if same else 'DIFFER'}")
        bad += not same
    print("ratios of thread-CPU medians (preemptions left out); the absolute ms move with the machine")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

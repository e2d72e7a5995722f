"""What the speed measures give: usv-nmpc as shipped (the RTI step condensed on the cost outputs),
with HPIPM's full condensing in our RTI step instead, with acados's own SQP_RTI step, and plain
acados, interleaved update by update in one process (bench_peers.py's loop and statistics).

    .venv/bin/python benchmarks/bench_measures.py [--horizon 20] [--updates 400] [--model seq2seq]

Prints per controller the thread-CPU and wall medians, the ratio plain acados / this, and the
acados split. The closed-loop thrusts of the two HPIPM-condensing variants must agree bit for bit
(our RTI step makes the same calls as acados's, in the same order); the output-condensed one is
the same QP solved from another condensing, and its largest thrust difference is printed.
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
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--updates", type=int, default=400)
    ap.add_argument("--model", default="seq2seq", help="a registered recursive model (stand-in of its shapes)")
    args = ap.parse_args(argv)
    import bench_peers as bp
    from peers.models import stand_in
    from peers.plain_acados import PlainAcados
    from peers.usv_nmpc import UsvNmpc
    from usv_nmpc.config import TS
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.control.references import yaw_task

    H = args.horizon
    model, source = stand_in(args.model, H)
    ours = UsvNmpc(model, H)
    ours.label = "usv-nmpc"
    hpipm = UsvNmpc(model, H)
    hpipm.controller = RtiController(model, VelocityOcpOptions(horizon=H, output_condensing=False))
    hpipm.label = "usv-nmpc, HPIPM condensing"
    theirs = UsvNmpc(model, H)
    theirs.controller = RtiController(model, VelocityOcpOptions(horizon=H, output_condensing=False,
                                                                c_rti_step=False))
    theirs.label = "usv-nmpc, acados's RTI step"
    plain = PlainAcados(model, H, dict(ours.options), TS)
    plain.label = "plain acados"
    peers = [ours, hpipm, theirs, plain]
    load0 = os.getloadavg()
    rec = bp.run_interleaved(peers, yaw_task(args.updates * TS), args.updates, H, 0)
    rows = [bp.summarize(r) for r in rec]
    print(f"{args.model} H={H} ({source}), {args.updates} updates each; load {[round(x, 2) for x in load0]} at start, "
          f"{[round(x, 2) for x in os.getloadavg()]} at end; {bp.machine()['cpu']}")
    print(f"{'controller':30s} {'cpu med':>8s} {'plain/this':>10s} {'wall med':>8s} {'plain/this':>10s} "
          f"{'lin':>6s} {'xcond':>6s} {'qp':>6s} {'rest':>6s} {'outside':>7s}")
    for p, r in zip(peers, rows):
        s = r["split_ms"]
        print(f"{p.label:30s} {r['cpu_median_ms']:8.3f} {rows[-1]['cpu_median_ms'] / r['cpu_median_ms']:9.2f}x "
              f"{r['median_ms']:8.3f} {rows[-1]['median_ms'] / r['median_ms']:9.2f}x {s['time_lin']:6.3f} "
              f"{s['time_qp_xcond']:6.3f} {s['time_qp_solver_call']:6.3f} {s['acados_rest']:6.3f} "
              f"{s['outside_acados']:7.3f}")
    same = np.array_equal(np.array(rec[1]["tau"]), np.array(rec[2]["tau"]))
    d = np.abs(np.array(rec[0]["tau"]) - np.array(rec[1]["tau"])).max(axis=1)
    first = int(np.argmax(d > 1e-9)) if np.any(d > 1e-9) else None
    print(f"closed-loop thrusts of the two HPIPM-condensing variants {'identical' if same else 'DIFFER'}; "
          f"output condensing against HPIPM's: max |dF| {d.max():.1e} N"
          + (f" (first above 1e-9 N at update {first}: the closed loops part, both are the same QP)" if first is not None
             else "") + "; ratios are the claim (CPU: preemptions left out), not the absolute ms")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

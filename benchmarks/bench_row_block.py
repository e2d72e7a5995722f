"""What computing several rows of a matrix-vector product together gives the generated recurrent step
(codegen/kernels.py ROW_BLOCK): the step with its Jacobian, C only, one row at a time against blocks.

    .venv/bin/python benchmarks/bench_row_block.py [--models seq2seq gru] [--blocks 1 4 8]
        [--calls 50000] [--rounds 7]

Per model (a stand-in of its thesis shapes), the step's C is generated once per block size and all
of them compiled into one program with the solvers' flags (AcadosOptions.compile_flags: -std=c99 -O2
and, by default, -march=native). The program calls each variant `--calls` times per round, the
variants' order rotated every round, and prints per variant the median thread-CPU time per call
over the rounds and its ratio to one row at a time. Every variant must give the one-row outputs bit
for bit (x_next and the Jacobian after 10 steps from rest; exit status 1 if not): a row's sum is
added in the same order whatever the block, only the rows' independent sums overlap.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0] / "src"))
sys.path.insert(0, str(HERE))

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
typedef int (*stepf)(const double**, double**, int*, double*, int);
@DECL@
static stepf funs[] = {@FUNS@};
static double now(void) { struct timespec t; clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
static int cmp(const void* a, const void* b) { double d = *(const double*) a - *(const double*) b; return (d > 0) - (d < 0); }
int main(int argc, char** argv) {
  const int NV = @NV@, NX = @NX@, NJ = @NJ@, calls = atoi(argv[2]), rounds = atoi(argv[3]);
  static double W[@NW@]; FILE* f = fopen(argv[1], "rb");
  if (!f || fread(W, sizeof(double), @NW@, f) != @NW@) { fprintf(stderr, "cannot read %s\n", argv[1]); return 2; }
  fclose(f);
  double *X = calloc(NV * NX, 8), *XN = calloc(NV * NX, 8), *J = calloc(NV * NJ, 8), *t = calloc(NV * rounds, 8);
  int same = 1;
  for (int v = 0; v < NV; ++v) {  /* 10 steps from rest with varying thrusts: a state off zero */
    double u[2]; const double* arg[3] = {X + v * NX, u, W}; double* res[2] = {XN + v * NX, J + v * NJ};
    for (int k = 0; k < 10; ++k) { u[0] = 12.0 * sin(k); u[1] = 9.0 * cos(k); funs[v](arg, res, 0, 0, 0); memcpy(X + v * NX, XN + v * NX, NX * 8); }
    if (v && (memcmp(XN, XN + v * NX, NX * 8) || memcmp(J, J + v * NJ, NJ * 8))) same = 0;
  }
  for (int r = 0; r < rounds; ++r)
    for (int i = 0; i < NV; ++i) {
      int v = (i + r) % NV; double u[2] = {10.0, -6.0};
      const double* arg[3] = {X + v * NX, u, W}; double* res[2] = {XN + v * NX, J + v * NJ};
      double t0 = now();
      for (int c = 0; c < calls; ++c) { u[0] += 1e-9; funs[v](arg, res, 0, 0, 0); }
      t[v * rounds + r] = (now() - t0) / calls * 1e6;
    }
  for (int v = 0; v < NV; ++v) { qsort(t + v * rounds, rounds, 8, cmp); printf("%.4f ", t[v * rounds + rounds / 2]); }
  printf("%d\n", same);
  return 0;
}
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["seq2seq", "gru"], help="recurrent models (stand-ins)")
    ap.add_argument("--blocks", nargs="+", type=int, default=[1, 4, 8], help="rows per block (1 first: the baseline)")
    ap.add_argument("--calls", type=int, default=50000, help="step calls per variant per round")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    if args.blocks[0] != 1 or any(b < 1 for b in args.blocks) or args.calls < 1 or args.rounds < 1:
        ap.error(f"--blocks must start with 1 and be >= 1, --calls and --rounds >= 1; got {args}")
    import bench_peers as bp
    from peers.models import stand_in
    from usv_nmpc.codegen import kernels
    from usv_nmpc.codegen.sources import model_code
    from usv_nmpc.control import acados_env, cpu_target
    from usv_nmpc.control.options import VelocityOcpOptions

    flags = VelocityOcpOptions().compile_flags().split()
    print(f"{bp.machine()['cpu']}, compiler target {cpu_target.native_target()}, flags -std=c99 {' '.join(flags)}; "
          f"load {[round(x, 2) for x in os.getloadavg()]}; {args.rounds} rounds x {args.calls} calls")
    print(f"{'model':8s} " + " ".join(f"{f'B={b} [us]':>10s}" for b in args.blocks)
          + " " + " ".join(f"{f'1/B={b}':>8s}" for b in args.blocks[1:]) + "  outputs")
    bad = 0
    for name in args.models:
        model, _ = stand_in(name, 20)
        tr = model.transition(20)
        srcs, W = [], None
        for b in args.blocks:
            kernels.ROW_BLOCK = b
            mc = model_code(tr.hooks)
            if mc.step is None:
                ap.error(f"{name} has no generated step (not a recurrent model of standard layers)")
            srcs.append(mc.step(f"step_b{b}"))
            W = np.ascontiguousarray(mc.weights, float)
        nx = tr.x.shape[0]
        with tempfile.TemporaryDirectory() as d:
            files = []
            for b, s in zip(args.blocks, srcs):
                Path(d, f"s{b}.c").write_text(s)
                files.append(str(Path(d, f"s{b}.c")))
            main_c = (HARNESS.replace("@DECL@", "\n".join(f"int step_b{b}(const double**, double**, int*, double*, int);"
                                                          for b in args.blocks))
                      .replace("@FUNS@", ", ".join(f"step_b{b}" for b in args.blocks))
                      .replace("@NV@", str(len(args.blocks))).replace("@NX@", str(nx))
                      .replace("@NJ@", str(nx * (nx + 2))).replace("@NW@", str(W.size)))
            Path(d, "main.c").write_text(main_c)
            W.tofile(Path(d, "w.bin"))
            exe = str(Path(d, "bench"))
            subprocess.run([acados_env.c_compiler() or "gcc", "-std=c99", *flags, "-o", exe, *files,
                            str(Path(d, "main.c")), "-lm"], check=True)
            out = subprocess.run([exe, str(Path(d, "w.bin")), str(args.calls), str(args.rounds)],
                                 capture_output=True, text=True, check=True).stdout.split()
        t, same = [float(v) for v in out[:-1]], out[-1] == "1"
        print(f"{name:8s} " + " ".join(f"{v:10.3f}" for v in t) + " "
              + " ".join(f"{t[0] / v:8.3f}" for v in t[1:]) + f"  {'identical' if same else 'DIFFER'}")
        bad += not same
    print("median thread-CPU time per step call (value and Jacobian); the absolute us move with the machine")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

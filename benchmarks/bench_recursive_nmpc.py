"""Velocity NMPC time per update of every recursive network in the registry, generic path vs fast path.

For each registered network whose OCP form is recursive (x = [nu; latent state]: the Seq2Seq LSTM
with x = [nu; h; c], the Seq2Seq GRU with x = [nu; h]) at its selected architecture: the
generic path (CasADi AD and generated code, the Transition without codegen hooks) and, when the
model offers hooks (e.g. the LSTM's hand-written C step, analytic Jacobian and C encoder), the
fast path. The baseline of the ratio is the first model's generic path, timed in the same run.
Each flight: the built-in Heron, constant 1 m/s surge reference, --duration s; the flights are
interleaved over --repeat rounds and the median update of the median round is printed. The
networks are trained one epoch on 30 s of data: the work per update does not depend on the weights.

    .venv/bin/python benchmarks/bench_recursive_nmpc.py [--horizon 20] [--duration 10] [--repeat 3] [--cold]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import tempfile

from usv_nmpc.control import references as refs
from usv_nmpc.control.controller import RtiController
from usv_nmpc.control.loop import run_closed_loop
from usv_nmpc.control.options import VelocityOcpOptions
from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.models import registry
from usv_nmpc.models.base import CodegenHooks
from usv_nmpc.plant.heron import HeronPlant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="build into a fresh temporary solver cache")
    args = ap.parse_args()
    if args.cold:
        os.environ["USV_NMPC_CACHE"] = tempfile.mkdtemp(prefix="usv-nmpc-bench-")
    data = collect_dataset(30.0, 0, progress=False)
    H = args.horizon
    runs = {}
    for name in registry.network_models():
        cls, info = registry.predictor_class(name), registry.model_info(name)
        model = cls(horizon=H, epochs=1, seed=0, **dict(info.architecture)).fit(data, progress=False)
        tr = model.transition(H)
        if tr.structure != "recursive":
            continue
        paths = {"generic": dataclasses.replace(tr, hooks=CodegenHooks())}
        if any(getattr(tr.hooks, f.name) is not None for f in dataclasses.fields(tr.hooks)):
            paths["fast path (codegen hooks)"] = tr
        for path, t in paths.items():
            c = RtiController(model, VelocityOcpOptions(horizon=H), transition=t)
            runs[(registry.label(name), path)] = (c, [])
            print(f"built {registry.label(name)} {path}: nx = {c.ocp.nx}, {c.build_seconds:.1f} s", flush=True)
    for _ in range(max(1, args.repeat)):  # interleaved: a load change hits every model alike
        for c, medians in runs.values():
            medians.append(run_closed_loop(HeronPlant(seed=0), c, refs.constant(u=1.0), args.duration)
                           .timing_ms["median"])
    print(f"\n{platform.machine()}, {os.cpu_count()} cores, load average "
          f"{tuple(round(x, 2) for x in os.getloadavg())}; H = {H}, {args.duration:g} s flights, {args.repeat} rounds")
    base = None
    print(f"{'model':14} {'path':28} {'nx':>4} {'ms/update':>10} {'ratio':>6}")
    for (lab, path), (c, medians) in runs.items():
        ms = statistics.median(medians)
        base = base or ms
        print(f"{lab:14} {path:28} {c.ocp.nx:>4} {ms:10.3f} {ms / base:6.2f}")


if __name__ == "__main__":
    main()

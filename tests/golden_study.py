"""The golden Heron study: `usv-nmpc reproduce --quick --no-robustness --seed 0` on the built-in
Heron, run with the numeric libraries held to fixed kernels, and the numbers it must give
(tests/golden/heron_quick_seed0.json; tests/test_golden.py compares them).

Check this checkout against the golden numbers without pytest (prints the table of mismatches,
exit 1 if there is one):

    PYTHONPATH=src python tests/golden_study.py

Write the golden numbers again from this checkout (only for a change that is meant to move them;
the commit says why they moved):

    PYTHONPATH=src python tests/golden_study.py --write

Why the fixed kernels (docs/golden.md has the measurements): PyTorch, MKL, oneDNN, OpenBLAS and
NumPy each pick vector kernels for the CPU they run on, and a different kernel sums in a different
order. The networks' training amplifies a last-bit change into a different model (the full study's
S-map distance of Seq2Seq: 0.365 m on an Intel Xeon, 0.440 m on an AMD EPYC), and OpenBLAS's kernel
choice moves the Fossen parameters by up to 7e-14. So the study runs with GOLDEN_ENV: every
library's kernel is named instead of detected, one thread everywhere. Then the records and the Fossen
numbers are the same bits on an Intel and an AMD CPU with AVX2 and FMA; the networks' are the same
run after run on one CPU but not between the two vendors (docs/golden.md), so they are written per
CPU vendor. Every number is compared exactly.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

GOLDEN_FILE = Path(__file__).parent / "golden" / "heron_quick_seed0.json"
STUDY_ARGS = ["reproduce", "--quick", "--no-progress", "--no-robustness", "--seed", "0"]
REGENERATE = "PYTHONPATH=src python tests/golden_study.py --write"
TIMEOUT_S = 2400  # a cold solver cache on a loaded 2-core machine took 22 min

# Set before the study process starts (the libraries read them once, at their first call), so the
# study runs in a process of its own. Each names the kernel a Haswell-class AVX2 + FMA CPU gets.
GOLDEN_ENV = {
    "ATEN_CPU_CAPABILITY": "avx2",  # PyTorch's own kernels (activations, reductions, Adam)
    "MKL_CBWR": "COMPATIBLE",  # MKL's GEMMs: Intel's reproducible branch, the same on Intel and AMD
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN: the LSTM/GRU forward passes without gradient
    "OPENBLAS_CORETYPE": "Haswell",  # NumPy's and SciPy's BLAS/LAPACK (the Fossen fit); Zen gets it too
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # NumPy's ufunc loops: the AVX2 ones
    "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",  # one thread: sums split the same on any core count
}
REQUIRED_CPU_FLAGS = ("avx2", "fma")  # what the named kernels execute

DATA_FILES = ("train.csv", "val.csv", "train_noisy.csv", "val_noisy.csv")
RECORDS_AND_FOSSEN, NETWORKS = "records_and_fossen", "networks"


@dataclass
class StudyRun:
    """One quick study: where it is, whether it ran under GOLDEN_ENV (else why not), its wall time,
    and its golden quantities read right after it finished (later tests may rerun it in place); the
    solver cache it started empty and its results.json timing (builds, trainings), with what it printed."""

    out: Path
    golden: bool
    why_not: str
    wall_s: float
    values: dict = field(default_factory=dict)
    cache: Path | None = None
    timing: dict = field(default_factory=dict)
    stdout: str = ""


def golden_env_problem() -> str:
    """'' if this machine can run the named kernels, else why not (one line)."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return f"the golden kernels are x86-64 ones; this is {sys.platform} {platform.machine()}"
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("flags")).split(":", 1)[1].split()
    except (OSError, StopIteration):
        return "cannot read the CPU flags from /proc/cpuinfo"
    missing = [f for f in REQUIRED_CPU_FLAGS if f not in flags]
    if missing:
        return f"the golden kernels need {', '.join(REQUIRED_CPU_FLAGS)}; this CPU lacks {', '.join(missing)}"
    import torch

    if not torch.backends.mkl.is_available():
        return "this PyTorch build has no MKL: MKL_CBWR does not pin its GEMMs"
    return ""


def _env(golden: bool) -> dict:
    import usv_nmpc

    src = str(Path(usv_nmpc.__file__).resolve().parent.parent)  # the study runs the code under test
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (src, os.environ.get("PYTHONPATH")) if p))
    return env | GOLDEN_ENV if golden else env


def _checked_kernels(env: dict) -> str:
    """'' if a process started with `env` really runs the named PyTorch kernels, else what it runs."""
    probe = "import torch; print(torch.backends.cpu.get_cpu_capability(), torch.get_num_threads())"
    proc = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=300)
    got = proc.stdout.split()
    return "" if got == ["AVX2", "1"] else f"PyTorch ran {got or proc.stderr.strip()[-200:]} instead of ['AVX2', '1']"


def run_study(out: Path, timeout: float = TIMEOUT_S, cache: Path | None = None) -> StudyRun:
    """The quick study in a process of its own, under GOLDEN_ENV where this machine can run it; its
    solvers in `cache` (a new folder: the study counts every build it needs) or else the usual cache."""
    why_not = golden_env_problem()
    env = _env(golden=not why_not)
    why_not = why_not or _checked_kernels(env)
    if why_not:
        env = _env(golden=False)
    if cache is not None:
        env["USV_NMPC_CACHE"] = str(cache)
    cmd = [sys.executable, "-m", "usv_nmpc.cli", *STUDY_ARGS, "--out", str(out)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"the quick study did not finish in {timeout:.0f} s: {' '.join(cmd)}") from exc
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"the quick study failed (exit {proc.returncode}): {' '.join(cmd)}\n{proc.stderr[-3000:]}")
    timing = json.loads((out / "results.json").read_text()).get("timing", {})
    return StudyRun(out=out, golden=not why_not, why_not=why_not, wall_s=wall, values=golden_values(out),
                    cache=cache, timing=timing, stdout=proc.stdout)


# ------------------------------------------------------------------------------------------ values


def _model_is_network(name: str) -> bool:
    from usv_nmpc.models.registry import model_info

    return bool(model_info(name).is_network)


def golden_values(out: Path) -> dict[str, dict]:
    """{RECORDS_AND_FOSSEN: {quantity: value}, NETWORKS: {...}} of a finished study in `out`: the
    collected records' sha256, the Fossen parameters (Table 4.2), MSE(H) of every model (Table 4.5),
    the closed-loop fits of the velocity tasks, clean and noisy (Tables 4.6-4.8), and the star's
    completion time and the S map's mean distance with each run's status (Tables 4.9-4.11)."""
    doc = json.loads((out / "results.json").read_text())
    (data,) = (out / "stages").glob("data-*")
    fixed = {f"dataset.{name}.sha256": hashlib.sha256((data / name).read_bytes()).hexdigest() for name in DATA_FILES}
    fixed |= {f"fossen.params.{k}": v for k, v in sorted(doc["fossen"]["params"].items())}
    per_model = {}
    for h, row in doc["identification_mse"].items():
        per_model |= {f"identification_mse.{h}.{m}": v for m, v in row.items()}
    for task, by_h in doc["velocity"]["fit"].items():
        for h, row in by_h.items():
            per_model |= {f"velocity.fit.{task}.{h}.{m}": v for m, v in row.items()}
    for task, row in doc["velocity"]["noisy_fit"].items():
        per_model |= {f"velocity.noisy_fit.{task}.{m}": v for m, v in row.items()}
    for mission, keys in (("star", ("completion_s", "status")), ("s", ("mean_dist", "status"))):
        for key in keys:
            per_model |= {f"position.{mission}.{key}.{m}": v for m, v in doc["position"][mission][key].items()}
    nets = {k: v for k, v in per_model.items() if _model_is_network(k.rsplit(".", 1)[1])}
    fixed |= {k: v for k, v in per_model.items() if k not in nets}
    return {RECORDS_AND_FOSSEN: dict(sorted(fixed.items())), NETWORKS: dict(sorted(nets.items()))}


def mismatches(expected: dict, got: dict) -> list[tuple[str, object, object]]:
    """(quantity, expected, got) of every quantity that is not bit for bit the same, missing, or new."""
    rows = []
    for key in sorted(set(expected) | set(got)):
        e, g = expected.get(key, "(not pinned)"), got.get(key, "(missing)")
        same = e == g or (isinstance(e, float) and isinstance(g, float) and math.isnan(e) and math.isnan(g))
        if not same or type(e) is not type(g):
            rows.append((key, e, g))
    return rows


def table(rows: list[tuple[str, object, object]]) -> str:
    """The mismatches as a table: quantity, expected, got, tolerance (exact), relative difference."""
    def rel(e, g):
        if isinstance(e, (int, float)) and isinstance(g, (int, float)) and not isinstance(e, bool) and e != 0:
            return f"{abs(g - e) / abs(e):.1e}"
        return "-"

    lines = [("quantity", "expected", "got", "tolerance", "rel. diff")]
    lines += [(k, repr(e), repr(g), "exact", rel(e, g)) for k, e, g in rows]
    widths = [max(len(line[i]) for line in lines) for i in range(5)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join(fmt.format(*line) for line in [lines[0], tuple("-" * w for w in widths), *lines[1:]])


def cpu_vendor() -> str:
    """The CPU's vendor as the kernel reports it (GenuineIntel, AuthenticAMD): the network numbers are
    pinned per vendor (docs/golden.md: the named kernels give other last bits on an AMD than on an Intel)."""
    try:
        return next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("vendor_id"))
    except (OSError, StopIteration):
        return platform.machine() or "unknown"


def golden_set(golden: dict, group: str) -> dict | None:
    """The golden quantities of `group` for this machine: the networks' of its CPU vendor (None: none
    written on one), the records' and Fossen's of every CPU."""
    return golden[NETWORKS].get(cpu_vendor()) if group == NETWORKS else golden[group]


def pinned_under() -> dict:
    """The software and CPU the golden numbers were written on (a hint when they stop matching)."""
    import numpy
    import scipy
    import torch
    from importlib.metadata import version

    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or platform.machine()
    return {"python": platform.python_version(), "torch": torch.__version__, "numpy": numpy.__version__,
            "scipy": scipy.__version__, "acados": version("comma-deps-acados"), "usv-nmpc": version("usv-nmpc"),
            "cpu": cpu}


def read_golden(path: Path = GOLDEN_FILE) -> dict:
    return json.loads(path.read_text())


def write_golden(run: StudyRun, path: Path = GOLDEN_FILE, other_cpus: bool = True) -> list[str]:
    """Write the run's numbers: the records' and Fossen's, and the networks' of this CPU vendor; the
    networks' of other vendors are kept (other_cpus=False drops them). Returns the vendors kept."""
    if not run.golden:
        raise SystemExit(f"not written: the study did not run under the golden kernels ({run.why_not})")
    old = read_golden(path) if path.is_file() and other_cpus else {NETWORKS: {}, "pinned_under": {}}
    vendor = cpu_vendor()
    kept = sorted(v for v in old[NETWORKS] if v != vendor)
    doc = {"about": "Expected numbers of the quick Heron study, seed 0, under the golden kernels "
                    "(tests/golden_study.py, docs/golden.md). Compared exactly by tests/test_golden.py; "
                    "the networks' per CPU vendor.",
           "regenerate": REGENERATE, "study": "usv-nmpc " + " ".join(STUDY_ARGS), "env": GOLDEN_ENV,
           "pinned_under": {**{v: old["pinned_under"][v] for v in kept}, vendor: pinned_under()},
           RECORDS_AND_FOSSEN: run.values[RECORDS_AND_FOSSEN],
           NETWORKS: {**{v: old[NETWORKS][v] for v in kept}, vendor: run.values[NETWORKS]}}
    from usv_nmpc.utils.io import atomic_write_json

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, doc)
    return kept


def check(run: StudyRun, golden: dict, groups=(RECORDS_AND_FOSSEN, NETWORKS)) -> str:
    """'' if every quantity of `groups` matches, else the table and what to do."""
    rows = [r for g in groups for r in mismatches(golden_set(golden, g) or {}, run.values[g])]
    if not rows:
        return ""
    here, then = pinned_under(), golden["pinned_under"].get(cpu_vendor(), {})
    moved = {k: f"{v} (golden: {then.get(k)})" for k, v in here.items() if then.get(k) != v}
    return (f"{len(rows)} quantities of the quick Heron study differ from {GOLDEN_FILE.name}:\n{table(rows)}\n"
            + (f"changed since the golden numbers were written: {moved}\n" if moved else "")
            + f"the study is in {run.out}. If the change is meant to move these numbers, write them again "
              f"with `{REGENERATE}` and say in the commit why they moved.")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help=f"write {GOLDEN_FILE.name} from this checkout "
                   "(the networks' numbers of this CPU vendor; other vendors' are kept)")
    p.add_argument("--drop-other-cpus", action="store_true", help="with --write: drop the networks' numbers "
                   "of other CPU vendors (a change that moves them, written where no such CPU is at hand)")
    p.add_argument("--out", type=Path, default=None, help="a new folder for the study (default: a temporary one)")
    args = p.parse_args(argv)
    if args.out is not None and args.out.exists() and any(args.out.iterdir()):
        p.error(f"--out {args.out} is not empty: the study would resume from what is there")
    with tempfile.TemporaryDirectory(prefix="golden-study-") as tmp:
        out = args.out or Path(tmp) / "study"
        run = run_study(out)
        print(f"quick study: {run.wall_s:.0f} s, {'golden kernels' if run.golden else 'NOT golden: ' + run.why_not}")
        if args.write:
            kept = write_golden(run, other_cpus=not args.drop_other_cpus)
            n = sum(len(run.values[g]) for g in (RECORDS_AND_FOSSEN, NETWORKS))
            print(f"wrote {n} quantities to {GOLDEN_FILE} (networks: {cpu_vendor()})")
            if kept:
                print(f"kept the networks' numbers of {', '.join(kept)}: if this change moves them, write them "
                      f"again on such a CPU, or drop them with --drop-other-cpus")
            return 0
        if not run.golden:
            print("cannot compare: the golden numbers hold under the golden kernels only")
            return 1
        golden = read_golden()
        groups = (RECORDS_AND_FOSSEN,) + ((NETWORKS,) if golden_set(golden, NETWORKS) is not None else ())
        problem = check(run, golden, groups)
        if NETWORKS not in groups:
            print(f"no golden network numbers for {cpu_vendor()} CPUs: compared the records and Fossen only")
        print(problem or "every golden quantity matches exactly")
        return 1 if problem else 0


if __name__ == "__main__":
    sys.exit(main())

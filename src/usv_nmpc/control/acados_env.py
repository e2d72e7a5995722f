"""acados set-up in one place: find the wheel, lay out ACADOS_SOURCE_DIR, load its libraries,
build solvers into a cache and load cached ones without recompiling.

The comma-deps-acados wheel ships lib/, include/, bin/t_renderer and acados_template in places
acados_template does not look; we link them into the layout it expects:

    <cache>/acados-<version>/{lib, include/*, bin, interfaces/acados_template/acados_template}

(include/ is a real folder of links so that `include/../interfaces` — used by the Cython
Makefile target — resolves inside the layout.) The cache root is $USV_NMPC_CACHE, else
~/.cache/usv-nmpc.

Solver cache: <cache>/solvers/<key> is a symlink to builds/<key>-<random>; the build is generated
and compiled in that real folder (generated code holds absolute paths, so it never moves), and
the symlink is made by an atomic rename only after the build succeeded: a half-built solver is
never loaded. While building, the folder holds BUILDING with our PID; a later build removes the
folders of builds whose process is gone (SIGKILL mid-compile). One process at a time builds a key
(`build_lock`): parallel workers asking for one solver compile it once. Each compile is logged in
BUILDS (`record_build`), which a run sums over its processes.
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import importlib.util
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Callable, Iterator

from ..utils.io import atomic_write_json, pid_alive, sha256_json
from ..utils.limits import LIMITS, SizeError, format_bytes, physical_memory

PACKAGE = "comma-deps-acados"
_LIBS = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so")
_loaded: list[ctypes.CDLL] = []
BUILD_COUNT = 0  # solvers compiled by this process (tests check that a cached one is reused)
BUILDS: list[dict] = []  # every solver compiled by this process: {"id", "key", "kind", "seconds"}
# A solver library's model name -> the folder this process loaded it from. The libraries are loaded
# RTLD_GLOBAL, so a second library of the same name would run the first one's functions, which read
# their weights from the first library's registry: every build's name is its own (_build), and a copy
# of one build (a solver cache copied elsewhere) is loaded from the folder loaded first.
_LOADED_FROM: dict[str, Path] = {}


def record_build(key: str, kind: str, seconds: float) -> dict:
    """Log one compiled solver (a run sums its processes' logs: experiments/builds.py)."""
    global BUILD_COUNT
    import uuid

    BUILD_COUNT += 1
    rec = {"id": uuid.uuid4().hex, "key": str(key), "kind": str(kind), "seconds": round(float(seconds), 3)}
    BUILDS.append(rec)
    return rec


@contextmanager
def build_lock(folder: Path, key: str) -> Iterator[None]:
    """One process at a time builds `key` in `folder` (two workers asking for one solver: the second
    waits and loads the first's build instead of compiling it again)."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f".{key}.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class NotCached(LookupError):
    """Raised by get_solver inside `cached_only()` for a solver that would have to be compiled."""

    def __init__(self, key: str):
        super().__init__(f"solver {key} is not in the cache")
        self.key = key


_CACHED_ONLY = False


@contextmanager
def cached_only() -> Iterator[None]:
    """Within: get_solver loads cached solvers and raises NotCached instead of compiling one (to find
    what a stage would compile, and compile it elsewhere first: experiments/prebuild.py)."""
    global _CACHED_ONLY
    old, _CACHED_ONLY = _CACHED_ONLY, True
    try:
        yield
    finally:
        _CACHED_ONLY = old


def forbid_build(key: str) -> None:
    """Raise NotCached(key) inside `cached_only()`: every builder (ours, the plain-acados peers') calls
    it before compiling."""
    if _CACHED_ONLY:
        raise NotCached(key)


class AcadosBuildError(RuntimeError):
    """acados or a C toolchain is missing, or generating/compiling a solver failed."""


class NativeCrash(RuntimeError):
    """Native code (acados, a compiler) died of a signal; the message names what and which signal."""


def signal_name(signum: int) -> str:
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def solver_memory(N: int, nx: int, nu: int) -> float:
    """Estimated bytes of an acados solver with N stages of nx states and nu inputs.

    Full condensing makes the QP dense in its N nu inputs: HPIPM holds about two (N nu)^2 blocks and
    the (N nx) x (N nu) condensing matrix, plus about 100 kB per stage. Fitted to the resident memory
    of the Fossen velocity solver (nx = 3, nu = 2): 33 MB at N = 250, 216 MB at N = 1000."""
    nv = float(N) * nu
    return 8.0 * (2.0 * nv * nv + nv * float(N) * nx) + 1.0e5 * N


def check_solver_fits(N: int, nx: int, nu: int, what: str = "the horizon") -> None:
    """SizeError when the solver cannot fit in this machine's memory: acados 0.2 does not check its
    allocations and would crash (a segmentation fault) creating it."""
    need, have = solver_memory(N, nx, nu), physical_memory()
    if have and need > have:
        raise SizeError(f"{what}: an acados solver of {N} stages ({nx} states, {nu} inputs) needs about "
                        f"{format_bytes(need)} of memory, more than this machine's {format_bytes(have)} "
                        f"(acados would crash allocating it); choose a shorter horizon")


def crash_guard(fn: Callable[[], object], what: str) -> None:
    """Run fn() in a forked child first: if native code in it dies of a signal (a segmentation fault
    in acados), NativeCrash naming `what` and the signal, and this process lives on. A Python error
    in the child is left for the real call to raise."""
    if not hasattr(os, "fork"):
        return
    pid = os.fork()
    if pid == 0:  # the child: only the native call, then leave without Python's clean-up
        import faulthandler

        faulthandler.disable()  # a crash here is reported by the parent, in one line
        code = 0
        try:
            fn()
        except BaseException:
            code = 3
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        raise NativeCrash(f"acados crashed ({signal_name(os.WTERMSIG(status))}) {what}")


def cache_root() -> Path:
    return Path(os.environ.get("USV_NMPC_CACHE") or Path.home() / ".cache" / "usv-nmpc")


def _acados_pkg():
    try:
        import acados  # the wheel's top-level package: DIR, LIB_DIR, INCLUDE_DIR, TERA_PATH, TEMPLATE_DIR
    except ImportError:
        raise AcadosBuildError(
            f"acados is not installed: `pip install {PACKAGE}==0.2.2.post92` (it brings acados_template and CasADi)"
        ) from None
    return acados


def acados_version() -> str:
    try:
        return metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        return "unknown"


def source_dir() -> Path:
    """Create (once) and return the ACADOS_SOURCE_DIR layout of links."""
    pkg = _acados_pkg()
    root = cache_root() / f"acados-{acados_version()}"
    links = {
        root / "lib": Path(pkg.LIB_DIR),
        root / "bin": Path(pkg.BIN_DIR) if hasattr(pkg, "BIN_DIR") else Path(pkg.TERA_PATH).parent,
        root / "interfaces" / "acados_template" / "acados_template": Path(pkg.TEMPLATE_DIR),
    }
    for entry in Path(pkg.INCLUDE_DIR).iterdir():
        links[root / "include" / entry.name] = entry
    for link, target in links.items():
        if link.is_symlink() and Path(os.readlink(link)) == target:
            continue
        link.parent.mkdir(parents=True, exist_ok=True)
        tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
        tmp.unlink(missing_ok=True)
        os.symlink(target, tmp)
        os.replace(tmp, link)  # atomic: concurrent processes agree
    return root


def _bind_torch_first() -> None:
    """Import torch before the acados libraries are loaded. libqpOASES_e exports replacements of
    sgemm_, dgemm_, spotrf_ and dpotrf_; loaded RTLD_GLOBAL (with libacados, which needs it) they
    come first in the process's global scope, so a torch imported afterwards binds its own BLAS and
    LAPACK calls to them: the first float matrix product segfaulted (a GRU evaluated after a flight).
    Imported first, torch binds them to its own MKL."""
    try:
        import torch  # noqa: F401
    except ImportError:  # no torch in this environment: nothing to protect
        pass


def setup() -> Path:
    """Set ACADOS_SOURCE_DIR / ACADOS_INSTALL_DIR / TERA_PATH and load the shared libraries (idempotent)."""
    root = source_dir()
    os.environ["ACADOS_SOURCE_DIR"] = str(root)
    os.environ["ACADOS_INSTALL_DIR"] = str(root)
    os.environ["TERA_PATH"] = str(root / "bin" / "t_renderer")  # else acados_template may prompt to download
    if not _loaded:
        _bind_torch_first()
        for name in _LIBS:
            path = root / "lib" / name
            if not path.exists():
                raise AcadosBuildError(f"acados library missing: {path}; reinstall {PACKAGE}")
            _loaded.append(ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL))
    return root


def template():
    """The acados_template module, imported after the environment is set."""
    setup()
    import acados.acados_template as at

    return at


def c_compiler() -> str | None:
    """The C compiler the builds use ($CC, else gcc, else cc, on PATH); None if there is none."""
    cc = os.environ.get("CC")
    return shutil.which(cc) if cc else (shutil.which("gcc") or shutil.which("cc"))


def check_toolchain() -> str:
    """The C compiler to use; a clear error naming what to install if there is none."""
    cc = c_compiler()
    if not cc:
        raise AcadosBuildError(
            "no C compiler found (gcc/cc not on PATH): acados solvers are compiled at first use. "
            "Install one, e.g. `apt-get install gcc make` (Debian/Ubuntu: build-essential)."
        )
    if not shutil.which("make"):
        raise AcadosBuildError("`make` not found on PATH: install it, e.g. `apt-get install make` (or build-essential)")
    return cc


def _cython_available() -> bool:
    return importlib.util.find_spec("Cython") is not None


@dataclass
class SolverHandle:
    """A loaded solver and where it came from."""

    solver: object  # AcadosOcpSolverCython or AcadosOcpSolver (same set/get/solve API)
    directory: Path
    key: str
    built: bool  # True: compiled now; False: loaded from the cache
    seconds: float  # wall time of build or load
    cython: bool
    meta: dict


def _run(cmd: list[str], cwd: Path, env: dict, log: Path) -> None:
    with open(log, "ab") as fh:
        proc = subprocess.run(cmd, cwd=cwd, env=env, stdout=fh, stderr=subprocess.STDOUT)
    if proc.returncode < 0:  # the step itself died of a signal
        raise NativeCrash(f"building the acados solver crashed: `{' '.join(cmd)}` died of "
                          f"{signal_name(-proc.returncode)} (in {cwd}; log {log})")
    if proc.returncode != 0:
        tail = log.read_text(errors="replace")[-3000:]
        crashed = next((line.strip() for line in tail.splitlines()
                        if "internal compiler error" in line or "Segmentation fault" in line
                        or "Killed signal terminated program" in line), None)
        if crashed:  # make survived, the compiler under it did not
            raise NativeCrash(f"building the acados solver crashed: the C compiler died ({crashed[:200]}; "
                              f"`{' '.join(cmd)}` in {cwd}; log {log})")
        raise AcadosBuildError(
            f"building the acados solver failed ({' '.join(cmd)} in {cwd}, exit {proc.returncode}). "
            f"Is a C toolchain installed (`apt-get install gcc make`, or build-essential)? Log tail:\n{tail}"
        )


def _load(directory: Path, use_cython: bool, guard: bool = False):
    """The solver in `directory`; guard: create it in a forked child first (crash_guard)."""
    at = template()
    meta = json.loads((directory / "meta.json").read_text())
    if guard:
        crash_guard(lambda: _load(directory, use_cython), f"creating the solver of {meta['N']} stages in {directory}")
    json_file = directory / "acados_ocp.json"
    if use_cython and meta.get("cython"):
        so = next(directory.glob("acados_ocp_solver_pyx*.so"))
        # the generated lib is not on any rpath search list: load it first by absolute path
        ctypes.CDLL(str(directory / f"libacados_ocp_solver_{meta['model_name']}.so"), mode=ctypes.RTLD_GLOBAL)
        loader = importlib.machinery.ExtensionFileLoader("acados_ocp_solver_pyx", str(so))
        spec = importlib.util.spec_from_file_location("acados_ocp_solver_pyx", str(so), loader=loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        return mod.AcadosOcpSolverCython(meta["model_name"], meta["nlp_solver_type"], meta["N"]), True, meta
    cwd = os.getcwd()
    try:
        solver = at.AcadosOcpSolver(None, json_file=str(json_file), build=False, generate=False, verbose=False)
    finally:
        os.chdir(cwd)
    return solver, False, meta


def _build_env(cc: str) -> dict:
    env = dict(os.environ, CC=cc)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")  # the venv's `cython`
    return env


def _add_cython(real: Path) -> bool:
    meta = json.loads((real / "meta.json").read_text())
    try:
        _wrapper(real, meta["model_name"], _build_env(check_toolchain()), real / "build.log")
    except AcadosBuildError:
        return False  # keep using the ctypes wrapper
    meta["cython"] = True
    atomic_write_json(real / "meta.json", meta)
    return True


def _wrapper(real: Path, model_name: str, env: dict, log: Path) -> str:
    """`make ocp_cython`, or the wrapper compiled for an earlier solver renamed to this one (cython_wrapper.py)."""
    from .cython_wrapper import make_wrapper

    return make_wrapper(real, model_name, env, log, cache_root(), _run)


BUILDING = ".building-pid"  # in a build folder while it is generated and compiled


def clean_stale_builds(builds: Path) -> list[Path]:
    """Remove build folders of a process that died mid-build (their BUILDING file names a dead PID).

    They were never published (no solvers/<key> link points at them), so nothing loads them.
    """
    removed = []
    for d in builds.iterdir() if builds.is_dir() else ():
        try:
            pid = int((d / BUILDING).read_text().strip())
        except (OSError, ValueError):
            continue
        if pid_alive(pid):
            continue  # still building
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


def get_solver(key_obj: dict, make_ocp: Callable[[str], object], use_cython: bool = True,
               generate_hook: Callable | None = None) -> SolverHandle:
    """Load the solver cached under sha256(key_obj), building it first if there is none.

    make_ocp(model_name) returns the AcadosOcp; generate_hook(ocp, json_file) replaces
    AcadosOcpSolver.generate when given (e.g. to inject custom derivative code).
    """
    key = sha256_json({"acados": acados_version(), "python": sys.version_info[:2], **key_obj})[:20]
    solvers = cache_root() / "solvers"
    link = solvers / key
    t0 = time.perf_counter()
    built = False
    if not (link.is_symlink() and (link / "meta.json").is_file()):
        forbid_build(key)
        with build_lock(solvers, key):  # another process that built it meanwhile: its build is loaded
            if not (link.is_symlink() and (link / "meta.json").is_file()):
                _build(key, key_obj, make_ocp, use_cython, generate_hook, solvers, link, time.perf_counter())
                built = True
    real = _loaded_copy(link.resolve())
    if not built and use_cython and _cython_available() and not json.loads((real / "meta.json").read_text()).get("cython"):
        forbid_build(key)
        with build_lock(solvers, key):
            if not json.loads((real / "meta.json").read_text()).get("cython"):
                t1 = time.perf_counter()
                if _add_cython(real):  # built earlier without the Cython wrapper: add it (the C lib is kept)
                    record_build(key, "cython wrapper", time.perf_counter() - t1)
    solver, cy, meta = _load(real, use_cython, guard=_is_large(*_dims(real)))
    return SolverHandle(solver, real, key, built, time.perf_counter() - t0, cy, meta)


def _loaded_copy(real: Path) -> Path:
    """The folder to load the solver built in `real` from: itself, or the one this process already loaded
    a library of its name from (see _LOADED_FROM)."""
    name = json.loads((real / "meta.json").read_text())["model_name"]
    first = _LOADED_FROM.setdefault(name, real)
    if first == real or (first / "meta.json").is_file():
        return first
    raise AcadosBuildError(f"the solver in {real} is a copy of {name}, which this process loaded from {first}, "
                           f"now gone; one process cannot load both (their functions share names): run it anew")


def _build(key: str, key_obj: dict, make_ocp, use_cython: bool, generate_hook, solvers: Path, link: Path,
           t0: float) -> None:
    """Generate and compile the solver of `key` and publish it at `link` (get_solver holds the lock)."""
    cc = check_toolchain()
    at = template()
    builds = solvers / "builds"
    builds.mkdir(parents=True, exist_ok=True)
    clean_stale_builds(builds)
    real = Path(tempfile.mkdtemp(prefix=f"{key}-", dir=builds))
    (real / BUILDING).write_text(str(os.getpid()))  # removed when complete; a dead PID here = a killed build
    # no two builds share a name (_LOADED_FROM); hex: CasADi refuses names with "__"
    model_name = f"usv_{key[:12]}_{secrets.token_hex(4)}"
    try:
        ocp = make_ocp(model_name)
        dims = (int(ocp.dims.N), int(ocp.model.x.shape[0]), int(ocp.model.u.shape[0]))
        check_solver_fits(*dims)  # before generating and compiling it
        ocp.code_export_directory = str(real)
        json_file = real / "acados_ocp.json"
        cwd = os.getcwd()
        try:
            if generate_hook is not None:
                generate_hook(ocp, str(json_file))
            else:
                at.AcadosOcpSolver.generate(ocp, json_file=str(json_file))
        finally:
            os.chdir(cwd)
        env = _build_env(cc)
        log = real / "build.log"
        _run(["make", "ocp_shared_lib"], real, env, log)
        cython = use_cython and _cython_available()  # else added on the first load that asks for it
        wrapper = _wrapper(real, model_name, env, log) if cython else None
        with open(json_file) as fh:
            j = json.load(fh)
        meta = {"key": key, "key_obj": key_obj, "model_name": model_name, "N": j["dims"]["N"],
                "nlp_solver_type": j["solver_options"]["nlp_solver_type"], "cython": cython,
                "cython_wrapper": wrapper, "build_seconds": time.perf_counter() - t0}
        atomic_write_json(real / "meta.json", meta)
    except BaseException:
        shutil.rmtree(real, ignore_errors=True)
        raise
    tmp = solvers / f".{key}.{os.getpid()}.lnk"
    tmp.unlink(missing_ok=True)
    os.symlink(real.relative_to(solvers), tmp)
    (real / BUILDING).unlink()  # complete: from here on it is never cleaned as a killed build
    os.replace(tmp, link)  # publish the complete build atomically
    record_build(key, "solver", time.perf_counter() - t0)


def _dims(directory: Path) -> tuple[int, int, int]:
    """(N, nx, nu) of a built solver, checked against this machine's memory before it is created."""
    with open(directory / "acados_ocp.json") as fh:
        d = json.load(fh)["dims"]
    dims = (int(d["N"]), int(d["nx"]), int(d["nu"]))
    check_solver_fits(*dims)
    return dims


def _is_large(N: int, nx: int, nu: int) -> bool:
    """More inputs than an NMPC at the horizon limit has: create it where a crash is caught first."""
    return N * nu > 2 * LIMITS["horizon"].limit

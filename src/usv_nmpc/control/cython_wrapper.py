"""A solver's Cython wrapper, compiled once per machine.

`make ocp_cython` cythonizes acados_template's generic acados_ocp_solver_pyx.pyx against the build's
acados_solver.pxd and compiles the ~45 000 lines of C that gives (gcc -O2: 9-11 s on a 2-core machine,
more than the rest of most of our builds). That translation unit is the same for every solver but for
the model name, which it holds only as the names of 17 external symbols (the solver's C functions).
So the object gcc makes is kept per machine under a placeholder name, and each later build renames
those symbols (`objcopy --redefine-syms`) and links it: the object gcc would have made, byte for byte
(tests/test_cython_wrapper.py compiles both and compares). The key is everything the compile reads
(its commands, the .pyx/.pxd, the Cython, compiler and NumPy versions). Anything unexpected (no
objcopy or nm, another set of symbols, a name left over) falls back to `make ocp_cython`.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

OBJECT = "acados_ocp_solver_pyx.o"
PLACEHOLDER = "usv_000000000000_00000000"  # as long as every build's model name (acados_env._build)
FOLDER = "cython-wrappers"  # under the cache root, one folder per key


def _out(cmd: list[str], cwd: Path, env: dict, stderr: bool = False) -> str | None:
    """The command's output (with its stderr if asked), None if it failed or is missing."""
    try:
        p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.SubprocessError):
        return None
    return (p.stdout + (p.stderr if stderr else "")) if p.returncode == 0 else None


def wrapper_key(real: Path, model_name: str, env: dict) -> str | None:
    """sha256 of what compiling the wrapper of the build in `real` reads, its name made the placeholder;
    None if it cannot be told (then the wrapper is compiled)."""
    dry = _out(["make", "-n", "-o", "ocp_shared_lib", "ocp_cython_c", "ocp_cython_o"], real, env)
    cython = _out(["cython", "--version"], real, env, stderr=True)  # the one the Makefile runs (env's PATH)
    cc = _out([env.get("CC", "cc"), "--version"], real, env)
    pxd = real / "acados_solver.pxd"
    if dry is None or cython is None or cc is None or not pxd.is_file():
        return None
    pyx = [Path(t) for t in dry.split() if t.endswith(".pyx")]
    if len(pyx) != 1 or not pyx[0].is_file():
        return None
    sources = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(pyx[0].parent.glob("*.p*x*"))}
    import numpy

    what = {"commands": dry.replace(str(real), "<build>").replace(model_name, PLACEHOLDER),
            "pxd": pxd.read_text().replace(model_name, PLACEHOLDER), "sources": sources,
            "cython": cython.strip(), "cc": cc.splitlines()[0] if cc else "", "numpy": numpy.__version__,
            "python": sys.version}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:24]


def _symbols(obj: Path, name: str, env: dict) -> list[str] | None:
    out = _out(["nm", str(obj)], obj.parent, env)
    return None if out is None else sorted({line.split()[-1] for line in out.splitlines() if name in line})


def _rename(src: Path, dst: Path, old: str, new: str, symbols: list[str], env: dict) -> bool:
    """dst: src with `old` made `new` in `symbols`; True if it holds `new` exactly as often, `old` never."""
    with tempfile.NamedTemporaryFile("w", suffix=".syms", delete=False) as fh:
        fh.write("".join(f"{s} {s.replace(old, new)}\n" for s in symbols))
    try:
        if _out(["objcopy", f"--redefine-syms={fh.name}", str(src), str(dst)], dst.parent, env) is None:
            return False
    finally:
        os.unlink(fh.name)
    data = dst.read_bytes()
    return data.count(old.encode()) == 0 and data.count(new.encode()) == len(symbols)


def _keep(real: Path, model_name: str, store: Path, env: dict) -> None:
    """Keep the object just compiled in `real` under the placeholder name (atomically; first one wins)."""
    obj = real / OBJECT
    symbols = _symbols(obj, model_name, env)
    if not symbols or store.exists():
        return
    tmp = Path(tempfile.mkdtemp(prefix=".new-", dir=store.parent))
    try:
        if _rename(obj, tmp / OBJECT, model_name, PLACEHOLDER, symbols, env):
            (tmp / "symbols.json").write_text(json.dumps([s.replace(model_name, PLACEHOLDER) for s in symbols]))
            os.replace(tmp, store)  # a folder of that name from another process meanwhile: ours is dropped
    except OSError:
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def make_wrapper(real: Path, model_name: str, env: dict, log: Path, cache: Path,
                 run: Callable[[list[str], Path, dict, Path], None]) -> str:
    """Build the Cython wrapper of the solver in `real`: "renamed" (the kept object, linked) or
    "compiled" (`make ocp_cython`, the object then kept for the next build). `run(cmd, cwd, env, log)`
    runs a build step and raises on failure."""
    key = wrapper_key(real, model_name, env) if shutil.which("objcopy") and shutil.which("nm") else None
    store = cache / FOLDER / key if key else None
    if store is not None and (store / OBJECT).is_file():
        try:
            symbols = json.loads((store / "symbols.json").read_text())
            if _rename(store / OBJECT, real / OBJECT, PLACEHOLDER, model_name, symbols, env):
                with open(log, "a") as fh:
                    fh.write(f"# Cython wrapper: {store / OBJECT} with its symbols renamed to {model_name}\n")
                run(["make", "-o", "ocp_cython_o", "ocp_cython"], real, env, log)  # the link only
                return "renamed"
        except (OSError, ValueError, RuntimeError):  # RuntimeError: the link failed; compile it instead
            pass
        (real / OBJECT).unlink(missing_ok=True)
    run(["make", "ocp_cython"], real, env, log)
    if store is not None:
        store.parent.mkdir(parents=True, exist_ok=True)
        _keep(real, model_name, store, env)
    return "compiled"


__all__ = ["OBJECT", "PLACEHOLDER", "make_wrapper", "wrapper_key"]

"""What the C compiler makes of -march=native on this machine: the target a solver is compiled for.

Solvers compiled for this CPU's instruction set run the generated model, condensing and stage I/O
code with its vector units (AVX2 here: 4-7 % off a network's update, docs/speed.md). The numbers stay those
of the portable build: acados compiles with -std=c99, under which gcc contracts no multiply-add
into an FMA and no floating-point operation is reordered. Such code can fault on an older CPU, so a
solver cache shared between machines keys these builds by the target resolved here.
"""
from __future__ import annotations

import functools
import hashlib
import platform
import subprocess

from . import acados_env

NATIVE_FLAG = "-march=native"


def native_target() -> str | None:
    """'<machine>:<arch>:<hash of the enabled target options>' of the compiler's -march=native here;
    None when there is no compiler or it cannot say (not gcc, or no -march=native for this
    architecture): then builds stay portable. Asked once per compiler (the one the builds would use now)."""
    cc = acados_env.c_compiler()
    return None if cc is None else _target_of(cc)


@functools.lru_cache(maxsize=None)
def _target_of(cc: str) -> str | None:
    try:
        out = subprocess.run([cc, NATIVE_FLAG, "-Q", "--help=target"], capture_output=True, text=True,
                             timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    arch, enabled = None, []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] == "-march=":
            arch = parts[1]
        elif len(parts) >= 2 and parts[-1] == "[enabled]":
            enabled.append(parts[0])
    if arch is None:
        return None
    digest = hashlib.sha1(" ".join(sorted(enabled)).encode()).hexdigest()[:12]
    return f"{platform.machine()}:{arch}:{digest}"

"""A model's numbers as data: the weight block the generated C reads, and its registry in a solver.

The generated code of a model (codegen/kernels.py, CasADi's code of a parametric model) reads its
weights from one flat block of doubles at offsets compiled into it; the block itself is set when a
solver is loaded, so one compiled solver serves every network of an architecture.

Each solver library holds a registry of blocks (`registry_source`, compiled into the dynamics'
C file): `<prefix>_weights_add(values, n)` copies a block and returns its slot (> 0), and the
generated functions find their block through that slot, which reaches them as the last acados
parameter of every stage (set once per model). Slot 0 is no block: a solver whose slot was never
set returns NaN (a QP failure the controller falls back from), never another model's numbers.
Blocks are never freed; `WeightBlocks.slot` registers each distinct block once per library.
"""
from __future__ import annotations

import hashlib
import threading

import numpy as np

HIDDEN = '__attribute__((visibility("hidden")))'
GET = "usv_weights_block"  # (int slot) -> const double* (NULL for no block); hidden: one per library


class Packer:
    """Lays out a weight block: `add(array)` returns the offset of the array's (row-major) values."""

    def __init__(self):
        self._parts: list[np.ndarray] = []
        self.size = 0

    def add(self, a) -> int:
        flat = np.ascontiguousarray(np.asarray(a, dtype=float)).ravel()
        off = self.size
        self._parts.append(flat)
        self.size += flat.size
        return off

    def values(self) -> np.ndarray:
        return np.concatenate(self._parts) if self._parts else np.zeros(0)


def declare() -> str:
    """The C declaration a generated file needs to read blocks."""
    return f"extern {HIDDEN} const double* {GET}(int slot);\n"


def registry_source(prefix: str) -> str:
    """The registry's C, once per solver library (`prefix`: the solver's model name, unique per build)."""
    return f"""
/* usv_nmpc: weight blocks of this solver library (codegen/weights.py) */
#include <stdlib.h>
#include <string.h>
static double** usv_wb = 0;
static int usv_wb_n = 1, usv_wb_cap = 0;  /* slot 0: no block */
{HIDDEN} const double* {GET}(int slot) {{ return slot > 0 && slot < usv_wb_n ? usv_wb[slot] : 0; }}
int {prefix}_weights_add(const double* w, int n) {{
  if (n < 0) return 0;
  if (usv_wb_n >= usv_wb_cap) {{
    int cap = usv_wb_cap ? 2 * usv_wb_cap : 16;
    double** t = (double**) realloc(usv_wb, cap * sizeof(double*));
    if (!t) return 0;
    usv_wb = t; usv_wb_cap = cap;
  }}
  double* b = (double*) malloc((n > 0 ? n : 1) * sizeof(double));
  if (!b) return 0;
  if (n > 0) memcpy(b, w, n * sizeof(double));
  usv_wb[usv_wb_n] = b;
  return usv_wb_n++;
}}
const double* {prefix}_weights_get(int slot) {{ return {GET}(slot); }}
"""


class WeightBlocks:
    """The blocks registered in the solver libraries of this process (one slot per distinct block)."""

    _lock = threading.Lock()
    _slots: dict[tuple[str, str], int] = {}
    _libs: dict[str, object] = {}

    @classmethod
    def _lib(cls, library: str):
        import ctypes

        lib = cls._libs.get(library)
        if lib is None:
            lib = cls._libs[library] = ctypes.CDLL(library, mode=ctypes.RTLD_GLOBAL)
        return lib

    @classmethod
    def slot(cls, library: str, prefix: str, values: np.ndarray) -> int:
        """The slot of `values` in the solver library (registered on first use)."""
        import ctypes

        block = np.ascontiguousarray(values, dtype=float)
        key = (library, hashlib.sha256(block.tobytes()).hexdigest())
        with cls._lock:
            s = cls._slots.get(key)
            if s is None:
                add = getattr(cls._lib(library), f"{prefix}_weights_add")
                add.argtypes, add.restype = [ctypes.c_void_p, ctypes.c_int], ctypes.c_int
                s = int(add(block.ctypes.data, int(block.size)))
                if s <= 0:
                    raise MemoryError(f"{library}: could not store a weight block of {block.size} values")
                cls._slots[key] = s
            return s

    @classmethod
    def address(cls, library: str, prefix: str, slot: int) -> int:
        """The address of a registered block (for C called through ctypes, e.g. the x0 map)."""
        import ctypes

        get = getattr(cls._lib(library), f"{prefix}_weights_get")
        get.argtypes, get.restype = [ctypes.c_int], ctypes.c_void_p
        return int(get(int(slot)) or 0)

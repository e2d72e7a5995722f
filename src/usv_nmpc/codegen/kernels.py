"""C of a recurrent predictor from its standard layers (models/layers.py): the step with its Jacobian
and the encoder pass, for any stack of LSTM / GRU cells and any Dense head.

`StepKernel(step, packer)` lays the step's numbers out in a weight block (codegen/weights.py) and
writes `fun(x, u, W) -> (x_next, J^T)` with CasADi's ABI (what acados's discrete dynamics call
`phi_fun_jac_ut_xt`): J^T = (d x_next / d [u; x])^T, one contiguous column per output i holding
d x_next_i / d [u; x]. The C holds only the architecture (sizes, offsets into W); W = arg[2] is the
block, so one compiled solver serves every network of the architecture.
`EncoderKernel(enc, packer)` writes the x0 map `int fun(nu_hist, tau_hist, x0, W)`.

What the layer kernels exploit: the gate rows' derivatives are rows of the gate weight matrices
scaled by gate values (no AD sweep); an LSTM layer's c' depends on its own c diagonally; nu feeds
nothing; the head's Jacobian d nu' / d h' (3 x n) is one backward chain. For the single-layer
LSTM this is the step that was hand-written before, operation for operation (the same thrusts,
bit for bit); the normalization of tau is folded into layer 0 and that of nu into the last head
layer as before.
"""
from __future__ import annotations

import numpy as np

from ..models.layers import LstmCell, RecurrentEncoder, RecurrentStep, state_layout
from .casadi_abi import casadi_abi_source
from .weights import Packer

CODEGEN = 2  # bump when the C below changes (part of the solver cache keys through the sources' text)

ACT = {"tanh": ("tanh({z})", "1.0 - {y} * {y}"), "relu": ("({z} > 0.0 ? {z} : 0.0)", "({z} > 0.0 ? 1.0 : 0.0)"),
        "sigmoid": ("1.0 / (1.0 + exp(-{z}))", "{y} * (1.0 - {y})"), "identity": ("{z}", "1.0")}


def nan_guard(outs: list[tuple[str, int]]) -> str:
    """No weight block (slot never set): NaN outputs, so the solve fails instead of using other numbers."""
    fill = " ".join(f"if (res[{i}]) for (int q = 0; q < {n}; ++q) res[{i}][q] = NAN;" for i, n in outs)
    return f"  if (!W) {{ {fill} return 1; }}\n"


def _sig(a: str) -> str:
    return f"1.0 / (1.0 + exp(-{a}))"


ROW_BLOCK = 4  # rows of a matrix-vector product computed together (independent sums, each in its own order)


def rows_c(R: int, chains: list, finish, B: int | None = None) -> str:
    """C of R rows of matrix-vector sums, B rows at a time: row r's chain `name` starts at init(r) and
    adds w[j] * v[j] for j in order over each (base(r), v, n) of its loops, then finish(r, {name: C
    variable}) uses the sums. A row's additions are those of one row at a time, in the same order (the
    same numbers bit for bit); the B chains are independent, so their additions overlap in the core
    instead of waiting on each other's latency."""
    B = ROW_BLOCK if B is None else B

    def block(rows: list[str]) -> list[str]:
        out = []
        for name, init, _ in chains:
            out.append("    double " + ", ".join(f"{name}{b} = {init(r)}" for b, r in enumerate(rows)) + ";")
        for name, _, loops in chains:
            for base, v, n in loops:
                ptrs = " ".join(f"const double* {name}w{b} = {base(r)};" for b, r in enumerate(rows))
                adds = " ".join(f"{name}{b} += {name}w{b}[j] * vj;" for b in range(len(rows)))
                out.append(f"    {{ {ptrs} for (int j = 0; j < {n}; ++j) {{ const double vj = {v}[j]; {adds} }} }}")
        for b, r in enumerate(rows):
            out.append("    " + finish(r, {name: f"{name}{b}" for name, _, _ in chains}))
        return out

    if R <= B:  # one block, no loop
        return "\n".join(["  {"] + block([str(r) for r in range(R)]) + ["  }"])
    full = R - R % B
    c = []
    if full:
        c += [f"  for (int r = 0; r < {full}; r += {B}) {{"] + block([f"(r + {b})" for b in range(B)]) + ["  }"]
    if R % B:
        c += [f"  for (int r = {full}; r < {R}; ++r) {{"] + block(["r"]) + ["  }"]
    return "\n".join(c)


def dense_c(m: int, ow: int, ob: int, x: str, n_in: int, y: str, act: str = "identity", d: str | None = None,
            name: str = "z") -> str:
    """C of a Dense layer's m rows (W row-major at ow in the block, b at ob) on the vector x (n_in),
    by `rows_c`: y[r] = act(W x + b)[r] and, with d, d[r] = act' there; without d, y is the sum itself."""
    if d is None:
        def fin(r, v):
            return f"{y}[{r}] = {v[name]};"
    else:
        fa, fd = ACT[act]

        def fin(r, v):
            return f"{{ double y = {fa.format(z=v[name])}; {y}[{r}] = y; {d}[{r}] = {fd.format(z=v[name], y='y')}; }}"
    return rows_c(m, [(name, lambda r: f"W[{ob} + {r}]", [(lambda r: f"W + {ow} + {r} * {n_in}", x, n_in)])], fin)


class _Head:
    """A Dense head on a hidden vector: forward C and the backward chain G = d out / d in (3 x n)."""

    def __init__(self, head: tuple, out_mean, out_scale, pk: Packer, tag: str):
        layers = [(d.W, d.b, d.activation) for d in head]
        s, mu = np.asarray(out_scale, float), np.asarray(out_mean, float)
        WL, bL, aL = layers[-1]
        self.fold = aL == "identity"
        if self.fold:  # nu' = s * (W h + b) + mu, folded into the last layer (as before)
            layers[-1] = (WL * s[:, None], bL * s + mu, aL)
        self.offs = [(pk.add(W), pk.add(b)) for W, b, _ in layers]
        self.out_off = None if self.fold else (pk.add(s), pk.add(mu))
        self.sizes = [W.shape for W, _, _ in layers]
        self.acts = [a for _, _, a in layers]
        self.tag = tag

    def forward(self, x: str, n_in: int, out: str) -> str:
        t, L, c = self.tag, len(self.offs), []
        prev, prev_n = x, n_in
        for k, ((ow, ob), (m, _), act) in enumerate(zip(self.offs, self.sizes, self.acts)):
            last = k == L - 1
            y = out if last and self.fold else f"{t}y{k + 1}"
            need_d = not last or not self.fold
            c.append(f"  double {y}[{m}];" + (f" double {t}d{k + 1}[{m}];" if need_d else ""))
            c.append(dense_c(m, ow, ob, prev, prev_n, y, act, f"{t}d{k + 1}" if need_d else None))
            prev, prev_n = y, m
        if not self.fold:
            os_, om = self.out_off
            c.append(f"  double {out}[3]; for (int r = 0; r < 3; ++r) {out}[r] = {prev}[r] * W[{os_} + r] + W[{om} + r];")
        return "\n".join(c)

    def chain(self) -> tuple[str, str]:
        """(C, name of G0): G0 (3 x n_in, row-major) = d out / d (head input)."""
        t, L = self.tag, len(self.offs)
        mL = self.sizes[-1][1]
        c = [f"    double {t}G{L - 1}[3 * {mL}];"]
        ow = self.offs[-1][0]
        if self.fold:
            c.append(f"    memcpy({t}G{L - 1}, W + {ow}, sizeof({t}G{L - 1}));")
        else:
            os_ = self.out_off[0]
            c.append(f"    for (int r = 0; r < 3; ++r) {{ const double a = W[{os_} + r] * {t}d{L}[r];"
                     f" for (int j = 0; j < {mL}; ++j) {t}G{L - 1}[r * {mL} + j] = a * W[{ow} + r * {mL} + j]; }}")
        for k in range(L - 1, 0, -1):
            mk, mprev = self.sizes[k - 1]
            owp = self.offs[k - 1][0]
            c.append(f"    double {t}G{k - 1}[3 * {mprev}];")
            c.append(f"    for (int r = 0; r < 3; ++r) {{ double* g = {t}G{k - 1} + r * {mprev}; for (int j = 0; j < {mprev}; ++j) g[j] = 0.0;"
                     f" for (int q = 0; q < {mk}; ++q) {{ double a = {t}G{k}[r * {mk} + q] * {t}d{k}[q]; const double* wq = W + {owp} + q * {mprev};"
                     f" for (int j = 0; j < {mprev}; ++j) g[j] += a * wq[j]; }} }}")
        return "\n".join(c), f"{t}G0"


def _fold_first(cell, mean, scale, divide: bool):
    """Layer 0's input weights and biases with the input normalization folded in:
    W (v - mu) / s + b = (W / s) v + (b - W mu / s). divide: W / s (the encoder) else W * (1 / s)."""
    mu, sg = np.asarray(mean, float), np.asarray(scale, float)
    if divide:
        Wf, shift = cell.W_ih / sg[None, :], cell.W_ih @ (mu / sg)
    else:
        inv = 1.0 / sg
        Wf, shift = cell.W_ih * inv[None, :], cell.W_ih @ (mu * inv)
    if isinstance(cell, LstmCell):  # both biases in one (the gates see their sum)
        return Wf, cell.b_ih + cell.b_hh - shift, None
    return Wf, cell.b_ih - shift, cell.b_hh  # GRU: b_hn sits inside the reset product


class _Layers:
    """The cells' numbers in the block and their forward C (shared by the step and the encoder)."""

    def __init__(self, cells, norm_mean, norm_scale, pk: Packer, divide: bool):
        self.cells = cells
        self.offs = []
        for l, cell in enumerate(cells):
            if l == 0:
                Wi, bi, bh = _fold_first(cell, norm_mean, norm_scale, divide)
            elif isinstance(cell, LstmCell):
                Wi, bi, bh = cell.W_ih, cell.b_ih + cell.b_hh, None
            else:
                Wi, bi, bh = cell.W_ih, cell.b_ih, cell.b_hh
            o = {"WH": pk.add(cell.W_hh), "WI": pk.add(Wi), "BI": pk.add(bi)}
            if bh is not None:
                o["BH"] = pk.add(bh)
            self.offs.append(o)

    def forward(self, l: int, inputs: list[str] | str, h: str, c: str | None, sfx: str, in_place: bool = False) -> str:
        """C of layer l's step. inputs: the first layer's input values (C expressions, unrolled) or the
        name of the lower layer's new h. Defines h1{sfx} (and c1{sfx}), unless in_place (the encoder:
        h and c updated where they are)."""
        cell, o = self.cells[l], self.offs[l]
        n, m = cell.hidden, cell.inputs
        G = cell.gates * n
        if isinstance(inputs, list):  # the first layer: its few inputs unrolled into the start of the sum
            def z0(r):
                return f"W[{o['BI']} + {r}]" + "".join(f" + W[{o['WI']} + {m} * {r} + {j}] * {v}" if j else
                                                       f" + W[{o['WI']} + {m} * {r}] * {v}" for j, v in enumerate(inputs))
            z_loops = []
        else:
            def z0(r):
                return f"W[{o['BI']} + {r}]"
            z_loops = [(lambda r: f"W + {o['WI']} + {r} * {m}", inputs, m)]
        hidden = (lambda r: f"W + {o['WH']} + {r} * {n}", h, n)
        if isinstance(cell, LstmCell):
            out = [f"  double a{sfx}[{G}];",
                   rows_c(G, [("z", z0, z_loops + [hidden])], lambda r, v: f"a{sfx}[{r}] = {v['z']};")]
            if in_place:
                out += [f"  for (int k = 0; k < {n}; ++k) {{",
                        f"    const double i = {_sig(f'a{sfx}[k]')}, f = {_sig(f'a{sfx}[{n} + k]')};",
                        f"    const double g = tanh(a{sfx}[{2 * n} + k]), o = {_sig(f'a{sfx}[{3 * n} + k]')};",
                        f"    {c}[k] = f * {c}[k] + i * g; {h}[k] = o * tanh({c}[k]);", "  }"]
            else:
                out += [f"  double gi{sfx}[{n}], gf{sfx}[{n}], gg{sfx}[{n}], go{sfx}[{n}], c1{sfx}[{n}], tc{sfx}[{n}], h1{sfx}[{n}];",
                        f"  for (int k = 0; k < {n}; ++k) {{",
                        f"    gi{sfx}[k] = {_sig(f'a{sfx}[k]')}; gf{sfx}[k] = {_sig(f'a{sfx}[{n} + k]')};",
                        f"    gg{sfx}[k] = tanh(a{sfx}[{2 * n} + k]); go{sfx}[k] = {_sig(f'a{sfx}[{3 * n} + k]')};",
                        f"    c1{sfx}[k] = gf{sfx}[k] * {c}[k] + gi{sfx}[k] * gg{sfx}[k]; tc{sfx}[k] = tanh(c1{sfx}[k]);"
                        f" h1{sfx}[k] = go{sfx}[k] * tc{sfx}[k];", "  }"]
            return "\n".join(out)
        out = [f"  double gx{sfx}[{G}], gh{sfx}[{G}];",
               rows_c(G, [("z", z0, z_loops), ("y", lambda r: f"W[{o['BH']} + {r}]", [hidden])],
                     lambda r, v: f"gx{sfx}[{r}] = {v['z']}; gh{sfx}[{r}] = {v['y']};")]
        upd = (f"    const double rk = {_sig(f'(gx{sfx}[k] + gh{sfx}[k])')}, zk = {_sig(f'(gx{sfx}[{n} + k] + gh{sfx}[{n} + k])')};\n"
               f"    const double nk = tanh(gx{sfx}[{2 * n} + k] + rk * gh{sfx}[{2 * n} + k]);")
        if in_place:
            out += [f"  for (int k = 0; k < {n}; ++k) {{", upd, f"    {h}[k] = (1.0 - zk) * nk + zk * {h}[k];", "  }"]
        else:
            out += [f"  double rr{sfx}[{n}], zz{sfx}[{n}], nn{sfx}[{n}], h1{sfx}[{n}];",
                    f"  for (int k = 0; k < {n}; ++k) {{", upd,
                    f"    rr{sfx}[k] = rk; zz{sfx}[k] = zk; nn{sfx}[k] = nk; h1{sfx}[k] = (1.0 - zk) * nk + zk * {h}[k];", "  }"]
        return "\n".join(out)


class StepKernel:
    """The recursive step of a `RecurrentStep` (see the module docstring); its numbers go into `pk`."""

    def __init__(self, step: RecurrentStep, pk: Packer):
        self.step = step
        self.layout = state_layout(step.cells)
        self.nx = step.nx
        self.layers = _Layers(step.cells, step.u_norm.mean, step.u_norm.scale, pk, divide=False)
        self.head = _Head(step.head, step.nu_norm.mean, step.nu_norm.scale, pk, "H")

    def source(self, fun_name: str, jac_layout: tuple[int, int] | None = None) -> str:
        """C of fun_name(x, u, W) -> (x_next, J^T), CasADi ABI, dense.

        jac_layout (ld, x_row): write column i at J + i * ld with the tau rows at 0..1, the x rows from
        x_row on and zeros between, so a caller that embeds x in a larger state (the position step,
        x_pos = [pose; x]) gets its Jacobian columns in place instead of copying them."""
        cells, lay, nx, L = self.step.cells, self.layout, self.nx, len(self.step.cells)
        ld, xr = (nx + 2, 2) if jac_layout is None else (int(jac_layout[0]), int(jac_layout[1]))
        if xr < 2 or ld < xr + nx:
            raise ValueError(f"jac_layout (ld, x_row) = {jac_layout}: need x_row >= 2 and ld >= x_row + {nx}")
        fwd = []
        for l in range(L):
            d = lay[l]
            fwd.append(f"  const double* h{l} = x + {d['h']};" + (f" const double* c{l} = x + {d['c']};" if d["c"] else ""))
            inp = ["u[0]", "u[1]"] if l == 0 else f"h1_{l - 1}"
            fwd.append(self.layers.forward(l, inp, f"h{l}", f"c{l}" if d["c"] else None, f"_{l}"))
        top = f"h1_{L - 1}"
        fwd.append(self.head.forward(top, cells[-1].hidden, "nu1"))
        store = ["    xn[0] = nu1[0]; xn[1] = nu1[1]; xn[2] = nu1[2];"]
        for l, d in enumerate(lay):
            n = d["n"]
            cpart = f" xn[{d['c']} + k] = c1_{l}[k];" if d["c"] else ""
            store.append(f"    for (int k = 0; k < {n}; ++k) {{ xn[{d['h']} + k] = h1_{l}[k];{cpart} }}")
        chain, G0 = self.head.chain()
        jac = [chain]
        for l in range(L):
            jac.append(self._layer_rows(l, ld, xr))
        jac.append(self._head_rows(G0, ld, xr))
        body = f"""  const double* x = arg[0]; const double* u = arg[1]; const double* W = arg[2];
{nan_guard([(0, nx), (1, ld * nx)])}{chr(10).join(fwd)}
  if (res[0]) {{
    double* xn = res[0];
{chr(10).join(store)}
  }}
  if (res[1]) {{
    double* J = res[1];  /* column i (stride {ld}) = d x_next_i / d [u; (gap); nu; state] */
{chr(10).join(jac)}
  }}
  return 0;"""
        return casadi_abi_source(fun_name, body, [(nx, 1), (2, 1), (0, 0)], [(nx, 1), (ld, nx)])

    def _zero_other(self, l: int, row: str, xr: int) -> str:
        """Zero the columns of the higher layers' states in a row of layer l (it does not depend on them)."""
        return " ".join(f"for (int q = 0; q < {d['n']}; ++q) {row}[{xr + c0} + q] = 0.0;"
                        for d in self.layout[l + 1:] for c0 in (d["h"], d["c"]) if c0 is not None)

    def _layer_rows(self, l: int, ld: int, xr: int) -> str:
        cell, d, o = self.step.cells[l], self.layout[l], self.layers.offs[l]
        n, m = cell.hidden, cell.inputs
        ho, co = d["h"], d["c"]
        lstm = isinstance(cell, LstmCell)
        gap_rows = ["Jc", "Jh"] if lstm else ["Jh"]
        gap = "" if xr == 2 else " ".join(f"for (int g = 2; g < {xr}; ++g) {r}[g] = 0.0;" for r in gap_rows)
        WH, WI = o["WH"], o["WI"]
        if l == 0:
            zero_other = " ".join(self._zero_other(0, r, xr) for r in gap_rows)
            if lstm:
                return f"""    for (int k = 0; k < {n}; ++k) {{
      const double ci = gg_0[k] * gi_0[k] * (1.0 - gi_0[k]), cf = c0[k] * gf_0[k] * (1.0 - gf_0[k]), cg = gi_0[k] * (1.0 - gg_0[k] * gg_0[k]);
      const double co = tc_0[k] * go_0[k] * (1.0 - go_0[k]), hc = go_0[k] * (1.0 - tc_0[k] * tc_0[k]);
      double* Jc = J + ({co} + k) * {ld}; double* Jh = J + ({ho} + k) * {ld}; {gap}
      const double *wi = W + {WH} + k * {n}, *wf = W + {WH} + ({n} + k) * {n}, *wg = W + {WH} + ({2 * n} + k) * {n}, *wo = W + {WH} + ({3 * n} + k) * {n};
      const double* WU = W + {WI};
      for (int j = 0; j < 2; ++j) {{
        Jc[j] = ci * WU[2 * k + j] + cf * WU[2 * ({n} + k) + j] + cg * WU[2 * ({2 * n} + k) + j];
        Jh[j] = co * WU[2 * ({3 * n} + k) + j] + hc * Jc[j];
      }}
      Jc[{xr}] = Jc[{xr + 1}] = Jc[{xr + 2}] = 0.0; Jh[{xr}] = Jh[{xr + 1}] = Jh[{xr + 2}] = 0.0;
      for (int j = 0; j < {n}; ++j) {{
        double v = ci * wi[j] + cf * wf[j] + cg * wg[j];
        Jc[{xr + ho} + j] = v; Jh[{xr + ho} + j] = co * wo[j] + hc * v;
        Jc[{xr + co} + j] = 0.0; Jh[{xr + co} + j] = 0.0;
      }}
      Jc[{xr + co} + k] = gf_0[k]; Jh[{xr + co} + k] = hc * gf_0[k]; {zero_other}
    }}"""
            return f"""    for (int k = 0; k < {n}; ++k) {{
      const double rk = rr_0[k], zk = zz_0[k], nk = nn_0[k];
      const double ca = (1.0 - zk) * (1.0 - nk * nk), cr = ca * gh_0[{2 * n} + k] * rk * (1.0 - rk);
      const double cz = (h0[k] - nk) * zk * (1.0 - zk), cn = ca * rk;
      double* Jh = J + ({ho} + k) * {ld}; {gap}
      const double *wr = W + {WH} + k * {n}, *wz = W + {WH} + ({n} + k) * {n}, *wn = W + {WH} + ({2 * n} + k) * {n};
      const double* WU = W + {WI};
      for (int j = 0; j < 2; ++j) Jh[j] = ca * WU[2 * ({2 * n} + k) + j] + cr * WU[2 * k + j] + cz * WU[2 * ({n} + k) + j];
      Jh[{xr}] = Jh[{xr + 1}] = Jh[{xr + 2}] = 0.0;
      for (int j = 0; j < {n}; ++j) Jh[{xr + ho} + j] = cn * wn[j] + cr * wr[j] + cz * wz[j];
      Jh[{xr + ho} + k] += zk; {zero_other}
    }}"""
        # a higher layer: its input is the new h of layer l - 1, whose rows are already in J
        below = self.layout[l - 1]
        G = cell.gates * n
        # the columns the input rows can be nonzero in: u and the states of the layers up to l - 1
        segs = [(0, 2)] + [(xr + dd["h"], xr + dd["h"] + dd["n"]) for dd in self.layout[:l]] + \
               [(xr + dd["c"], xr + dd["c"] + dd["n"]) for dd in self.layout[:l] if dd["c"]]
        loops = lambda body: " ".join(f"for (int q = {a}; q < {b}; ++q) {{ {body} }}" for a, b in segs)  # noqa: E731
        dprod = (f"    double D{l}[{G} * {ld}];\n"
                 f"    for (int r = 0; r < {G}; ++r) {{ double* Dr = D{l} + r * {ld}; const double* wi = W + {WI} + r * {m};\n"
                 f"      {loops('Dr[q] = 0.0;')}\n"
                 f"      for (int j = 0; j < {m}; ++j) {{ const double a = wi[j]; const double* Jb = J + ({below['h']} + j) * {ld};"
                 f" {loops('Dr[q] += a * Jb[q];')} }} }}")
        rows_zero = " ".join(f"for (int q = 0; q < {ld}; ++q) {r}[q] = 0.0;" for r in gap_rows)
        if lstm:
            comb = loops(f"Jc[q] = ci * D{l}[k * {ld} + q] + cf * D{l}[({n} + k) * {ld} + q] + cg * D{l}[({2 * n} + k) * {ld} + q];")
            comb_h = " ".join(f"for (int q = {a}; q < {b}; ++q) Jh[q] = co * D{l}[({3 * n} + k) * {ld} + q] + hc * Jc[q];"
                              for a, b in segs)
            return f"""{dprod}
    for (int k = 0; k < {n}; ++k) {{
      const double ci = gg_{l}[k] * gi_{l}[k] * (1.0 - gi_{l}[k]), cf = c{l}[k] * gf_{l}[k] * (1.0 - gf_{l}[k]), cg = gi_{l}[k] * (1.0 - gg_{l}[k] * gg_{l}[k]);
      const double co = tc_{l}[k] * go_{l}[k] * (1.0 - go_{l}[k]), hc = go_{l}[k] * (1.0 - tc_{l}[k] * tc_{l}[k]);
      double* Jc = J + ({co} + k) * {ld}; double* Jh = J + ({ho} + k) * {ld}; {rows_zero}
      const double *wi = W + {WH} + k * {n}, *wf = W + {WH} + ({n} + k) * {n}, *wg = W + {WH} + ({2 * n} + k) * {n}, *wo = W + {WH} + ({3 * n} + k) * {n};
      {comb}
      for (int j = 0; j < {n}; ++j) Jc[{xr + ho} + j] = ci * wi[j] + cf * wf[j] + cg * wg[j];
      Jc[{xr + co} + k] = gf_{l}[k];
      {comb_h}
      for (int j = 0; j < {n}; ++j) Jh[{xr + ho} + j] = co * wo[j] + hc * Jc[{xr + ho} + j];
      Jh[{xr + co} + k] = hc * gf_{l}[k];
    }}"""
        comb = loops(f"Jh[q] = ca * D{l}[({2 * n} + k) * {ld} + q] + cr * D{l}[k * {ld} + q] + cz * D{l}[({n} + k) * {ld} + q];")
        return f"""{dprod}
    for (int k = 0; k < {n}; ++k) {{
      const double rk = rr_{l}[k], zk = zz_{l}[k], nk = nn_{l}[k];
      const double ca = (1.0 - zk) * (1.0 - nk * nk), cr = ca * gh_{l}[{2 * n} + k] * rk * (1.0 - rk);
      const double cz = (h{l}[k] - nk) * zk * (1.0 - zk), cn = ca * rk;
      double* Jh = J + ({ho} + k) * {ld}; {rows_zero}
      const double *wr = W + {WH} + k * {n}, *wz = W + {WH} + ({n} + k) * {n}, *wn = W + {WH} + ({2 * n} + k) * {n};
      {comb}
      for (int j = 0; j < {n}; ++j) Jh[{xr + ho} + j] = cn * wn[j] + cr * wr[j] + cz * wz[j];
      Jh[{xr + ho} + k] += zk;
    }}"""

    def _head_rows(self, G0: str, ld: int, xr: int) -> str:
        """The nu rows: G0 (3 x n_top) times the top layer's new-h rows, which are dense in u and in
        every state column but the top layer's own c (diagonal there)."""
        lay, nx = self.layout, self.nx
        top = lay[-1]
        n = top["n"]
        own_c = top["c"]
        segs, start = [], 3
        if own_c is None:
            segs = [(xr + 3, xr + nx)]
        else:
            if own_c > start:
                segs.append((xr + start, xr + own_c))
            if own_c + n < nx:
                segs.append((xr + own_c + n, xr + nx))
        dense = " ".join(f"for (int j = {a}; j < {b}; ++j) Jn[j] += g * Jh[j];" for a, b in segs)
        if len(segs) == 1 and own_c is not None and segs[0] == (xr + 3, xr + 3 + n):  # as written before
            dense = f"for (int j = 0; j < {n}; ++j) Jn[{xr + 3} + j] += g * Jh[{xr + 3} + j];"
        diag = f" Jn[{xr + own_c} + k] = g * Jh[{xr + own_c} + k];" if own_c is not None else ""
        return f"""    for (int r = 0; r < 3; ++r) {{
      double* Jn = J + r * {ld};
      for (int j = 0; j < {xr + nx}; ++j) Jn[j] = 0.0;
      for (int k = 0; k < {n}; ++k) {{
        const double g = {G0}[r * {n} + k]; const double* Jh = J + ({top['h']} + k) * {ld};
        Jn[0] += g * Jh[0]; Jn[1] += g * Jh[1];
        {dense}{diag}
      }}
    }}"""


class EncoderKernel:
    """The x0 map of a `RecurrentEncoder`: `int fun(nu_hist, tau_hist, x0, W)` with nu_hist (history, 3)
    and tau_hist (history, 2) row-major in physical units; input row t = (nu_t, tau_{t-1}); zero
    initial state; x0 = [nu_k; state] (`state_layout`)."""

    def __init__(self, enc: RecurrentEncoder, pk: Packer):
        self.enc = enc
        self.layout = state_layout(enc.cells)
        self.layers = _Layers(enc.cells, enc.in_norm.mean, enc.in_norm.scale, pk, divide=True)

    def source(self, fun_name: str) -> str:
        cells, lay, hh = self.enc.cells, self.layout, self.enc.history
        decl, steps, store = [], [], []
        for l, (cell, d) in enumerate(zip(cells, lay)):
            n = d["n"]
            decl.append(f"  double h{l}[{n}] = {{0}};" + (f" double c{l}[{n}] = {{0}};" if d["c"] else ""))
            inp = ["zi[0]", "zi[1]", "zi[2]", "vi[0]", "vi[1]"] if l == 0 else f"h{l - 1}"
            steps.append(self.layers.forward(l, inp, f"h{l}", f"c{l}" if d["c"] else None, f"_{l}", in_place=True))
            cpart = f" x0[{d['c']} + k] = c{l}[k];" if d["c"] else ""
            store.append(f"  for (int k = 0; k < {n}; ++k) {{ x0[{d['h']} + k] = h{l}[k];{cpart} }}")
        steps_c = "\n".join("  " + line for s in steps for line in s.splitlines())
        return f"""
/* encoder pass: x0 = [nu_k; state] (generated by usv_nmpc.codegen.kernels.EncoderKernel) */
#include <math.h>
int {fun_name}(const double* nu_hist, const double* tau_hist, double* x0, const double* W) {{
  if (!W) return 1;
{chr(10).join(decl)}
  for (int t = 0; t < {hh}; ++t) {{
    const double* zi = nu_hist + 3 * t; const double* vi = tau_hist + 2 * t;
{steps_c}
  }}
  x0[0] = nu_hist[3 * {hh - 1}]; x0[1] = nu_hist[3 * {hh - 1} + 1]; x0[2] = nu_hist[3 * {hh - 1} + 2];
{chr(10).join(store)}
  return 0;
}}
"""


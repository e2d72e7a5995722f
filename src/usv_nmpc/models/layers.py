"""A model's network declared as standard layers, for the code generation (`CodegenHooks`).

A model that describes its Transition with these typed layers gets generated C for it (codegen/
kernels.py): the recursive step and its Jacobian, the x0 map, the condensed horizon prediction
and its Jacobian. The numbers (weights, biases, normalizations) are data: the compiled solver is
the same for every network of one architecture and reads them from a block set at load time.

Conventions are PyTorch's (nn.Linear, nn.LSTM gates (i, f, g, o), nn.GRU gates (r, z, n)).
Everything here is plain NumPy; nothing imports codegen/ or control/.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTIVATIONS = ("identity", "tanh", "sigmoid", "relu")


def _f(a) -> np.ndarray:
    return np.asarray(a, dtype=float)


def _set(obj, **values) -> None:
    for k, v in values.items():
        object.__setattr__(obj, k, v)


@dataclass(frozen=True, eq=False)
class Dense:
    """y = activation(W x + b), W (m, n), b (m,): nn.Linear and the activation after it."""

    W: np.ndarray
    b: np.ndarray
    activation: str = "identity"

    def __post_init__(self):
        W, b = _f(self.W), _f(self.b).ravel()
        if W.ndim != 2 or b.shape != (W.shape[0],):
            raise ValueError(f"Dense layer: expected W (m, n) and b (m,), got {W.shape} and {b.shape}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"Dense layer: unsupported activation {self.activation!r}; expected one of {ACTIVATIONS}")
        _set(self, W=W, b=b)

    @property
    def sizes(self) -> tuple[int, int]:
        return int(self.W.shape[0]), int(self.W.shape[1])


@dataclass(frozen=True, eq=False)
class _Cell:
    W_ih: np.ndarray  # (G n, m)
    W_hh: np.ndarray  # (G n, n)
    b_ih: np.ndarray  # (G n,)
    b_hh: np.ndarray  # (G n,)

    gates = 0  # class constants, not fields
    kind = ""
    states = ()

    def __post_init__(self):
        W_ih, W_hh = _f(self.W_ih), _f(self.W_hh)
        b_ih, b_hh = _f(self.b_ih).ravel(), _f(self.b_hh).ravel()
        n = W_hh.shape[1] if W_hh.ndim == 2 else -1
        g = self.gates
        if W_ih.ndim != 2 or W_ih.shape[0] != g * n or W_hh.shape != (g * n, n) or b_ih.shape != (g * n,) \
                or b_hh.shape != (g * n,):
            raise ValueError(f"{self.kind} cell: expected W_ih ({g}n, m), W_hh ({g}n, n), b_ih and b_hh ({g}n,), got "
                             f"{W_ih.shape}, {W_hh.shape}, {b_ih.shape}, {b_hh.shape}")
        _set(self, W_ih=W_ih, W_hh=W_hh, b_ih=b_ih, b_hh=b_hh)

    @property
    def hidden(self) -> int:
        return int(self.W_hh.shape[1])

    @property
    def inputs(self) -> int:
        return int(self.W_ih.shape[1])


@dataclass(frozen=True, eq=False)
class LstmCell(_Cell):
    """One nn.LSTM layer: a = W_ih v + b_ih + W_hh h + b_hh split (i, f, g, o); c' = f c + i g, h' = o tanh(c')."""

    gates = 4
    kind = "LSTM"
    states = ("h", "c")


@dataclass(frozen=True, eq=False)
class GruCell(_Cell):
    """One nn.GRU layer: r, z = sigma(W_i v + b_i + W_h h + b_h) of their rows, n = tanh(W_in v + b_in +
    r (W_hn h + b_hn)), h' = (1 - z) n + z h."""

    gates = 3
    kind = "GRU"
    states = ("h",)


CELLS = (LstmCell, GruCell)


@dataclass(frozen=True, eq=False)
class Affine:
    """A normalization: z = (v - mean) / scale, and back v = z scale + mean (one entry per component)."""

    mean: np.ndarray
    scale: np.ndarray

    def __post_init__(self):
        mean, scale = _f(self.mean).ravel(), _f(self.scale).ravel()
        if mean.shape != scale.shape or not np.all(np.isfinite(scale)) or np.any(scale == 0):
            raise ValueError(f"Affine: mean and scale need equal lengths and a finite nonzero scale, got "
                             f"{mean.shape}, {scale.shape}")
        _set(self, mean=mean, scale=scale)

    @property
    def size(self) -> int:
        return int(self.mean.size)


def _check_stack(cells, first_inputs: int, what: str) -> tuple:
    cells = tuple(cells)
    if not cells or not all(isinstance(c, CELLS) for c in cells):
        raise ValueError(f"{what}: cells must be a non-empty sequence of LstmCell / GruCell")
    m = first_inputs
    for i, c in enumerate(cells):
        if c.inputs != m:
            raise ValueError(f"{what}: layer {i} takes {c.inputs} inputs, expected {m}")
        m = c.hidden
    return cells


def state_layout(cells) -> list[dict]:
    """Where each layer's state vectors sit in x = [nu (3); state]: the h of every layer (bottom to top),
    then the c of every LSTM layer. One dict per layer: {"h": offset, "c": offset or None, "n": size}."""
    out, off = [], 3
    for c in cells:
        out.append({"h": off, "c": None, "n": c.hidden})
        off += c.hidden
    for c, d in zip(cells, out):
        if "c" in c.states:
            d["c"] = off
            off += c.hidden
    return out


def state_size(cells) -> int:
    return sum(len(c.states) * c.hidden for c in cells)


@dataclass(frozen=True, eq=False)
class RecurrentStep:
    """x_next of a recursive Transition: x = [nu (3); state (`state_layout`)], u = tau (2).

    z = u_norm(u); layer 0 reads z, layer l the new h of layer l - 1; nu' = nu_norm^-1(head(h')) of the
    top layer's new h (head: Dense layers, the last one giving 3 outputs). nu itself feeds nothing."""

    cells: tuple
    head: tuple
    u_norm: Affine
    nu_norm: Affine

    def __post_init__(self):
        cells = _check_stack(self.cells, 2, "RecurrentStep")
        head = tuple(self.head)
        if not head or not all(isinstance(d, Dense) for d in head):
            raise ValueError("RecurrentStep: head must be a non-empty sequence of Dense layers")
        m = cells[-1].hidden
        for i, d in enumerate(head):
            if d.sizes[1] != m:
                raise ValueError(f"RecurrentStep: head layer {i} takes {d.sizes[1]} inputs, expected {m}")
            m = d.sizes[0]
        if m != 3:
            raise ValueError(f"RecurrentStep: the head must end in 3 outputs (u, v, r), got {m}")
        if self.u_norm.size != 2 or self.nu_norm.size != 3:
            raise ValueError("RecurrentStep: u_norm needs 2 entries (F_left, F_right), nu_norm 3 (u, v, r)")
        _set(self, cells=cells, head=head)

    @property
    def nx(self) -> int:
        return 3 + state_size(self.cells)


@dataclass(frozen=True, eq=False)
class RecurrentEncoder:
    """initial_state of a recursive Transition: the cells run from zero state over `history` rows
    (nu_t, tau_{t-1}) normalized by in_norm (5 entries: u, v, r, F_left, F_right); x0 = [nu_k; state]."""

    cells: tuple
    in_norm: Affine
    history: int

    def __post_init__(self):
        _set(self, cells=_check_stack(self.cells, 5, "RecurrentEncoder"))
        if self.in_norm.size != 5 or int(self.history) < 1:
            raise ValueError("RecurrentEncoder: in_norm needs 5 entries and history >= 1")
        _set(self, history=int(self.history))


@dataclass(frozen=True, eq=False)
class MultiStepNet:
    """nu_horizon(x, u) of a condensed Transition: z = in_norm([x; u]); f = layers(z);
    nu_horizon_j = (f_j + z[residual_j]) out_scale_j + out_mean_j (residual_j < 0 or None: no residual)."""

    layers: tuple
    in_norm: Affine
    out_norm: Affine
    n_x: int  # the first n_x inputs are x (the histories), the rest u (the plan)
    residual: tuple | None = None

    def __post_init__(self):
        layers = tuple(self.layers)
        if not layers or not all(isinstance(d, Dense) for d in layers):
            raise ValueError("MultiStepNet: layers must be a non-empty sequence of Dense layers")
        m = self.in_norm.size
        for i, d in enumerate(layers):
            if d.sizes[1] != m:
                raise ValueError(f"MultiStepNet: layer {i} takes {d.sizes[1]} inputs, expected {m}")
            m = d.sizes[0]
        if self.out_norm.size != m:
            raise ValueError(f"MultiStepNet: out_norm has {self.out_norm.size} entries for {m} outputs")
        if not 0 <= int(self.n_x) < self.in_norm.size:
            raise ValueError(f"MultiStepNet: n_x = {self.n_x} must be in [0, {self.in_norm.size})")
        res = None if self.residual is None else tuple(int(r) for r in self.residual)
        if res is not None and (len(res) != m or any(r >= self.in_norm.size for r in res)):
            raise ValueError(f"MultiStepNet: residual needs {m} input indices (< {self.in_norm.size}) or -1")
        _set(self, layers=layers, residual=res, n_x=int(self.n_x))

    @property
    def n_in(self) -> int:
        return self.in_norm.size

    @property
    def n_out(self) -> int:
        return self.out_norm.size


@dataclass(frozen=True, eq=False)
class Parametric:
    """x_next of a recursive Transition written with the model's parameters as an MX column: `x_next`
    is an expression in (Transition.x, Transition.u, symbol); `values` the parameters. The compiled
    solver then reads them as data (CasADi's code of x_next takes them as an input)."""

    symbol: object  # casadi.MX (n, 1)
    values: np.ndarray
    x_next: object

    def __post_init__(self):
        v = _f(self.values).ravel()
        if self.symbol.shape != (v.size, 1):
            raise ValueError(f"Parametric: symbol {self.symbol.shape} and {v.size} values differ")
        _set(self, values=v)


# ---- the single-layer LSTM of the Seq2Seq in its earlier form (still read by models/lstm_jacobian.py)


@dataclass(frozen=True, eq=False)
class LstmStep:
    """x_next as one 1-layer LSTM decoder step and its MLP head (PyTorch nn.LSTM / nn.Linear
    conventions, gates (i, f, g, o)), with the normalization of tau in and nu out. x = [nu; h; c], u = tau."""

    W_ih: np.ndarray  # (4n, 2)
    W_hh: np.ndarray  # (4n, n)
    b_ih: np.ndarray  # (4n,)
    b_hh: np.ndarray  # (4n,)
    head: tuple  # ((W1, b1), (W2, b2), ...) Linear layers, the activation between consecutive ones
    head_activation: str = "tanh"
    tau_mean: tuple = (0.0, 0.0)
    tau_scale: tuple = (1.0, 1.0)
    nu_mean: tuple = (0.0, 0.0, 0.0)
    nu_scale: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        _check_lstm(self, 2, "LSTM")

    @property
    def hidden(self) -> int:
        return int(self.W_hh.shape[1])

    def as_layers(self) -> RecurrentStep:
        L = len(self.head)
        head = tuple(Dense(W, b, self.head_activation if k < L - 1 else "identity") for k, (W, b) in enumerate(self.head))
        return RecurrentStep((LstmCell(self.W_ih, self.W_hh, self.b_ih, self.b_hh),), head,
                             Affine(self.tau_mean, self.tau_scale), Affine(self.nu_mean, self.nu_scale))


@dataclass(frozen=True, eq=False)
class LstmEncoder:
    """initial_state as one 1-layer LSTM encoder pass from zero state over `history` rows
    (nu_t, tau_{t-1}) normalized by (in_mean, in_scale), x0 = [nu_k; h; c] (eq. 3.16)."""

    W_ih: np.ndarray  # (4n, 5)
    W_hh: np.ndarray  # (4n, n)
    b_ih: np.ndarray
    b_hh: np.ndarray
    in_mean: tuple  # 5 values: (u, v, r, F_left, F_right)
    in_scale: tuple
    history: int  # rows of nu_hist and of tau_hist

    def __post_init__(self):
        _check_lstm(self, 5, "encoder")

    @property
    def hidden(self) -> int:
        return int(self.W_hh.shape[1])

    def as_layers(self) -> RecurrentEncoder:
        return RecurrentEncoder((LstmCell(self.W_ih, self.W_hh, self.b_ih, self.b_hh),),
                                Affine(self.in_mean, self.in_scale), self.history)


def _check_lstm(cell, n_in: int, what: str) -> None:
    """W_ih (4n, n_in) and W_hh (4n, n) as float arrays, or a ValueError naming the shapes."""
    W_ih, W_hh = _f(cell.W_ih), _f(cell.W_hh)
    n = W_hh.shape[1] if W_hh.ndim == 2 else -1
    if W_ih.shape != (4 * n, n_in) or W_hh.shape != (4 * n, n):
        raise ValueError(f"{what} weights: expected W_ih (4n, {n_in}) and W_hh (4n, n), got {W_ih.shape}, {W_hh.shape}")
    _set(cell, W_ih=W_ih, W_hh=W_hh)

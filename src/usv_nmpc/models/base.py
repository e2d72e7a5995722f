"""The one predictor interface the experiments and the NMPC consume.

Every model (Fossen, MS-MLP, Seq2Seq, or a fourth of yours) is a `Predictor`: it is fitted on a
dataset, predicts an H-step velocity trajectory in physical units from histories and planned
thrusts, saves and loads itself as a folder, and hands the controller a CasADi `Transition`.
The controller never asks which model it holds; it reads `Transition.structure`.

To add a model: subclass `Predictor` in this folder, decorate it with `@register`, import it in
`models/__init__.py`. The CLI and the pipeline list models from the registry.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar, Literal

import numpy as np

from ..utils.io import read_json
from .registry import ModelInfo, available_models, predictor_class, register  # noqa: F401

ARTIFACT_META = "model.json"  # every saved model folder has this file, with at least {"model": name}


def read_model_meta(path: str | Path, expected: str | None = None) -> tuple[Path, dict]:
    """A model folder's model.json as (file, dict); `expected` is the model name a loader reads."""
    meta_file = Path(path) / ARTIFACT_META
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path}: not a model folder (no {ARTIFACT_META})")
    meta = read_json(meta_file, "model metadata")
    if not isinstance(meta, dict) or "model" not in meta:
        raise ValueError(f"{meta_file}: corrupt model metadata (no 'model' field)")
    if expected is not None and meta["model"] != expected:
        raise ValueError(f"{meta_file}: model is {meta['model']!r}, expected '{expected}'")
    return meta_file, meta


def load_predictor(path: str | Path) -> "Predictor":
    """Load any saved model folder; the folder's model.json says which class reads it."""
    _, meta = read_model_meta(path)
    return predictor_class(meta["model"]).load(Path(path))


@dataclass(frozen=True, eq=False)
class LstmStep:
    """x_next as one 1-layer LSTM decoder step and its MLP head (PyTorch nn.LSTM / nn.Linear
    conventions, gates (i, f, g, o)), with the normalization of tau in and nu out: what
    codegen/lstm.py needs to write the step and its Jacobian as C. x = [nu; h; c], u = tau."""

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


def _check_lstm(cell, n_in: int, what: str) -> None:
    """W_ih (4n, n_in) and W_hh (4n, n) as float arrays, or a ValueError naming the shapes."""
    W_ih, W_hh = np.asarray(cell.W_ih, float), np.asarray(cell.W_hh, float)
    n = W_hh.shape[1] if W_hh.ndim == 2 else -1
    if W_ih.shape != (4 * n, n_in) or W_hh.shape != (4 * n, n):
        raise ValueError(f"{what} weights: expected W_ih (4n, {n_in}) and W_hh (4n, n), got {W_ih.shape}, {W_hh.shape}")
    object.__setattr__(cell, "W_ih", W_ih)
    object.__setattr__(cell, "W_hh", W_hh)


@dataclass(frozen=True, eq=False)
class CodegenHooks:
    """What a model offers the code generation beyond its MX expressions (all optional: a model
    without hooks goes through CasADi's AD and code generation, and just works).

    jacobian: MX d x_next / d [x; u] (nx x (nx + nu)) in the Transition's own symbols, compiled
        instead of CasADi's AD of x_next (e.g. the analytic LSTM-cell Jacobian).
    lstm_step / lstm_encoder: x_next / initial_state in a form codegen writes as hand-written C
        (the per-stage dynamics call and the preparation's x0)."""

    jacobian: object | None = None
    lstm_step: LstmStep | None = None
    lstm_encoder: LstmEncoder | None = None


@dataclass
class Transition:
    """A predictor written in CasADi MX for an OCP, with physical units in and out.

    structure "recursive": x[k+1] = x_next(x[k], u[k]) with u = (F_left, F_right); the velocity
        inside x is nu(x). The OCP has H stages.
    structure "condensed": one stage whose decision u is the whole thrust plan in R^{2H}
        (tau_k, ..., tau_{k+H-1} stacked); nu_horizon(x, u) in R^{3H} is nu_{k+1} ... nu_{k+H}.
        x holds the histories and stays constant (x_next = x).
    initial_state maps the measured histories to x0 in the preparation step (for the Seq2Seq this
        is the encoder pass); it takes nu_hist (vel_history, 3) ending at nu_k and tau_hist
        (thrust_history, 2) = tau_{k-n} ... tau_{k-1}.
    hooks: optional code-generation hooks (`CodegenHooks`), read by codegen/ only.
    """

    structure: Literal["recursive", "condensed"]
    x: object  # casadi.MX column
    u: object  # casadi.MX column
    x_next: object  # casadi.MX expression
    nu: object  # casadi.MX (3,) velocity part of x (recursive); for condensed, nu_k from the history
    initial_state: Callable[[np.ndarray, np.ndarray], np.ndarray]
    nu_horizon: object | None = None  # casadi.MX (3H,), condensed only
    horizon: int | None = None  # condensed only: the H the model was trained for
    name: str = "model"
    hooks: CodegenHooks = field(default_factory=CodegenHooks)


class Predictor(ABC):
    """Base class; see the module docstring."""

    name: ClassVar[str] = ""
    info: ClassVar[ModelInfo]  # label, colour, training defaults: what the study reads (models/registry.py)
    vel_history: int = 1  # velocity samples needed, ending at nu_k
    thrust_history: int = 0  # past thrusts needed, tau_{k-n} ... tau_{k-1}
    trained_horizon: int | None = None  # fixed horizon of a multi-step model; None: any horizon

    @abstractmethod
    def fit(self, train, val=None, **kwargs) -> "Predictor":
        """Identify from a `Dataset` (and a validation `Dataset` for model selection)."""

    @abstractmethod
    def predict(self, nu_hist: np.ndarray, tau_hist: np.ndarray, tau_future: np.ndarray) -> np.ndarray:
        """(B, vel_history, 3), (B, thrust_history, 2), (B, H, 2) -> (B, H, 3): nu_{k+1..k+H}."""

    @abstractmethod
    def save(self, path: str | Path) -> Path:
        """Write the model as a folder, atomically, with ARTIFACT_META describing it."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | Path) -> "Predictor":
        """Read a folder written by `save`; anything missing or inconsistent is an error."""

    @abstractmethod
    def transition(self, horizon: int) -> Transition:
        """The CasADi form of this model for an OCP of the given horizon."""

    @classmethod
    def estimate_train_seconds(cls, horizon: int, layers: int, width: int, epochs: int) -> float:
        """Rough single-thread training time of one job; only orders jobs and weighs progress bars."""
        return 1.0

    def artifact_hash(self) -> str:
        """Identity of the model (weights and settings) for solver caches."""
        raise NotImplementedError

    def check_horizon(self, horizon: int) -> None:
        if self.trained_horizon is not None and horizon != self.trained_horizon:
            raise ValueError(f"{self.name} was trained for H = {self.trained_horizon}, asked for H = {horizon}")

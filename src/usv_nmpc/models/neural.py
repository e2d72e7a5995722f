"""The base of the learned predictors: fit (validation split, noise), predict, artifacts.

Training (thesis 3.2.3, 4.4.2): the windows and tensors come from models/neural_data.py, the
loop with its best-validation checkpoint from models/training.py.

Validation: the `val` Dataset's windows; without one, the last 20 % of each training record's
rows (windows are built separately on both parts, so no validation target is seen in training).

Noise-trained variants (4.5.3, "training data augmented with the same type of noise"): with
noise_std > 0, zero-mean Gaussian noise with that standard deviation [physical units] is added
to the velocity history inputs of every training window, the targets staying clean: the network
learns to predict the true motion from noisy measurements, which is what the controller asks of
it. noise_on_targets=True instead adds one draw to the velocity record before windowing, so
inputs and targets carry the same noise, as if the boat had been measured with noise (it trains
a much worse model: docs/models-notes.md). The draws are fixed by the seed (not redrawn per
epoch); validation data stay clean.

Artifacts: a folder with weights.pt (a float32 state_dict, read with weights_only=True) and
model.json (name, config, architecture, normalization, training summary, data hashes), plus
training_history.csv (per-epoch losses, informative only). Everything is checked on load.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
from abc import abstractmethod
from dataclasses import asdict, fields
from pathlib import Path
from typing import Callable, ClassVar

import numpy as np

from .. import __version__
from ..data.dataset import excitation_report, records_label
from ..data.normalization import Normalization
from ..utils.io import atomic_directory, atomic_write_json, atomic_write_text, dumps_json, read_json
from .base import ARTIFACT_META, Predictor
from .boat import BoatRecord, boat_from_data, check_data_boat
from .neural_data import as_datasets, build_windows, datasets_hash, window_tensors
from .training import resolve_threads, torch_settings, train_network

WEIGHTS_FILE = "weights.pt"
HISTORY_FILE = "training_history.csv"
ARTIFACT_VERSION = 1  # format of the model folder; bump when model.json changes incompatibly
VAL_HOLDOUT = 0.2  # fraction of training rows held out when no validation set is given
MIN_LR_STEP = 10  # [epochs] shortest learning-rate halving period of a compressed schedule (schedule_for)


class ArtifactError(ValueError):
    """A model folder that cannot be used; the message names the file and what is wrong."""


class NeuralPredictor(Predictor):
    """Shared fit / predict / save / load for the torch predictors (MS-MLP, Seq2Seq LSTM and GRU).

    A subclass gives `config_cls`, `architecture()` (a JSON dict that fully determines the torch
    module) and `build_net(architecture)`; its module maps normalized (nu_hist, tau_hist,
    tau_future) of shapes (B, Hv, 3), (B, Hu, 2), (B, H, 2) to the normalized nu_hat (B, H, 3).
    """

    config_cls: ClassVar[type]

    def __init__(self, config=None, *, normalization: Normalization | None = None, **overrides):
        if config is None:
            config = self.config_cls(**overrides)
        elif overrides:
            config = self.config_cls(**{**asdict(config), **overrides})
        if not isinstance(config, self.config_cls):
            raise TypeError(f"{type(self).__name__} needs a {self.config_cls.__name__}, got {type(config).__name__}")
        self.config = config
        self.normalization = normalization or Normalization()  # Table 4.4 (4.4.1)
        self._normalization_given = normalization is not None  # else fit() takes the boat's (models/boat.py)
        self.boat: BoatRecord | None = None  # the boat of the training data (model.json "boat")
        self.net = None  # float32 torch module once fitted or loaded
        self._net64 = None  # float64 copy used by predict()
        self.training: dict = {}
        self.history: list[tuple[int, float, float, float]] = []
        self.train_hash: str | None = None
        self.val_hash: str | None = None

    # --- subclass hooks
    @abstractmethod
    def architecture(self) -> dict: ...

    @staticmethod
    @abstractmethod
    def build_net(architecture: dict): ...

    @classmethod
    def schedule_for(cls, epochs: int | None) -> dict:
        """{"epochs", "lr_step_epochs"}: the default learning-rate schedule compressed to `epochs`.

        The thesis set-up halves the step every 100 (MS-MLP) / 200 (Seq2Seq) of 1000 / 2000
        epochs; a shorter run keeps the same number of halvings, so it still ends at a small step,
        but never halves more often than every MIN_LR_STEP epochs (a 20-epoch smoke run keeps
        its step). None -> {} (the defaults).
        """
        if epochs is None:
            return {}
        defaults = cls.config_cls()
        epochs = max(1, int(epochs))
        step = max(min(MIN_LR_STEP, defaults.lr_step_epochs),
                   int(round(defaults.lr_step_epochs * epochs / defaults.epochs)))
        return {"epochs": epochs, "lr_step_epochs": step}

    @property
    def horizon(self) -> int:
        """The horizon the network is (or will be) trained for."""
        return int(self.config.horizon)

    # --- fit
    def fit(self, train, val=None, *, progress: bool = True,
            callback: Callable[[int, float, float], object] | None = None) -> "NeuralPredictor":
        """Train on a Dataset (or list of records); `val` selects the checkpoint (default: last 20 % of train)."""
        cfg = self.config
        trains = as_datasets(train)
        excitation = excitation_report(trains)  # a set without excitation cannot teach a model: refuse it
        excitation.raise_if_errors(records_label(trains, f"{self.name} training set"))
        boat = boat_from_data(trains)
        train_hash = datasets_hash(trains)
        if val is None:
            train_rec, val_rec = [], []
            for ds in trains:
                split = int(round(len(ds) * (1.0 - VAL_HOLDOUT)))
                train_rec.append((ds.nu[:split], ds.tau[:split]))
                val_rec.append((ds.nu[split:], ds.tau[split:]))
            val_hash, validation = None, f"holdout: last {VAL_HOLDOUT:.0%} of the training rows"
        else:
            vals = as_datasets(val)
            train_rec = [(ds.nu, ds.tau) for ds in trains]
            val_rec = [(ds.nu, ds.tau) for ds in vals]
            val_hash, validation = datasets_hash(vals), "given"
            for ds in vals:
                check_data_boat(boat, ds, "the validation set", self.name)
        self.boat = boat
        if not self._normalization_given:  # the boat's declared ranges, or its data's with a margin
            self.normalization = boat.normalization()
        rng = np.random.default_rng(cfg.seed)
        if cfg.noise_std > 0 and cfg.noise_on_targets:  # as if measured with noise: inputs and targets
            train_rec = [(nu + rng.normal(0.0, cfg.noise_std, nu.shape), tau) for nu, tau in train_rec]
        args = (self.vel_history, self.thrust_history, self.horizon)
        w_train = build_windows(train_rec, *args, what="training")
        if cfg.noise_std > 0 and not cfg.noise_on_targets:  # 4.5.3 augmentation: noisy inputs, clean targets
            w_train = dataclasses.replace(
                w_train, nu_hist=w_train.nu_hist + rng.normal(0.0, cfg.noise_std, w_train.nu_hist.shape))
        w_val = build_windows(val_rec, *args, what="validation")
        x_tr, y_tr = window_tensors(w_train, self.normalization)
        x_va, y_va = window_tensors(w_val, self.normalization)

        import torch

        with torch_settings(cfg.torch_threads):
            torch.manual_seed(cfg.seed)
            net = self.build_net(self.architecture())
            result = train_network(
                net, x_tr, y_tr, x_va, y_va, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr,
                lr_step_epochs=cfg.lr_step_epochs, lr_gamma=cfg.lr_gamma, grad_clip=cfg.grad_clip,
                seed=cfg.seed, progress=progress, callback=callback, desc=f"{self.name} H={self.horizon}")
        self._set_net(net)
        self.history = result.history
        self.training = {**result.summary(), "n_train_windows": len(w_train), "n_val_windows": len(w_val),
                         "validation": validation, "torch_threads": resolve_threads(cfg.torch_threads),
                         "excitation_warnings": list(excitation.warnings)}
        self.train_hash, self.val_hash = train_hash, val_hash
        return self

    def _set_net(self, net) -> None:
        net.eval()
        self.net = net
        self._net64 = None
        self._on_new_weights()

    def _on_new_weights(self) -> None:
        """Subclasses drop caches derived from the weights (NumPy encoders, CasADi functions)."""

    def _require_net(self):
        if self.net is None:
            raise RuntimeError(f"{self.name}: the model is not trained; call fit() or load() first")
        return self.net

    def net64(self):
        """A float64 copy of the network (predictions and export checks in double precision)."""
        import copy

        if self._net64 is None:
            self._net64 = copy.deepcopy(self._require_net()).double().eval()
        return self._net64

    def numpy_weights(self) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().double().numpy().copy() for k, v in self._require_net().state_dict().items()}

    # --- predict
    def _check_inputs(self, nu_hist, tau_hist, tau_future):
        nu_hist = np.asarray(nu_hist, dtype=float)
        tau_hist = np.asarray(tau_hist, dtype=float)
        tau_future = np.asarray(tau_future, dtype=float)
        for name, a, d in (("nu_hist", nu_hist, 3), ("tau_hist", tau_hist, 2), ("tau_future", tau_future, 2)):
            if a.ndim != 3 or a.shape[2] != d:
                raise ValueError(f"{self.name}.predict: {name} must have shape (B, steps, {d}), got {a.shape}")
        if not (len(nu_hist) == len(tau_hist) == len(tau_future)):
            raise ValueError(f"{self.name}.predict: batch sizes differ: nu_hist {len(nu_hist)}, "
                             f"tau_hist {len(tau_hist)}, tau_future {len(tau_future)}")
        if nu_hist.shape[1] < self.vel_history:
            raise ValueError(f"{self.name}.predict: needs {self.vel_history} velocity samples, got {nu_hist.shape[1]}")
        if tau_hist.shape[1] < self.thrust_history:
            raise ValueError(f"{self.name}.predict: needs {self.thrust_history} past thrusts, got {tau_hist.shape[1]}")
        if tau_future.shape[1] < 1:
            raise ValueError(f"{self.name}.predict: tau_future has no steps")
        self.check_horizon(tau_future.shape[1])
        # longer histories are accepted: the most recent samples are used
        nu_hist = nu_hist[:, nu_hist.shape[1] - self.vel_history:]
        tau_hist = tau_hist[:, tau_hist.shape[1] - self.thrust_history:]
        return nu_hist, tau_hist, tau_future

    def predict(self, nu_hist, tau_hist, tau_future) -> np.ndarray:
        """(B, Hv, 3), (B, Hu, 2), (B, H, 2) in physical units -> nu_{k+1..k+H} (B, H, 3), float64."""
        import torch

        nu_hist, tau_hist, tau_future = self._check_inputs(nu_hist, tau_hist, tau_future)
        norm = self.normalization
        net = self.net64()
        with torch.no_grad():
            out = net(torch.from_numpy(norm.nu.normalize(nu_hist)), torch.from_numpy(norm.tau.normalize(tau_hist)),
                      torch.from_numpy(norm.tau.normalize(tau_future))).numpy()
        return norm.nu.denormalize(out)

    # --- artifacts
    def _meta(self) -> dict:
        return {
            "model": self.name,
            "config": asdict(self.config),
            "architecture": self.architecture(),
            "horizon": self.horizon,
            "vel_history": self.vel_history,
            "thrust_history": self.thrust_history,
            "normalization": self.normalization.to_dict(),
            "boat": None if self.boat is None else self.boat.to_dict(),
            "normalization_source": ("given" if self._normalization_given or self.boat is None
                                     else self.boat.normalization_note()),
            "training": self.training,
            "seed": self.config.seed,
            "train_hash": self.train_hash,
            "val_hash": self.val_hash,
            "version": ARTIFACT_VERSION,
            "package_version": __version__,
        }

    def save(self, path: str | Path) -> Path:
        import torch

        net = self._require_net()
        state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
        path = Path(path)
        with atomic_directory(path) as stage:
            torch.save(state, stage / WEIGHTS_FILE)
            buf = io.StringIO()
            writer = csv.writer(buf, lineterminator="\n")
            writer.writerow(["epoch", "train_loss", "val_loss", "lr"])
            writer.writerows((e, f"{a:.9g}", f"{b:.9g}", f"{c:.6g}") for e, a, b, c in self.history)
            atomic_write_text(stage / HISTORY_FILE, buf.getvalue())
            atomic_write_json(stage / ARTIFACT_META, self._meta())
        return path

    @classmethod
    def load(cls, path: str | Path, expect_train_hash: str | None = None) -> "NeuralPredictor":
        import torch

        path = Path(path)
        if not path.is_dir():
            raise FileNotFoundError(f"{path}: no such model folder")
        meta_file, weights_file = path / ARTIFACT_META, path / WEIGHTS_FILE
        for f in (meta_file, weights_file):
            if not f.is_file():
                raise FileNotFoundError(f"{f}: missing; {path} is not a complete {cls.name} model folder")
        meta = read_json(meta_file, "model metadata", ArtifactError)
        if not isinstance(meta, dict):
            raise ArtifactError(f"{meta_file}: expected a JSON object, got {type(meta).__name__}")
        if meta.get("model") != cls.name:
            raise ArtifactError(f"{meta_file}: holds model '{meta.get('model')}', expected '{cls.name}'")
        missing = [k for k in ("config", "architecture", "normalization") if not meta.get(k)]
        if missing:
            raise ArtifactError(f"{meta_file}: missing field(s) {missing}")
        if meta.get("version") != ARTIFACT_VERSION:
            raise ArtifactError(f"{meta_file}: artifact version {meta.get('version')}, this package reads "
                                f"version {ARTIFACT_VERSION}; retrain or convert the model")
        names = {f.name for f in fields(cls.config_cls)}
        unknown = sorted(set(meta["config"]) - names)
        if unknown:
            raise ArtifactError(f"{meta_file}: unknown config field(s) {unknown} for {cls.config_cls.__name__}")
        try:
            config = cls.config_cls(**meta["config"])
        except (TypeError, ValueError) as exc:
            raise ArtifactError(f"{meta_file}: invalid config ({exc})") from None
        try:
            norm = Normalization.from_dict(meta["normalization"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"{meta_file}: invalid normalization ({type(exc).__name__}: {exc})") from None
        model = cls(config, normalization=norm)
        arch = meta["architecture"]
        if arch != model.architecture():
            raise ArtifactError(f"{meta_file}: architecture {arch} does not follow from its config "
                                f"(expected {model.architecture()})")
        net = cls.build_net(arch)
        try:
            state = torch.load(weights_file, map_location="cpu", weights_only=True)
        except Exception as exc:  # truncated zip, pickle error, ...: all mean "unreadable"
            raise ArtifactError(f"{weights_file}: cannot be read as a torch state_dict, the file is truncated "
                                f"or corrupt ({type(exc).__name__}: {exc})") from None
        if not isinstance(state, dict):
            raise ArtifactError(f"{weights_file}: expected a state_dict, found {type(state).__name__}")
        expected = net.state_dict()
        lost, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
        if lost or extra:
            raise ArtifactError(f"{weights_file}: tensors do not match the architecture in {meta_file}: "
                                f"missing {lost}, unexpected {extra}")
        for k, ref in expected.items():
            got = state[k]
            if not isinstance(got, torch.Tensor) or tuple(got.shape) != tuple(ref.shape):
                shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
                raise ArtifactError(f"{weights_file}: tensor '{k}' has shape {shape}, the architecture in "
                                    f"{meta_file} needs {tuple(ref.shape)}")
            if not torch.isfinite(got).all():
                raise ArtifactError(f"{weights_file}: tensor '{k}' contains non-finite values")
        net.load_state_dict({k: v.to(ref.dtype) for k, v, ref in ((k, state[k], expected[k]) for k in expected)})
        if expect_train_hash is not None and meta.get("train_hash") != expect_train_hash:
            raise ArtifactError(f"{meta_file}: model was trained on dataset {meta.get('train_hash')}, "
                                f"expected {expect_train_hash}; retrain on the current data")
        model._set_net(net)
        model.training = meta.get("training") or {}
        model.boat = BoatRecord.from_dict(meta["boat"], str(meta_file)) if meta.get("boat") else None
        model.train_hash, model.val_hash = meta.get("train_hash"), meta.get("val_hash")
        model.path = path
        return model

    def artifact_hash(self) -> str:
        """sha256 over name, architecture, normalization (canonical JSON) and the raw weight bytes.

        The tensor bytes are hashed rather than the weights.pt file, so the hash is the same before
        and after save/load and does not depend on torch's zip layout.
        """
        net = self._require_net()
        h = hashlib.sha256()
        h.update(dumps_json({"model": self.name, "architecture": self.architecture(),
                             "normalization": self.normalization.to_dict()}).encode())
        for k, v in sorted(net.state_dict().items()):
            a = v.detach().cpu().contiguous().numpy()
            h.update(f"{k}:{a.dtype}:{a.shape}".encode())
            h.update(a.tobytes())
        return h.hexdigest()


def check_training_fields(cfg) -> None:
    """Validation shared by both configs (clear messages for sweeps with bad values)."""
    for name in ("horizon", "layers", "width", "epochs", "batch_size", "lr_step_epochs"):
        v = getattr(cfg, name)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{type(cfg).__name__}.{name} must be an integer >= 1, got {v!r}")
    if not (cfg.lr > 0):
        raise ValueError(f"{type(cfg).__name__}.lr must be > 0, got {cfg.lr}")
    if not (0 < cfg.lr_gamma <= 1):
        raise ValueError(f"{type(cfg).__name__}.lr_gamma must be in (0, 1], got {cfg.lr_gamma}")
    if cfg.noise_std < 0:
        raise ValueError(f"{type(cfg).__name__}.noise_std must be >= 0, got {cfg.noise_std}")
    if cfg.grad_clip is not None and not cfg.grad_clip > 0:
        raise ValueError(f"{type(cfg).__name__}.grad_clip must be > 0 or None, got {cfg.grad_clip}")
    if cfg.torch_threads is not None:
        resolve_threads(cfg.torch_threads)

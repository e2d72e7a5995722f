"""MSE(H) of eq. (4.7) on the validation set, every model on the same windows (thesis 4.4.3).

The windows are built with the longest histories any of the competing models needs; each model
gets its own history sliced from their end. A reference model (the plant's own equations) that
needs longer thrust histories gets them from the record, with zero thrust before its first row
(the plant is at rest with nothing commanded before a record starts), so it is scored on the
same windows and adding it changes no other model's numbers. Besides MSE(H), the per-step RMSE of each state gives the
growth curves of Figs. 4.8/4.10/4.12. A horizon-free model is rolled out by its own `predict`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..config import NU_NAMES
from ..data.windows import Windows, make_windows
from ..models.base import Predictor
from ..models.metrics import horizon_mse


@dataclass
class HorizonEvaluation:
    """All models at one horizon, on one set of windows."""

    horizon: int
    windows: Windows  # built with the longest histories among the models
    predictions: dict[str, np.ndarray]  # name -> (N, H, 3) physical units
    mse: dict[str, float]  # name -> MSE(H), eq. (4.7)
    rmse_per_step: dict[str, np.ndarray]  # name -> (H, 3) RMSE of u, v, r at step j = 1..H
    vel_history: int = 1
    thrust_history: int = 0

    @property
    def n_windows(self) -> int:
        return len(self.windows)

    def to_dict(self) -> dict:
        return {"horizon": self.horizon, "windows": self.n_windows, "mse": dict(self.mse),
                "vel_history": self.vel_history, "thrust_history": self.thrust_history,
                "rmse_per_step": {n: {s: r[:, i].tolist() for i, s in enumerate(NU_NAMES)}
                                  for n, r in self.rmse_per_step.items()}}


def _sizing(models: Mapping[str, Predictor]) -> list[Predictor]:
    """The models whose histories size the windows: the competitors (all of them if only references)."""
    from ..models.registry import is_reference

    comp = [m for n, m in models.items() if not is_reference(getattr(m, "name", n))]
    return comp or list(models.values())


def common_windows(models: Mapping[str, Predictor], ds, horizon: int) -> Windows:
    """Windows of `ds` that every competing model can be evaluated on (longest velocity and thrust history)."""
    if not models:
        raise ValueError("no models to evaluate")
    sizing = _sizing(models)
    hv = max(int(m.vel_history) for m in sizing)
    hu = max(int(m.thrust_history) for m in sizing)
    try:
        return make_windows(ds.nu, ds.tau, hv, hu, int(horizon))
    except ValueError as exc:
        where = f"{ds.path}: " if getattr(ds, "path", None) else ""
        raise ValueError(f"{where}validation data too short for H = {horizon}: {exc}") from None


def model_inputs(model: Predictor, w: Windows, ds=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's own history lengths, sliced from the end of the common windows; a longer thrust
    history from the record `ds` (zero thrust before its first row)."""
    hv, hu = int(model.vel_history), int(model.thrust_history)
    if hu > w.tau_hist.shape[1] and ds is not None and hv <= w.nu_hist.shape[1]:
        tau = np.vstack([np.zeros((hu, 2)), np.asarray(ds.tau, float)])
        idx = w.anchor[:, None] + np.arange(hu)[None, :]  # rows k-hu .. k-1 of the record, shifted by hu
        return w.nu_hist[:, w.nu_hist.shape[1] - hv:], tau[idx], w.tau_future
    if hv > w.nu_hist.shape[1] or hu > w.tau_hist.shape[1]:
        raise ValueError(f"{model.name} needs histories ({hv}, {hu}) but the windows hold "
                         f"({w.nu_hist.shape[1]}, {w.tau_hist.shape[1]})")
    nu_hist = w.nu_hist[:, w.nu_hist.shape[1] - hv:]
    tau_hist = w.tau_hist[:, w.tau_hist.shape[1] - hu:]
    return nu_hist, tau_hist, w.tau_future


def predict_windows(model: Predictor, w: Windows, name: str | None = None, batch: int = 4096,
                    ds=None) -> np.ndarray:
    """(N, H, 3) predictions of `model` on the windows, in batches; checks shape and finiteness."""
    name = name or model.name
    nu_hist, tau_hist, tau_future = model_inputs(model, w, ds)
    out = []
    for s in range(0, len(w), batch):
        out.append(np.asarray(model.predict(nu_hist[s:s + batch], tau_hist[s:s + batch], tau_future[s:s + batch]),
                              dtype=float))
    pred = np.concatenate(out, axis=0) if out else np.zeros(w.target.shape)
    if pred.shape != w.target.shape:
        raise ValueError(f"model '{name}' predicted shape {pred.shape}, expected {w.target.shape}")
    if not np.all(np.isfinite(pred)):
        raise ValueError(f"model '{name}' predicted non-finite velocities on the validation windows")
    return pred


def evaluate_horizon(models: Mapping[str, Predictor], val, horizon: int) -> HorizonEvaluation:
    """MSE(H) (eq. 4.7) and per-step RMSE of every model on the same validation windows."""
    horizon = int(horizon)
    for name, m in models.items():
        if m.trained_horizon is not None and int(m.trained_horizon) != horizon:
            raise ValueError(f"model '{name}' was trained for H = {m.trained_horizon}, "
                             f"cannot evaluate at H = {horizon}")
    w = common_windows(models, val, horizon)
    preds, mse, rmse = {}, {}, {}
    for name, m in models.items():
        p = predict_windows(m, w, name, ds=val)
        preds[name] = p
        mse[name] = horizon_mse(p, w.target)
        rmse[name] = np.sqrt(np.mean((p - w.target) ** 2, axis=0))  # (H, 3)
    return HorizonEvaluation(horizon, w, preds, mse, rmse, w.nu_hist.shape[1], w.tau_hist.shape[1])


def noisy_input_mse(models: Mapping[str, Predictor], val, horizon: int, noise_std: float,
                    seed: int = 0) -> dict[str, float]:
    """MSE(H) with Gaussian noise of `noise_std` on every measured velocity of the histories, clean targets.

    What a controller's predictor meets in a noisy closed loop (thesis 4.5.3): one seeded draw,
    the same noisy windows for every model.
    """
    w = common_windows(models, val, int(horizon))
    if noise_std > 0:
        rng = np.random.default_rng(seed)
        w = Windows(w.nu_hist + rng.normal(0.0, float(noise_std), w.nu_hist.shape), w.tau_hist, w.tau_future,
                    w.target, w.anchor)
    return {name: float(horizon_mse(predict_windows(m, w, name, ds=val), w.target)) for name, m in models.items()}


def model_horizon(model: Predictor) -> int | None:
    """The horizon a model was trained for (None: a one-step model, good at any horizon).

    A Seq2Seq can roll out any horizon (trained_horizon None) but was trained for one
    (its `horizon`); it is compared at that one, as in Table 4.5.
    """
    if model.trained_horizon is not None:
        return int(model.trained_horizon)
    h = getattr(model, "horizon", None)
    return None if h is None else int(h)


def evaluate_models(models: Mapping[str, Predictor], val, horizons: Iterable[int]) -> dict[str, dict[str, float]]:
    """{"H": {name: MSE(H)}} on the validation set; a model trained for one horizon appears only
    at that horizon (`model_horizon`), a one-step model (Fossen) at every horizon."""
    out: dict[str, dict[str, float]] = {}
    for H in horizons:
        group = {n: m for n, m in models.items() if model_horizon(m) in (None, int(H))}
        if group:
            out[str(int(H))] = evaluate_horizon(group, val, int(H)).mse
    return out


def group_by_horizon(models: Sequence[tuple[str, Predictor]], horizons: Sequence[int]
                     ) -> tuple[dict[int, dict[str, Predictor]], list[str]]:
    """{H: {name: model}} from (folder, model) pairs: a model trained for one horizon only at
    that H (`model_horizon`), a one-step model at every requested H. A model is named by its
    model name, or "name (folder)" where the name repeats within a horizon. Also returns the
    models whose training horizon was not requested."""
    wanted = [int(H) for H in horizons]
    items: dict[int, list] = {H: [] for H in wanted}
    skipped = []
    for folder, m in models:
        h = model_horizon(m)
        targets = wanted if h is None else [h] if h in items else []
        if not targets:
            skipped.append(f"{m.name} from {folder} (trained for H = {h})")
        for H in targets:
            items[H].append((str(folder), m))
    groups = {}
    for H, pairs in items.items():
        names = [m.name for _, m in pairs]
        group: dict[str, Predictor] = {}
        for folder, m in pairs:
            name = m.name if names.count(m.name) == 1 else f"{m.name} ({Path(folder).name})"
            if name in group:
                name = f"{m.name} ({folder})"
            group[name] = m
        if group:
            groups[H] = group
    return groups, skipped

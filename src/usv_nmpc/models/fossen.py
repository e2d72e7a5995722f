"""The Fossen predictor of thesis eq. (3.1) and its grey-box identification (thesis 3.2.1, 4.3).

The model (`fossen_dynamics`) is linear in its 13 parameters, so a one-step-ahead least-squares
fit is closed form; the thesis (MATLAB idnlgrey) instead minimizes the *simulation* error of the
whole record, which is what `fit` does: it checks that the record can identify the parameters
(`fossen_identifiability`), starts from the one-step estimate and refines it by output-error
least squares with an exact forward-sensitivity Jacobian (`fossen_fit`).

The summary's fits are eq. (4.8) of the free-run simulation of the whole record (from the
measured nu_0, with the measured thrusts) against the measured velocities, as MATLAB's
`compare` reports them; its MSE is the mean over samples of the squared 2-norm of the (u, v, r)
error (`metrics.joint_mse`). That definition puts the thesis's own fits on this plant's signals
at the scale of Table 4.3's 0.007278; a mean over states as well would be 3x smaller.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import NU_NAMES, THESIS_FOSSEN_FIT, THESIS_FOSSEN_MSE, THESIS_FOSSEN_PARAMS
from ..utils.io import atomic_directory, dumps_json, sha256_json
from .registry import ModelInfo
from .base import ARTIFACT_META, CodegenHooks, Predictor, Transition, read_model_meta, register
from .layers import Parametric
from .boat import BoatRecord, boat_from_data, check_data_boat
from .fossen_dynamics import (
    N_PARAMS, PARAM_NAMES, check_params, one_step_least_squares, params_to_vector, simulate_theta, state_bound,
    step_theta, vector_to_params,
)
from .fossen_fit import FossenFitConfig, output_error_fit
from .fossen_identifiability import identifiability
from .metrics import fit_defined, fit_note, fit_percent, format_fit, joint_mse, mse_per_state


# --------------------------------------------------------------------------------------------
# the records a fit reads and its summary of them


def _check_record(ds, what: str) -> tuple[np.ndarray, np.ndarray]:
    nu = np.asarray(ds.nu, float)
    tau = np.asarray(ds.tau, float)
    if nu.ndim != 2 or nu.shape[1] != 3 or tau.shape != (len(nu), 2):
        raise ValueError(f"{what} dataset: expected nu (N, 3) and tau (N, 2), got {nu.shape} and {tau.shape}")
    if len(nu) < 2 * N_PARAMS:
        raise ValueError(f"{what} dataset: {len(nu)} samples is too short to identify {N_PARAMS} parameters")
    for name, arr in (("nu", nu), ("tau", tau)):
        if not np.all(np.isfinite(arr)):
            row = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
            raise ValueError(f"{what} dataset: sample {row} (0-based) of {name} is not finite")
    return nu, tau


def _record_summary(theta: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> dict:
    """Free-run simulation of the whole record vs the measurement: fit (eq. 4.8) and MSE."""
    sim = simulate_theta(theta, nu[0], tau, bound=state_bound(nu, 1e3))
    fits = fit_percent(nu, sim)
    return {
        "fit": {n: float(f) for n, f in zip(NU_NAMES, fits)},  # NaN where the measured state is constant
        "fit_note": {n: fit_note(f"the measured {n}") for n, f in zip(NU_NAMES, fits) if not fit_defined(f)},
        "mse": joint_mse(nu, sim),
        "mse_per_state": {n: float(m) for n, m in zip(NU_NAMES, mse_per_state(nu, sim))},
    }


# --------------------------------------------------------------------------------------------
# the Predictor


@register
class FossenModel(Predictor):
    """Discrete Fossen model (thesis eq. 3.1), a one-step predictor rolled out recursively."""

    name = "fossen"
    info = ModelInfo(label="Fossen", color="tab:red", order=30, horizon_free=True, baseline=True)
    vel_history = 1
    thrust_history = 0
    trained_horizon = None

    def __init__(self, params: dict | None = None):
        self.params: dict[str, float] | None = None if params is None else check_params(params)
        self.summary: dict = {}
        self.train_hash: str | None = None
        self.boat: BoatRecord | None = None  # the boat of the training data (models/boat.py)

    @classmethod
    def thesis(cls) -> "FossenModel":
        """The thesis's identified model (Table 4.2)."""
        return cls(dict(THESIS_FOSSEN_PARAMS))

    @property
    def theta(self) -> np.ndarray:
        if self.params is None:
            raise RuntimeError("FossenModel has no parameters: fit() it, load() one, or pass params=")
        return params_to_vector(self.params)

    # ---- NumPy model -----------------------------------------------------------------------

    def step(self, nu, tau) -> np.ndarray:
        """(B, 3), (B, 2) -> (B, 3): nu_{k+1} by eq. (3.1), vectorized over the batch."""
        nu = np.asarray(nu, float)
        tau = np.asarray(tau, float)
        if nu.shape[-1:] != (3,) or tau.shape[-1:] != (2,) or nu.shape[:-1] != tau.shape[:-1]:
            raise ValueError(f"step: expected nu (B, 3) and tau (B, 2), got {nu.shape} and {tau.shape}")
        return step_theta(self.theta, nu, tau)

    def simulate(self, nu0, tau_seq) -> np.ndarray:
        """Free run from nu0 (3,) under tau_seq (N, 2): (N+1, 3) = nu_0 .. nu_N."""
        nu0 = np.asarray(nu0, float)
        tau_seq = np.asarray(tau_seq, float)
        if nu0.shape != (3,) or tau_seq.ndim != 2 or tau_seq.shape[1] != 2:
            raise ValueError(f"simulate: expected nu0 (3,) and tau_seq (N, 2), got {nu0.shape} and {tau_seq.shape}")
        # simulate_theta returns len(tau) states and ignores the last thrust row: pad by one.
        return simulate_theta(self.theta, nu0, np.vstack([tau_seq, np.zeros((1, 2))]))

    def predict(self, nu_hist, tau_hist, tau_future) -> np.ndarray:
        """(B, 1, 3), (B, 0, 2), (B, H, 2) -> (B, H, 3); a loop over the horizon, not the batch."""
        nu_hist = np.asarray(nu_hist, float)
        tau_future = np.asarray(tau_future, float)
        if nu_hist.ndim != 3 or nu_hist.shape[1] < 1 or nu_hist.shape[2] != 3:
            raise ValueError(f"predict: nu_hist must be (B, {self.vel_history}, 3), got {nu_hist.shape}")
        if tau_future.ndim != 3 or tau_future.shape[0] != nu_hist.shape[0] or tau_future.shape[2] != 2:
            raise ValueError(f"predict: tau_future must be (B, H, 2) with B = {nu_hist.shape[0]}, "
                             f"got {tau_future.shape}")
        theta = self.theta
        B, H = tau_future.shape[:2]
        out = np.empty((B, H, 3))
        x = nu_hist[:, -1, :]
        for j in range(H):
            x = step_theta(theta, x, tau_future[:, j, :])
            out[:, j] = x
        return out

    # ---- identification ----------------------------------------------------------------------

    def fit(self, train, val=None, progress: bool = True, config: FossenFitConfig | None = None,
            init: dict | None = None) -> "FossenModel":
        """Identify the 13 parameters on `train` (output error, see module docstring).

        init: starting parameters for the output-error search; default the one-step LS estimate.
        """
        cfg = config or FossenFitConfig()
        nu, tau = _check_record(train, "training")
        if val is not None:
            nu_val, tau_val = _check_record(val, "validation")
        excitation = identifiability(train, "training")
        t0 = time.perf_counter()
        theta_ls = one_step_least_squares(nu, tau)
        theta0 = theta_ls if init is None else params_to_vector(check_params(init, "init"))
        info: dict = {"weighting": cfg.weighting}
        theta = theta0
        if cfg.output_error:
            theta, info = output_error_fit(nu, tau, theta0, cfg, progress=progress,
                                           fallback=None if init is None else theta_ls)
            if init is None:
                info["start"] = "one-step least squares"
        elapsed = time.perf_counter() - t0
        self.params = check_params(vector_to_params(theta), "identified parameters")
        self.train_hash = train.content_hash() if hasattr(train, "content_hash") else None
        if hasattr(train, "nu"):
            self.boat = boat_from_data([train])
            if val is not None:
                check_data_boat(self.boat, val, "the validation set", self.name)
        tr = _record_summary(theta, nu, tau)
        summary = {
            "params": dict(self.params),
            "fit_train": tr["fit"],
            **({"fit_train_note": tr["fit_note"]} if tr["fit_note"] else {}),
            "mse_train": tr["mse"],
            "mse_train_per_state": tr["mse_per_state"],
            "one_step_ls_params": vector_to_params(theta_ls),
            "method": {"criterion": "output error" if cfg.output_error else "one-step least squares",
                       "samples": int(len(nu)), "seconds": round(elapsed, 3), **info},
            "excitation": {k: excitation[k] for k in ("excitation", "regressors")},
            "warnings": excitation["warnings"],
        }
        if val is not None:
            va = _record_summary(theta, nu_val, tau_val)
            summary.update(fit_val=va["fit"], mse_val=va["mse"], mse_val_per_state=va["mse_per_state"])
            if va["fit_note"]:
                summary["fit_val_note"] = va["fit_note"]
        self.summary = summary
        return self

    # ---- CasADi --------------------------------------------------------------------------------

    def _casadi_expr(self, symbolic: bool = False):
        """(nu, tau, nu_next) in MX; symbolic: the 13 parameters as an MX column theta, returned fourth."""
        import casadi as ca

        theta = ca.MX.sym("theta", len(PARAM_NAMES)) if symbolic else None
        p = ({n: theta[i] for i, n in enumerate(PARAM_NAMES)} if symbolic
             else vector_to_params(self.theta))  # raises the clear error when unfitted
        nu = ca.MX.sym("nu", 3)
        tau = ca.MX.sym("tau", 2)
        u, v, r = nu[0], nu[1], nu[2]
        f1, f2 = tau[0], tau[1]
        nxt = ca.vertcat(
            p["alpha1"] * u + p["alpha2"] * ca.fabs(u) * u + p["alpha3"] * v * r + p["alpha4"] * r * r
            + p["alpha5"] * (f1 + f2),
            p["beta1"] * v + p["beta2"] * ca.fabs(v) * v + p["beta3"] * u * r,
            p["gamma1"] * r + p["gamma2"] * ca.fabs(r) * r + p["gamma3"] * u * v + p["gamma4"] * u * r
            + p["gamma5"] * (f1 - f2),
        )
        return (nu, tau, nxt, theta) if symbolic else (nu, tau, nxt)

    def casadi_step(self):
        """casadi.Function('fossen', [nu (3), tau (2)], [nu_next (3)])."""
        import casadi as ca

        nu, tau, nxt = self._casadi_expr()
        return ca.Function("fossen", [nu, tau], [nxt], ["nu", "tau"], ["nu_next"])

    def transition(self, horizon: int) -> Transition:
        """Recursive form x = nu; hooks.parametric: x_next with the 13 parameters as an MX input (the
        compiled solver reads them as data, so one build serves every identified Fossen model)."""
        import casadi as ca

        self.check_horizon(horizon)
        nu, tau, nxt = self._casadi_expr()
        nu_s, tau_s, nxt_s, theta = self._casadi_expr(symbolic=True)
        nxt_p = ca.substitute([nxt_s], [nu_s, tau_s], [nu, tau])[0]  # in the Transition's own symbols
        return Transition(
            structure="recursive", x=nu, u=tau, x_next=nxt, nu=nu,
            initial_state=lambda nu_hist, tau_hist: np.asarray(nu_hist, float).reshape(-1, 3)[-1].copy(),
            name=self.name, hooks=CodegenHooks(parametric=Parametric(theta, self.theta, nxt_p)),
        )

    # ---- artifacts -----------------------------------------------------------------------------

    def artifact_hash(self) -> str:
        return sha256_json({n: float(self.theta[i]) for i, n in enumerate(PARAM_NAMES)})

    def save(self, path) -> Path:
        path = Path(path)
        meta = {"model": self.name, "params": vector_to_params(self.theta), "summary": self.summary,
                "train_hash": self.train_hash, "version": __version__,
                "boat": None if self.boat is None else self.boat.to_dict()}
        with atomic_directory(path) as stage:
            (stage / ARTIFACT_META).write_text(dumps_json(meta))
        return path

    @classmethod
    def load(cls, path) -> "FossenModel":
        path = Path(path)
        meta_file, meta = read_model_meta(path, cls.name)
        if "params" not in meta:
            raise ValueError(f"{meta_file}: no 'params' entry")
        model = cls(check_params(meta["params"], str(meta_file)))
        model.summary = meta.get("summary") or {}
        model.train_hash = meta.get("train_hash")
        model.boat = BoatRecord.from_dict(meta["boat"], str(meta_file)) if meta.get("boat") else None
        return model


def identify_fossen(train, val=None, progress: bool = True,
                    config: FossenFitConfig | None = None) -> tuple[FossenModel, dict]:
    """Fit a FossenModel on `train` and return it with its summary (params, fits, MSEs)."""
    model = FossenModel().fit(train, val, progress=progress, config=config)
    return model, model.summary


# --------------------------------------------------------------------------------------------
# report tables


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_fossen_tables(summary: dict) -> str:
    """Markdown: our parameters beside Table 4.2, our training fit and MSE beside Table 4.3."""
    params = summary["params"]
    lines = ["| Parameter | ours | thesis (Table 4.2) | difference | difference (%) |",
             "|---|---:|---:|---:|---:|"]
    for n in PARAM_NAMES:
        ours, ref = params[n], THESIS_FOSSEN_PARAMS[n]
        rel = 100.0 * (ours - ref) / abs(ref) if ref else None
        lines.append(f"| {n} | {ours:.6g} | {ref:.6g} | {ours - ref:+.3g} | {_fmt(rel, '+.1f')} |")
    fit_tr, fit_val = summary.get("fit_train", {}), summary.get("fit_val")
    names = {"u": "Surge", "v": "Sway", "r": "Yaw rate"}
    head = "| State | fit train (%) ours | thesis (Table 4.3) | difference |"
    rule = "|---|---:|---:|---:|"
    if fit_val is not None:
        head += " fit val (%) ours |"
        rule += "---:|"
    lines += ["", head, rule]
    for n in NU_NAMES:
        ours, ref = fit_tr.get(n), THESIS_FOSSEN_FIT[n]
        diff = format_fit(ours - ref, "+.2f", "") if fit_defined(ours) else format_fit(ours, unit="")
        row = f"| {names[n]} | {format_fit(ours, unit='')} | {ref:.2f} | {diff} |"
        if fit_val is not None:
            row += f" {format_fit(fit_val.get(n), unit='')} |"
        lines.append(row)
    mse = summary.get("mse_train")
    row = (f"| joint MSE | {_fmt(mse, '.6f')} | {THESIS_FOSSEN_MSE:.6f} | "
           f"{_fmt(None if mse is None else mse - THESIS_FOSSEN_MSE, '+.6f')} |")
    if fit_val is not None:
        row += f" {_fmt(summary.get('mse_val'), '.6f')} |"
    lines.append(row)
    return "\n".join(lines) + "\n"

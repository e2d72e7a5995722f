"""The plant's own equations as a predictor: a reference, the ceiling every predictor is measured against.

Not identified: `fit` reads the plant the training data came from (the dataset's sidecar) and
takes its equations. For the built-in Heron those are written here (truth_equations.py), exact:
the NMPC around this model is the best this NMPC can do with a perfect predictor (same weights,
same horizon). A plugin boat may offer its own equations through the optional plant hook
`truth_model()` (docs/your-boat.md), returning a Predictor; otherwise the model is not available
for that boat (`ModelUnavailable`) and its rows say so.

The registry marks it `reference=True`: tables show it as a ceiling row, and no comparison of
models ("who wins", paired comparisons, the best learned model) counts it.
"""
from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from .. import __version__
from ..utils.io import atomic_directory, dumps_json, sha256_json
from .base import ARTIFACT_META, Predictor, Transition, read_model_meta, register
from .registry import ModelInfo
from .truth_equations import EQUATIONS_VERSION, HeronEquations

HERON_CLASS = "usv_nmpc.plant.heron.HeronPlant"  # describe_plant's record of the built-in plant
HOOK = "truth_model"  # the optional plant member a plugin boat offers its equations by
DELEGATE_DIR = "plant_model"


class ModelUnavailable(ValueError):
    """A reference model that cannot be built for this boat; the message says why."""


def equations_for_plant(plant) -> HeronEquations | None:
    """The built-in Heron's equations for a HeronPlant (its params, latency and odometry phase), else None."""
    from ..plant.heron import HeronPlant

    if isinstance(plant, HeronPlant):
        return HeronEquations(plant.params, plant.latency, plant.odom_phase, plant.ts)
    return None


def _notes_for_heron(latency_jitter: float, disturbance) -> list[str]:
    """What these equations leave out of the recorded plant (its latency jitter, a disturbance)."""
    from ..plant.disturbance import Disturbance

    notes = []
    if latency_jitter > 0:
        notes.append(f"the plant jitters its latency (std {latency_jitter:g} s); these equations hold it at "
                     "its mean")
    try:
        active = isinstance(disturbance, dict) and Disturbance(**disturbance).active
    except (TypeError, ValueError):
        active = True  # a record we cannot read: say so rather than claim exactness
    if active:
        notes.append("the data's plant had a disturbance (current, wind or waves) that these equations leave out")
    return notes


def _heron_from_record(rec: dict) -> tuple[HeronEquations, list[str]]:
    """The Heron's equations from the sidecar's plant record (collect.describe_plant)."""
    from dataclasses import fields

    from ..plant.heron import HeronParams

    names = {f.name for f in fields(HeronParams)}
    params = HeronParams(**{k: v for k, v in (rec.get("params") or {}).items() if k in names})
    settings = rec.get("settings") or {}
    latency = rec.get("latency")
    latency = float(params.latency if latency is None else latency)
    eq = HeronEquations(params, latency, float(settings.get("odom_phase", 0.0) or 0.0), float(rec.get("ts", 0.1)))
    return eq, _notes_for_heron(float(settings.get("jitter_std", 0.0) or 0.0), settings.get("disturbance"))


def _hook_model(plant) -> Predictor | None:
    """The Predictor a plant offers through its `truth_model` hook (or a wrapped plant's), else None."""
    seen = 0
    while plant is not None and seen < 8:
        hook = getattr(plant, HOOK, None)
        if hook is not None:
            model = hook() if callable(hook) else hook
            if not isinstance(model, Predictor):
                raise ModelUnavailable(f"{type(plant).__name__}.{HOOK}() must return a usv_nmpc Predictor, got "
                                       f"{type(model).__name__}")
            return model
        plant = getattr(plant, "plant", None)  # a wrapper (mission frame, noise, latency) around the boat
        seen += 1
    return None


@register
class TruthModel(Predictor):
    """The plant's equations (see the module docstring): a recursive model x = [nu; rotors; commands in flight]."""

    name = "truth"
    info = ModelInfo(label="Truth (ceiling)", color="dimgray", order=1000, horizon_free=True, reference=True)
    trained_horizon = None

    def __init__(self, equations: HeronEquations | None = None, delegate: Predictor | None = None):
        self.equations = equations
        self.delegate = delegate
        self.summary: dict = {}
        self.boat = None

    # ---- shape
    @property
    def thrust_history(self) -> int:
        if self.delegate is not None:
            return int(self.delegate.thrust_history)
        return int(self.equations.history) if self.equations is not None else 0

    @property
    def vel_history(self) -> int:
        return int(self.delegate.vel_history) if self.delegate is not None else 1

    def _eq(self) -> HeronEquations:
        if self.equations is None:
            raise RuntimeError("TruthModel has no equations: fit() it on data from its plant, or load() one")
        return self.equations

    # ---- fit: read the plant
    def fit(self, train, val=None, progress: bool = True, **kwargs) -> "TruthModel":
        """Take the equations of the plant `train` was collected on (its sidecar); ModelUnavailable if none."""
        from .boat import boat_from_data

        meta = getattr(train, "meta", None) or {}
        rec = meta.get("plant") if isinstance(meta, dict) else None
        spec = meta.get("plant_spec") if isinstance(meta, dict) else None
        notes: list[str] = []
        if isinstance(rec, dict) and rec.get("class") == HERON_CLASS:
            self.equations, notes = _heron_from_record(rec)
            self.delegate, source = None, "the built-in Heron's equations (plant/heron.py)"
        elif spec and not str(spec).startswith("ws://"):
            from ..plant.factory import make_plant

            plant = make_plant(str(spec), meta.get("plant_args") or {})
            try:
                eq = equations_for_plant(plant)
                hooked = None if eq is not None else _hook_model(plant)
            finally:
                getattr(plant, "close", lambda: None)()
            if eq is None and hooked is None:
                raise ModelUnavailable(f"not available: the plant {spec!r} offers no equations (no `{HOOK}()` hook; "
                                       "docs/your-boat.md)")
            self.equations, self.delegate = eq, hooked
            source = "the built-in Heron's equations" if eq is not None else f"the plant's {HOOK}() hook"
        else:
            what = "a real boat behind rosbridge" if spec else "no plant record in the data's sidecar"
            raise ModelUnavailable(f"not available: {what}, so no plant equations")
        if hasattr(train, "nu"):
            self.boat = boat_from_data([train], warn=False)
        self.summary = {"source": source, "exact": not notes, "notes": notes, "history_steps": self.thrust_history}
        if self.equations is not None:
            self.summary.update(latency_s=float(self.equations.latency), input_states=self.equations.n_inputs)
        return self

    # ---- prediction
    def initial_state(self, nu_hist, tau_hist) -> np.ndarray:
        return self._eq().initial_state(nu_hist, tau_hist)

    def predict(self, nu_hist, tau_hist, tau_future) -> np.ndarray:
        """(B, 1, 3), (B, history, 2), (B, H, 2) -> (B, H, 3), the plant's own integration per window."""
        if self.delegate is not None:
            return self.delegate.predict(nu_hist, tau_hist, tau_future)
        eq = self._eq()
        nu_hist, tau_hist, tau_future = (np.asarray(a, float) for a in (nu_hist, tau_hist, tau_future))
        if tau_future.ndim != 3 or tau_future.shape[2] != 2 or nu_hist.shape[0] != tau_future.shape[0]:
            raise ValueError(f"predict: expected nu_hist (B, 1, 3), tau_hist (B, {self.thrust_history}, 2) and "
                             f"tau_future (B, H, 2), got {nu_hist.shape}, {tau_hist.shape}, {tau_future.shape}")
        return eq.predict_batch(nu_hist[:, -1, :], tau_hist, tau_future)

    def transition(self, horizon: int) -> Transition:
        if self.delegate is not None:
            tr = self.delegate.transition(horizon)
            tr.name = self.name
            return tr
        import casadi as ca

        eq = self._eq()
        x = ca.MX.sym("x", eq.nx)
        tau = ca.MX.sym("tau", 2)
        return Transition(structure="recursive", x=x, u=tau, x_next=eq.casadi_step(x, tau), nu=x[0:3],
                          initial_state=eq.initial_state, name=self.name)

    # ---- artifacts
    def artifact_hash(self) -> str:
        if self.delegate is not None:
            return sha256_json({"delegate": self.delegate.artifact_hash()})
        return sha256_json({"truth": self._eq().to_dict(), "code": EQUATIONS_VERSION})

    def save(self, path) -> Path:
        path = Path(path)
        meta = {"model": self.name, "summary": self.summary, "version": __version__,
                "boat": None if self.boat is None else self.boat.to_dict()}
        with atomic_directory(path) as stage:
            if self.delegate is not None:
                cls = type(self.delegate)
                meta["delegate"] = {"class": f"{cls.__module__}:{cls.__qualname__}", "dir": DELEGATE_DIR}
                self.delegate.save(stage / DELEGATE_DIR)
            else:
                meta["equations"] = self._eq().to_dict()
            (stage / ARTIFACT_META).write_text(dumps_json(meta))
        return path

    @classmethod
    def load(cls, path) -> "TruthModel":
        from .boat import BoatRecord

        path = Path(path)
        meta_file, meta = read_model_meta(path, cls.name)
        if "delegate" in meta:
            mod, _, qual = str(meta["delegate"]["class"]).partition(":")
            try:
                dcls = getattr(importlib.import_module(mod), qual)
            except (ImportError, AttributeError) as exc:
                raise ValueError(f"{meta_file}: cannot import the plant's model {meta['delegate']['class']!r} "
                                 f"({exc})") from None
            model = cls(delegate=dcls.load(path / meta["delegate"]["dir"]))
        elif "equations" in meta:
            model = cls(HeronEquations.from_dict(meta["equations"], str(meta_file)))
        else:
            raise ValueError(f"{meta_file}: neither 'equations' nor 'delegate'")
        model.summary = meta.get("summary") or {}
        model.boat = BoatRecord.from_dict(meta["boat"], str(meta_file)) if meta.get("boat") else None
        return model


__all__ = ["HOOK", "ModelUnavailable", "TruthModel", "equations_for_plant"]

"""Where the control commands find a saved model: --model-dir, else models/<model>-H<H>[-noisy].

Folder names: `usv-nmpc train` suggests <model>-H<H>[-noisy]; the study's neural stage writes
<model>_H<H>[_noisy], its Fossen stage fossen/. A model whose class offers `thesis()` (published
parameters) falls back to them when no folder is given.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..models import available_models, load_predictor, predictor_class
from ..models.base import ARTIFACT_META


def default_model_dir(model: str, horizon: int, noisy: bool) -> Path:
    root = Path(os.environ.get("USV_NMPC_MODELS", "models"))
    return root / (f"{model}-H{horizon}" + ("-noisy" if noisy else ""))


def _thesis_fallback(model: str):
    make = getattr(predictor_class(model), "thesis", None)
    return make() if callable(make) else None


def default_model() -> str:
    """The model a command flies when none is named: the first with published parameters (no training needed)."""
    names = available_models()
    ready = [n for n in names if callable(getattr(predictor_class(n), "thesis", None))]
    return (ready or names)[0]


def load_model(model: str, horizon: int, model_dir: Path | None, noisy: bool = False):
    """(predictor, where it came from); a clear error naming the folder looked in if there is none."""
    path = Path(model_dir) if model_dir is not None else default_model_dir(model, horizon, noisy)
    if path.is_dir():
        pred = load_predictor(path)
        if pred.name != model:
            raise ValueError(f"{path} holds a '{pred.name}' model, but --model {model} was asked for")
        return pred, str(path)
    if path.exists():
        raise NotADirectoryError(f"--model-dir {path} is a file, expected a model folder")
    if model_dir is None:
        fallback = _thesis_fallback(model)
        if fallback is not None:
            return fallback, "the thesis's published parameters"
    raise FileNotFoundError(
        f"no {model} model folder at {path}: train one (`usv-nmpc train {model} --horizon {horizon} --out {path} ...`)"
        " or pass --model-dir")


def find_model(name: str, model_dir: Path | None, horizon: int, noisy: bool):
    """--model-dir: a model folder, or a folder holding model folders (see the module docstring)."""
    if model_dir is None or (Path(model_dir) / ARTIFACT_META).is_file():
        return load_model(name, horizon, model_dir, noisy=noisy)
    d = Path(model_dir)
    tags = ([f"-H{horizon}-noisy", f"_H{horizon}_noisy"] if noisy else []) + [f"-H{horizon}", f"_H{horizon}", ""]
    cands = [d / f"{name}{t}" for t in tags]
    for c in cands:
        if (c / ARTIFACT_META).is_file():
            return load_model(name, horizon, c)
    fallback = _thesis_fallback(name)
    if fallback is not None:
        return fallback, "the thesis's published parameters"
    raise FileNotFoundError(f"{d}: no {name} model folder (looked for {[c.name for c in cands]})")

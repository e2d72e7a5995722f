"""Which models the study runs and how they are found, all read from the model registry.

Networks (ModelInfo.is_network) are trained by epochs over a horizon in the "neural" stage;
every other registered model is identified once in a stage of its own name (e.g. the physics
model's stage). A newly registered model therefore appears in every stage, table and figure.
"""
from __future__ import annotations

from ..config import HORIZONS
from ..models import registry
from ..models.base import Predictor, load_predictor
from .thesis_study import EPOCH_BUDGETS


_SELECTED: list[str] = []  # the study file's [models] compare (set by reproduce for its run); empty = all


def select_models(names) -> None:
    """Restrict the study to these registered models (None or empty: every registered model)."""
    global _SELECTED
    _SELECTED = list(names or [])


def study_models() -> list[str]:
    """The study's models (every registered one unless the study selects; the references always), in table
    order (Table 4.5 columns)."""
    order = registry.available_models()
    return [m for m in order if m in _SELECTED or registry.model_info(m).reference] if _SELECTED else order


def references() -> list[str]:
    """The study's reference models (ModelInfo.reference, e.g. the plant's own equations): ceiling rows."""
    return [m for m in study_models() if registry.model_info(m).reference]


def baseline() -> str | None:
    """The study's baseline model (ModelInfo.baseline, the physics model), the one learned models are
    compared against; None when the study does not run it."""
    b = registry.baseline_model()
    return b if b in study_models() else None


def is_reference(name: str) -> bool:
    """A reference model's name ("<name> noisy" too); any other name, registered or not, is a competitor."""
    return registry.is_reference(name)


def competitors(names) -> list[str]:
    """`names` without the reference models, in the study's order: what comparisons of models count."""
    return [n for n in in_study_order(names) if not is_reference(n)]


def in_study_order(names) -> list[str]:
    """`names` in the study's table order (cached JSON sorts keys), names not registered last."""
    order = study_models()
    names = list(names)
    return [n for n in order if n in names] + [n for n in names if n not in order]


def networks() -> list[str]:
    return [m for m in registry.network_models() if m in study_models()]


def identified_models() -> list[str]:
    """Models that are not trained by epochs: each is identified in a stage named after it."""
    return [m for m in study_models() if not registry.model_info(m).is_network]


def selected_architectures() -> dict[str, dict]:
    """Thesis 4.4.3's selected architecture of every network, from its ModelInfo."""
    return {m: dict(registry.model_info(m).architecture) for m in networks()}


def default_epochs(name: str) -> int:
    info = registry.model_info(name)
    if info.default_epochs is not None:
        return int(info.default_epochs)
    return int(registry.predictor_class(name).config_cls().epochs)


def thesis_epochs(name: str) -> int:
    info = registry.model_info(name)
    return int(info.thesis_epochs if info.thesis_epochs is not None else default_epochs(name))


def budget_epochs(budget: str, names=None) -> dict[str, int]:
    """Epochs per network for one of the study's budgets (thesis_study.EPOCH_BUDGETS).

    A network the budget does not list trains for its default epochs times the smallest fraction
    any listed network gets (the budget was set by the dearest model), at least 1.
    """
    table = EPOCH_BUDGETS[budget]
    names = networks() if names is None else list(names)
    listed = {m: e for m, e in table.items() if m in registry.available_models()}
    frac = min((e / default_epochs(m) for m, e in listed.items()), default=1.0)
    return {m: int(table[m]) if m in table else max(1, int(round(frac * default_epochs(m)))) for m in names}


def study_horizons(ctx) -> list[int]:
    """The horizons of a run: H = 5 only in a quick run, else Table 4.5's (or the study file's)."""
    if ctx.quick:
        return [int(h) for h in ctx.options.get("quick_horizons") or [5]]
    return [int(h) for h in ctx.options.get("horizons") or HORIZONS]


def identified_paths(ctx) -> dict:
    """{name: model folder} of every identified (non-network) model whose stage ran and built one (a
    reference model not available on this boat has none)."""
    out = {}
    for m in identified_models():
        try:
            out[m] = ctx.path(m, "model_dir")
        except KeyError:  # its stage is not part of this run, or it wrote no model
            continue
    return out


def unavailable_references(ctx) -> dict[str, str]:
    """{name: why} of the reference models whose stage ran but could not build the model for this boat."""
    out = {}
    for m in references():
        try:
            res = ctx.result(m)
        except KeyError:
            continue
        if "model_dir" not in res:
            out[m] = str((res.get(m) or {}).get("note") or "not available")
    return out


def load_identified(ctx) -> dict[str, Predictor]:
    """{name: model} of every identified (non-network) model whose stage ran."""
    return {m: load_predictor(p) for m, p in identified_paths(ctx).items()}


def load_networks(ctx, noisy: bool = False) -> dict[str, dict[str, Predictor]]:
    """{model: {"H": Predictor}} of the neural stage (clean, or noise-trained)."""
    res = ctx.result("neural")
    group = res["noisy_models" if noisy else "models"]
    return {m: {H: load_predictor(ctx.stage_dir("neural") / d) for H, d in hs.items()} for m, hs in group.items()}


def network_dirs(ctx, noisy: bool = False) -> dict[str, dict[str, str]]:
    """{model: {"H": folder name}} of the neural stage, without loading."""
    return dict(ctx.result("neural")["noisy_models" if noisy else "models"])

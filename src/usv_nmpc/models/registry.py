"""The model registry: every predictor declares here what the rest of the system needs.

The CLI choices, the study's model list and table columns, the sweep and latency jobs, the
velocity and position experiments, the figures and the report read `ModelInfo`; nothing outside
models/ names a model. Shipped models register on `import usv_nmpc.models`; a third-party package
registers its own under the entry-point group `usv_nmpc.predictors`
(`mymodel = "my_pkg.my_module:MyPredictor"`), loaded by `load_plugins()`.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Mapping

if TYPE_CHECKING:  # pragma: no cover
    from .base import Predictor

ENTRY_POINT_GROUP = "usv_nmpc.predictors"


@dataclass(frozen=True)
class ModelInfo:
    """What a predictor tells the study about itself (labels, colours, training defaults)."""

    label: str  # display label in tables, legends and the report
    color: str  # matplotlib colour, the same in every figure
    is_network: bool = False  # trained with epochs over a horizon (sweeps, latency jobs, noise training)
    default_epochs: int | None = None  # epochs of a default run (None: not trained by epochs)
    thesis_epochs: int | None = None  # epochs of the thesis's set-up (4.4.2)
    architecture: Mapping = field(default_factory=dict)  # selected architecture, e.g. {"layers": 1, "width": 32}
    order: int = 100  # column order in tables and legends (lower first)
    horizon_free: bool = False  # one model serves every horizon (rolled out recursively)
    # A reference, not a competitor (e.g. the plant's own equations): tables show it as a ceiling row;
    # no comparison of models (who wins, paired comparisons, the best learned model) counts it.
    reference: bool = False
    # The model the learned ones are compared against (the thesis's physics model): paired comparisons
    # "against the baseline" read it from here. At most one registered model sets it.
    baseline: bool = False


_REGISTRY: dict[str, type["Predictor"]] = {}
_PLUGINS_LOADED = False


def register(cls: type["Predictor"]) -> type["Predictor"]:
    """Class decorator: add a Predictor subclass with a `name` and an `info: ModelInfo`."""
    if not getattr(cls, "name", None):
        raise TypeError(f"{cls.__name__} needs a class attribute `name`")
    if not isinstance(getattr(cls, "info", None), ModelInfo):
        raise TypeError(f"{cls.__name__} needs a class attribute `info = ModelInfo(...)`")
    old = _REGISTRY.get(cls.name)
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"model name '{cls.name}' of {cls.__module__}.{cls.__qualname__} is already taken by "
                         f"{old.__module__}.{old.__qualname__}")
    _REGISTRY[cls.name] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a model from the registry (tests, or a session that swaps a plugin); unknown names pass."""
    _REGISTRY.pop(name, None)


def load_plugins(reload: bool = False) -> None:
    """Import the predictors that installed packages declare under ENTRY_POINT_GROUP (once; again with reload).

    An entry point names a Predictor class (registered here) or a module whose import registers
    its classes. A plugin that fails to import or to register gives a warning naming it; the
    shipped models and the other plugins stay available.
    """
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED and not reload:
        return
    _PLUGINS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if isinstance(obj, type) and _REGISTRY.get(getattr(obj, "name", None)) is not obj:
                register(obj)
        except Exception as exc:  # a broken plugin must not take the shipped models down
            warnings.warn(f"predictor plugin '{ep.name}' ({ep.value}) failed to load: "
                          f"{type(exc).__name__}: {exc}", stacklevel=2)


def available_models() -> list[str]:
    """Registered model names in table order."""
    load_plugins()
    return sorted(_REGISTRY, key=lambda n: (_REGISTRY[n].info.order, n))


def network_models() -> list[str]:
    return [n for n in available_models() if _REGISTRY[n].info.is_network]


def reference_models() -> list[str]:
    """Registered reference models (ModelInfo.reference) in table order."""
    return [n for n in available_models() if _REGISTRY[n].info.reference]


def competitor_models() -> list[str]:
    """Registered models that compete in comparisons (every one but the references), in table order."""
    return [n for n in available_models() if not _REGISTRY[n].info.reference]


def baseline_model() -> str | None:
    """The registered baseline (ModelInfo.baseline; the first in table order if several claim it), else None."""
    return next((n for n in available_models() if _REGISTRY[n].info.baseline), None)


def is_reference(name: str) -> bool:
    """A reference model ("truth noisy" counts as its base name); unknown names are not."""
    load_plugins()
    base = name.partition(" ")[0]
    return base in _REGISTRY and bool(_REGISTRY[base].info.reference)


def predictor_class(name: str) -> type["Predictor"]:
    load_plugins()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model '{name}'; available: {', '.join(available_models())}") from None


def model_info(name: str) -> ModelInfo:
    return predictor_class(name).info


def label(name: str) -> str:
    """Display label; "seq2seq noisy" -> "Seq2Seq LSTM noisy"; unknown names pass through."""
    load_plugins()
    base, _, rest = name.partition(" ")
    lab = _REGISTRY[base].info.label if base in _REGISTRY else base
    return (lab + (" " + rest if rest else "")).strip()


def color(name: str, fallback_index: int = 0) -> str:
    """Figure colour of a model ("seq2seq noisy" -> the Seq2Seq's); unknown names get a C<i> cycle colour."""
    load_plugins()
    base = name.partition(" ")[0]
    if base in _REGISTRY:
        return _REGISTRY[base].info.color
    return f"C{fallback_index % 10}"

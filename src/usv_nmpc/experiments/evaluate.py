"""The `evaluate` command's backend: saved model folders on a validation set, at given horizons."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..config import HORIZONS
from ..models.base import load_predictor
from ..utils.io import atomic_write_json
from .evaluation import evaluate_horizon, group_by_horizon
from .stages.identification_figures import horizon_figures


def evaluate_folders(val, model_dirs: Sequence, horizons: Sequence[int] = HORIZONS, out_dir=None,
                     seed: int = 0) -> dict:
    """Evaluate saved models on a validation Dataset; with out_dir, write figures and evaluation.json."""
    from ..models.boat import check_data_boat

    loaded = [(Path(d), load_predictor(d)) for d in model_dirs]
    for d, model in loaded:  # a model identified on one boat refuses another boat's record
        check_data_boat(getattr(model, "boat", None), val, "the validation set", f"{d} ({model.name})")
    groups, skipped = group_by_horizon(loaded, horizons)
    if not groups:
        raise ValueError(f"no model can be evaluated at the horizons {list(horizons)}; skipped: {skipped}")
    evs = {H: evaluate_horizon(g, val, H) for H, g in sorted(groups.items())}
    res = {"mse": {str(H): ev.mse for H, ev in evs.items()}, "windows": {str(H): ev.n_windows for H, ev in evs.items()},
           "skipped": skipped, "figures": [], "evaluations": evs}
    if out_dir is not None:
        out_dir = Path(out_dir)
        for ev in evs.values():
            res["figures"] += [str(p) for p in horizon_figures(ev, val, out_dir, seed=seed)]
        atomic_write_json(out_dir / "evaluation.json", {
            "val": str(getattr(val, "path", "")), "models": [str(d) for d in model_dirs],
            "mse": res["mse"], "details": {str(H): ev.to_dict() for H, ev in evs.items()}, "skipped": skipped,
            "figures": [Path(f).name for f in res["figures"]]})
    return res

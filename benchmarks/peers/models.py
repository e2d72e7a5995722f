"""The models a benchmark flies: trained ones from a folder, else stand-ins with the thesis's shapes.

Folders as `benchmarks/bench_velocity_nmpc.py` finds them: <model>-H<H> (`usv-nmpc train`) or
<model>_H<H> (the pipeline's neural stage), each with a model.json. Stand-ins: Fossen with the
thesis's Table 4.2 parameters; random-weight networks of the thesis's shapes (tests' doubles:
same OCP size and cost, not the same closed-loop behaviour). Names come from the registry.
"""
from __future__ import annotations

import importlib
from pathlib import Path


def _doubles():
    """The random-weight stand-ins: tests/doubles.py (formerly usv_nmpc.control.synthetic)."""
    import sys

    tests = Path(__file__).resolve().parents[2] / "tests"
    if str(tests) not in sys.path:
        sys.path.append(str(tests))  # tests/ is not installed: import it from the work tree
    errors = []
    for mod in ("doubles", "usv_nmpc.control.synthetic"):
        try:
            m = importlib.import_module(mod)
        except ImportError as exc:
            errors.append(f"{mod}: {exc}")
            continue
        if hasattr(m, "random_seq2seq"):
            return m
    raise ImportError("no random-weight stand-ins (" + "; ".join(errors) + ")")


def stand_in(name: str, H: int):
    """(model, source) for `name` without a trained folder, or None if there is no stand-in for it."""
    from usv_nmpc.models.registry import predictor_class

    cls = predictor_class(name)
    if hasattr(cls, "thesis"):  # physics model with thesis parameters (Fossen, Table 4.2)
        return cls.thesis(), "thesis parameters (Table 4.2)"
    d = _doubles()
    import inspect

    maker = getattr(d, f"random_{name}", None)
    if maker is not None:
        takes_h = "H" in inspect.signature(maker).parameters
        return (maker(H) if takes_h else maker()), "random weights, thesis shapes"
    maker = getattr(d, f"untrained_{name}", None)  # a real model class with seeded, untrained weights
    if maker is not None:
        params = inspect.signature(maker).parameters
        shape = {k: v for k, v in (("width", 32), ("head_hidden", 32)) if k in params}  # thesis sizes (4.4.3)
        return maker(**shape), "untrained weights, thesis shapes"
    from usv_nmpc.models.registry import model_info

    if not model_info(name).is_network:
        return None
    return _briefly_trained(cls), "2 epochs on 60 s of Heron data, default (thesis) shapes"


def _briefly_trained(cls):
    """A network of the class's default size with weights from a short fit (no double for it)."""
    from usv_nmpc.data.collect import collect_dataset

    train, val = collect_dataset(60.0, 0, progress=False), collect_dataset(20.0, 1, progress=False)
    return cls(seed=0, **cls.schedule_for(2)).fit(train, val, progress=False)


def find_models(H: int, models_dir: Path | None, names: list[str] | None = None) -> tuple[dict, list[str]]:
    """{name: (model, source)} for horizon H, and notes on the models left out."""
    from usv_nmpc.models import load_predictor
    from usv_nmpc.models.registry import available_models

    out, notes = {}, []
    for name in names or available_models():
        folders = [] if models_dir is None else [models_dir / f"{name}-H{H}", models_dir / f"{name}_H{H}"]
        folder = next((f for f in folders if (f / "model.json").is_file()), None)
        if folder is not None:
            out[name] = (load_predictor(folder), str(folder))
            continue
        got = stand_in(name, H)
        if got is None:
            notes.append(f"{name} H={H}: no trained folder{' in ' + str(models_dir) if models_dir else ''} "
                         f"and no stand-in: skipped")
            continue
        if models_dir is not None:
            notes.append(f"{name} H={H}: no trained folder in {models_dir}: {got[1]} stand-in")
        out[name] = got
    return out, notes

"""One place that turns a plant spec on the command line into a `Plant`.

Four forms (tried in this order):

    builtin                    the in-process Heron simulation (HeronPlant), the default
    ws://HOST:PORT             a boat behind rosbridge (Gazebo, a real Heron, `usv-nmpc serve-sim`)
    package.module:factory     any importable callable returning a Plant (a class or a function)
    NAME                       a factory registered by a package under the entry-point group
                               `usv_nmpc.plants` (pyproject: [project.entry-points."usv_nmpc.plants"]
                               NAME = "pkg.mod:factory"), as gymnasium registers environments

    make_plant("builtin", seed=0, noise_std=0.1)
    make_plant("twinboat", parse_plant_args(["mass=40"]), seed=0)
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import typing
from importlib.metadata import entry_points
from typing import Any, Callable, Iterable, Mapping

from ..utils.errors import UsageError

ENTRY_POINT_GROUP = "usv_nmpc.plants"
FORMS = ("builtin", "ws://HOST:PORT", "package.module:factory", f"a name registered under {ENTRY_POINT_GROUP}")
PLANT_HELP = ("'builtin' (the in-process Heron simulation, default), ws://HOST:PORT (a boat behind rosbridge), "
              "package.module:factory (a callable returning a Plant), or the name of a plant a package registers "
              f"under the entry-point group {ENTRY_POINT_GROUP}")
PLANT_ARG_HELP = "a plant setting KEY=VALUE (repeatable), passed to the plant's factory, e.g. --plant-arg latency=0"

# HeronPlant settings that a remote boat cannot take from the client; they belong to the simulator.
_SIM_ONLY = ("noise_std", "latency", "disturbance", "params", "odom_phase", "initial_eta", "initial_nu")


class PlantSpecError(UsageError):
    """A plant spec that cannot be resolved; `form` names which of the four forms it was read as."""

    def __init__(self, spec: str, form: str, why: str):
        self.spec, self.form, self.why = spec, form, why
        super().__init__(f"plant {spec!r} ({form}): {why}")


class PlantArgError(UsageError):
    """A --plant-arg that is malformed, unknown to the plant's factory, or of the wrong type."""


# ----------------------------------------------------------------------------- --plant-arg
def _guess(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_plant_args(items: Iterable[str] | None) -> dict[str, Any]:
    """["mass=30", "noise=0.1", "fast=true", "name=x"] -> {"mass": 30, "noise": 0.1, "fast": True, "name": "x"}.

    Values become int, float, bool (true/false/yes/no/on/off), None (none/null) or str; make_plant
    coerces them further to the factory's parameter types. Raises PlantArgError naming the item.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        if not isinstance(item, str) or "=" not in item:
            raise PlantArgError(f"--plant-arg {item!r}: expected KEY=VALUE")
        key, _, value = item.partition("=")
        key = key.strip()
        if not key.isidentifier():
            raise PlantArgError(f"--plant-arg {item!r}: {key!r} is not a valid setting name")
        if key in out:
            raise PlantArgError(f"--plant-arg {key} given twice")
        out[key] = _guess(value.strip())
    return out


def _target_type(param: inspect.Parameter, hints: dict) -> type | None:
    """The plain type (bool, int, float, str) a parameter expects, from its annotation or default."""
    ann = hints.get(param.name, param.annotation)
    if ann is not inspect.Parameter.empty:
        args = [a for a in typing.get_args(ann) if a is not type(None)] or [ann]
        for a in args:
            if a in (bool, int, float, str):
                return a
    default = param.default
    if default is not inspect.Parameter.empty and type(default) in (bool, int, float, str):
        return type(default)
    return None


def _coerce(owner: str, key: str, value: Any, target: type | None) -> Any:
    if target is None or value is None or isinstance(value, target) and not (target is int and isinstance(value, bool)):
        return value
    bad = PlantArgError(f"{owner}: setting {key}={value!r} must be {target.__name__}")
    if target is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if target is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if target is str:
        return str(value)
    if isinstance(value, str):
        guessed = _guess(value)
        if not isinstance(guessed, str):
            return _coerce(owner, key, guessed, target)
    raise bad


def _bind(owner: str, fn: Callable, args: Mapping[str, Any], defaults: Mapping[str, Any],
          extra_ok: Iterable[str] = ()) -> dict[str, Any]:
    """Keyword arguments for fn: user `args` must be accepted (else PlantArgError listing what is);
    caller `defaults` are passed where accepted, dropped where not if they are unset (None/0/seed)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # a builtin or C callable: pass everything, let it complain
        return {**defaults, **args}
    try:
        hints = typing.get_type_hints(fn.__init__ if inspect.isclass(fn) else fn)
    except Exception:
        hints = {}
    params = {n: p for n, p in sig.parameters.items()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    var_kw = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    known = set(params) | set(extra_ok)
    out: dict[str, Any] = {}
    for key, val in defaults.items():
        if key in known or var_kw:
            out[key] = val
        elif not (val is None or key == "seed" or (isinstance(val, (int, float)) and val == 0)):
            raise PlantArgError(f"{owner} does not take {key}={val!r}; its settings are {sorted(known) or 'none'}")
    unknown = sorted(k for k in args if k not in known and not var_kw)
    if unknown:
        raise PlantArgError(f"{owner}: unknown setting(s) {unknown}; it takes {sorted(known) or 'none'}")
    for key, val in args.items():
        out[key] = _coerce(owner, key, val, _target_type(params[key], hints) if key in params else None)
    required = sorted(n for n, p in params.items() if p.default is p.empty and n not in out)
    if required:
        raise PlantArgError(f"{owner} needs setting(s) {required}: pass --plant-arg {required[0]}=VALUE")
    return out


# ----------------------------------------------------------------------------- the four forms
def _check_plant(spec: str, form: str, obj: Any) -> Any:
    missing = [m for m in ("reset", "step") if not callable(getattr(obj, m, None))]
    ts = getattr(obj, "ts", None)
    if not (isinstance(ts, (int, float)) and not isinstance(ts, bool) and math.isfinite(ts) and ts > 0):
        missing.append("ts (a positive sample time in s)")
    if missing:
        raise PlantSpecError(spec, form, f"the factory returned a {type(obj).__name__}, which lacks "
                                         f"{', '.join(missing)}; a Plant needs reset(), step(tau) and ts")
    return obj


def _call(spec: str, form: str, fn: Callable, args: Mapping[str, Any], defaults: Mapping[str, Any]):
    owner = f"plant {spec!r}"
    kwargs = _bind(owner, fn, args, defaults)
    try:
        plant = fn(**kwargs)
    except (ValueError, TypeError) as exc:  # the factory's own validation of its settings
        raise PlantArgError(f"{owner}: {exc}") from None
    return _check_plant(spec, form, plant)


def _builtin(args: Mapping[str, Any], defaults: Mapping[str, Any]):
    from .heron import HeronParams, HeronPlant

    # HeronParams fields (m, Iz, X_u, latency, ...) may be given directly as settings.
    pfields = {f.name: f for f in dataclasses.fields(HeronParams)}
    top = inspect.signature(HeronPlant).parameters
    pkw = {k: v for k, v in args.items() if k in pfields and k not in top}
    rest = {k: v for k, v in args.items() if k not in pkw}
    kwargs = _bind("plant 'builtin'", HeronPlant, rest, defaults, extra_ok=pfields)
    if pkw:
        if kwargs.get("params") is not None:
            raise PlantArgError(f"plant 'builtin': give either params or the HeronParams settings {sorted(pkw)}")
        pkw = {k: _coerce("plant 'builtin'", k, v, float) for k, v in pkw.items()}
        try:
            kwargs["params"] = HeronParams(**pkw)
        except ValueError as exc:
            raise PlantArgError(f"plant 'builtin': {exc}") from None
    try:
        return HeronPlant(**kwargs)
    except ValueError as exc:
        raise PlantArgError(f"plant 'builtin': {exc}") from None


def _rosbridge(spec: str, args: Mapping[str, Any], defaults: Mapping[str, Any]):
    from .rosbridge import RosbridgeConfig, RosbridgePlant, parse_ws_url

    try:
        parse_ws_url(spec)
    except ValueError as exc:
        raise PlantSpecError(spec, "ws://HOST:PORT", str(exc)) from None
    kw = {**defaults, **args}
    kw.pop("seed", None)  # a real boat has none
    for name in _SIM_ONLY:
        val = kw.pop(name, None)
        if val is not None and not (isinstance(val, (int, float)) and val == 0):
            raise PlantArgError(f"{name}={val!r} cannot be applied to the remote plant {spec}; set it on the "
                                f"simulator instead (e.g. `usv-nmpc serve-sim --noise-std 0.1 --latency 0.05`)")
    fields = {f.name for f in dataclasses.fields(RosbridgeConfig)} - {"host", "port"}
    unknown = sorted(set(kw) - fields)
    if unknown:
        raise PlantArgError(f"unknown setting(s) {unknown} for a rosbridge plant; RosbridgeConfig has {sorted(fields)}")
    hints = typing.get_type_hints(RosbridgeConfig)
    params = inspect.signature(RosbridgeConfig).parameters
    kw = {k: _coerce(f"plant {spec!r}", k, v, _target_type(params[k], hints)) for k, v in kw.items()}
    try:
        return RosbridgePlant(RosbridgeConfig.from_url(spec, **kw))
    except ValueError as exc:
        raise PlantArgError(f"plant {spec!r}: {exc}") from None


def _load_object(spec: str, form: str, target: str) -> Any:
    """'pkg.mod:attr.sub' -> the object; PlantSpecError saying what failed."""
    mod_name, _, attr = target.partition(":")
    if not mod_name or not attr:
        raise PlantSpecError(spec, form, f"expected package.module:factory, got {target!r}")
    try:
        module = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name and (mod_name == exc.name or mod_name.startswith(exc.name + ".")):
            raise PlantSpecError(spec, form, f"module {exc.name!r} not found (is the package installed in "
                                             "this environment?)") from None
        raise PlantSpecError(spec, form, f"importing {mod_name!r} failed: {exc}") from None
    except Exception as exc:  # the module itself is broken
        raise PlantSpecError(spec, form, f"importing {mod_name!r} failed: {type(exc).__name__}: {exc}") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            public = sorted(n for n in dir(module) if not n.startswith("_") and callable(getattr(module, n)))
            raise PlantSpecError(spec, form, f"module {mod_name!r} has no attribute {attr!r}"
                                             + (f" (callables there: {', '.join(public[:12])})" if public else ""))
        obj = getattr(obj, part)
    if not callable(obj):
        raise PlantSpecError(spec, form, f"{target} is a {type(obj).__name__}, not a callable that returns a Plant")
    return obj


def available_plants() -> dict[str, str]:
    """Plant names you can pass as a spec: 'builtin' and every registered entry point (name -> target)."""
    out = {"builtin": "usv_nmpc.plant.heron:HeronPlant"}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        out.setdefault(ep.name, ep.value)
    return out


def factory_parameters(spec: str = "builtin") -> set[str] | None:
    """The settings the factory of `spec` takes by name (for builtin: HeronPlant's and HeronParams'
    fields), or None when that cannot be told (a factory taking **kwargs, or no signature); resolving
    the spec raises PlantSpecError as make_plant would."""
    spec = (spec or "builtin").strip()
    if spec == "builtin":
        from .heron import HeronParams, HeronPlant

        return set(inspect.signature(HeronPlant).parameters) | {f.name for f in dataclasses.fields(HeronParams)}
    if spec.startswith("ws://"):
        from .rosbridge import RosbridgeConfig

        return {f.name for f in dataclasses.fields(RosbridgeConfig)} - {"host", "port"}
    if ":" in spec:
        fn = _load_object(spec, "package.module:factory", spec)
    else:
        eps = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
        if not eps:
            raise PlantSpecError(spec, "not one of the four forms", f"no plant of that name is registered; "
                                 f"registered: {', '.join(sorted(available_plants()))}")
        fn = _load_object(spec, f"entry point in {ENTRY_POINT_GROUP} -> {eps[0].value}", eps[0].value)
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def make_plant(spec: str = "builtin", args: Mapping[str, Any] | Iterable[str] | None = None, **defaults):
    """Build the plant named by `spec` (see the module docstring for the four forms).

    args: the user's settings (a mapping, or KEY=VALUE strings as from --plant-arg); each must be
        a parameter of the factory (HeronPlant or a HeronParams field for builtin, a RosbridgeConfig
        field for ws://), else PlantArgError lists what it takes. Values are coerced to the
        parameter's annotated type.
    defaults: the caller's settings (seed=..., noise_std=...); passed where the factory takes them,
        silently dropped where it does not if unset (None, 0) or a seed, refused otherwise.
    Raises PlantSpecError (a ValueError) naming the form and what failed, PlantArgError for bad settings.
    """
    spec = (spec or "builtin").strip()
    if args is None:
        args = {}
    elif not isinstance(args, Mapping):
        args = parse_plant_args(args)
    if spec == "builtin":
        return _builtin(args, defaults)
    if spec.startswith("ws://"):
        return _rosbridge(spec, args, defaults)
    if "://" in spec:
        raise PlantSpecError(spec, "ws://HOST:PORT", "only plain ws://HOST:PORT rosbridge addresses are supported")
    if ":" in spec:
        form = "package.module:factory"
        return _call(spec, form, _load_object(spec, form, spec), args, defaults)
    form = f"entry point in {ENTRY_POINT_GROUP}"
    eps = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
    if not eps:
        names = sorted(available_plants())
        raise PlantSpecError(spec, "not one of the four forms",
                             f"no plant of that name is registered; registered: {', '.join(names)}. "
                             f"Expected {PLANT_HELP}")
    ep = eps[0]
    return _call(spec, form, _load_object(spec, f"{form} -> {ep.value}", ep.value), args, defaults)


__all__ = ["make_plant", "factory_parameters", "parse_plant_args", "available_plants", "PlantSpecError", "PlantArgError",
           "ENTRY_POINT_GROUP", "PLANT_HELP", "PLANT_ARG_HELP", "FORMS"]

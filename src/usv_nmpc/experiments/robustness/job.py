"""The jobs of the robustness study, each in an engine worker (plain-data payloads, no file read).

- `data_job`: one point's data on the study's boat (the built-in Heron by default) at the point's
  actuation latency (and current, if the data has it), for one seed. Points whose data is the same
  (e.g. the current points, whose current acts in the closed loop only) share one data job.
- the networks: ordinary training jobs (experiments/jobs.py, noise augmentation matched to the point's
  sigma), one per network, data and variant, so points sharing them train them once (stage.py).
- `robustness_job`: one point and one seed: identifies every non-network model on the point's data,
  loads the trained networks and flies the velocity tasks and the S map (fitted to the boat,
  control/mission_fit.py) on that boat with the point's measurement noise, latency and water current:
  the Heron's own settings, another boat's own or the wrappers of plant/wrappers.py. The current is in
  the closed loop only (unless the payload says otherwise): the models never saw it, which is the
  mismatch the study asks about.
"""
from __future__ import annotations

import math
import time
from typing import Any, Mapping

AUGMENT = "augment"  # thesis 4.5.3: inputs augmented with the point's sigma, clean targets, clean-val checkpoint
NO_AUGMENT = "none"  # trained on the clean data as is (the clean networks' rule)
TRAINING_VARIANTS = (AUGMENT, NO_AUGMENT)
S_MAP = "s"  # the S map of thesis 4.6.2 (control.missions)


def current_vector(speed: float, direction_deg: float) -> tuple[float, float]:
    """World ENU current [m/s] of `speed` flowing toward `direction_deg` (counter-clockwise from east)."""
    a = math.radians(direction_deg)
    return float(speed * math.cos(a)), float(speed * math.sin(a))


def training_variant(noise_std: float, rule: str) -> str:
    """The training variant a network gets at a point of sigma `noise_std` (recorded in the result)."""
    if rule not in TRAINING_VARIANTS:
        raise ValueError(f"noise training rule must be one of {TRAINING_VARIANTS}, got {rule!r}")
    if rule == NO_AUGMENT or noise_std == 0.0:
        return "clean data, no augmentation"
    return f"input augmentation sigma = {noise_std:g}, clean targets, clean-validation checkpoint"


GRID_SET = ("seed", "noise_std", "latency", "disturbance", "initial_eta", "current")  # plant settings the grid owns


def _plant(point: Mapping, seed: int, direction_deg: float, *, noisy: bool = True, current: bool = True,
           initial_eta=(0.0, 0.0, 0.0), plant_args: Mapping | None = None, spec: str = "builtin"):
    """The study's plant (with its other settings) at the point's noise, latency and current: the built-in
    Heron's own settings, another boat's own or the wrappers' (plant/wrappers.py), in the mission's frame."""
    from ...plant.disturbance import Disturbance
    from ...plant.factory import make_plant

    c = float(point["current"]) if current else 0.0
    sigma = float(point["noise_std"]) if noisy else 0.0
    latency = float(point["latency_ms"]) / 1000.0
    if spec == "builtin":
        dist = Disturbance(current_velocity=current_vector(c, direction_deg)) if c else None
        return make_plant("builtin", dict(plant_args or {}), seed=seed, noise_std=sigma, latency=latency,
                          disturbance=dist, initial_eta=initial_eta)
    from ...plant.frames import MissionFramePlant
    from ...plant.wrappers import disturbed_plant

    plant = disturbed_plant(spec, dict(plant_args or {}), seed=seed, noise_std=sigma, latency=latency,
                            current=current_vector(c, direction_deg) if c else None)
    return MissionFramePlant(plant, initial_eta)


def data_job(payload: Mapping[str, Any]) -> dict:
    """The engine's job function: a point's training and validation data for one seed (dataset payloads)."""
    from ...data.collect import collect_dataset
    from ..jobs import dataset_payload

    p = payload
    point, seed, direction = p["point"], int(p["seed"]), float(p["current_direction_deg"])
    args, spec = p.get("plant_args") or {}, p.get("plant_spec", "builtin")
    t0, c0 = time.perf_counter(), time.process_time()
    data_plant = lambda s: _plant(point, s, direction, noisy=False, current=bool(p["current_in_data"]),  # noqa: E731
                                  plant_args=args, spec=spec)
    train = collect_dataset(float(p["train_duration"]), 2 * seed, plant=data_plant(2 * seed), progress=False)
    val = collect_dataset(float(p["val_duration"]), 2 * seed + 1, plant=data_plant(2 * seed + 1), progress=False)
    return {"train": dataset_payload(train), "val": dataset_payload(val),
            "seconds": {"data": time.perf_counter() - t0, "data_cpu": time.process_time() - c0}}


def data_key(point: Mapping, seed: int, current_in_data: bool) -> str:
    """The data a point trains on: its latency (and current, when the data has it) and the seed."""
    cur = f" current={float(point['current']):g}" if current_in_data else ""
    return f"data latency={float(point['latency_ms']):g}ms{cur} seed={int(seed)}"


def network_config(p: Mapping, name: str, point: Mapping, seed: int) -> dict:
    """A network's training config at a point (the point's sigma as augmentation under AUGMENT)."""
    cfg = dict(p["architectures"][name], epochs=int(p["epochs"][name]), seed=int(seed), torch_threads=1)
    if p["noise_training"] == AUGMENT and float(point["noise_std"]) > 0:
        cfg["noise_std"] = float(point["noise_std"])
    return cfg


def _models(p: Mapping, train, val) -> tuple[dict, dict]:
    """The identified models fitted here on the point's data; the networks loaded from the payload."""
    import tempfile
    from pathlib import Path

    from ...engine import report_progress
    from ...engine.payloads import unpack_folder
    from ...models.base import load_predictor
    from ...models.registry import is_reference, predictor_class

    point = p["point"]
    variant = training_variant(float(point["noise_std"]), p["noise_training"])
    models, training = {}, {}
    names = list(p["identified"]) + list(p["networks"])
    for i, name in enumerate(names):
        if name in p["identified"]:
            t0, c0 = time.perf_counter(), time.process_time()
            models[name] = predictor_class(name)().fit(train, val, progress=False)
            training[name] = {"variant": "the plant's own equations (a reference)" if is_reference(name)
                              else "identified on the clean data",
                              "fit_seconds": time.perf_counter() - t0, "fit_cpu_seconds": time.process_time() - c0}
        else:
            rec = p["trained"][name]
            with tempfile.TemporaryDirectory(prefix="usv-nmpc-grid-") as tmp:
                models[name] = load_predictor(unpack_folder(rec["artifact"], Path(tmp) / name))
            # wall and CPU seconds of the training (a shared machine: the wall includes waiting; the benchmark
            # reads the CPU); a network shared with another point reports its one training
            training[name] = {"variant": variant, "epochs": int(p["epochs"][name]),
                              "fit_seconds": float(rec["fit_seconds"]),
                              "fit_cpu_seconds": float(rec.get("fit_cpu_seconds", rec["fit_seconds"]))}
        report_progress(0.5 * (i + 1) / len(names))
    return models, training


def _fitted_s_map(mission, spec: str, args: Mapping, memo: dict):
    """The S map scaled to the boat's capability (measured once per job on the bare plant)."""
    from ...control.mission_fit import fit_mission
    from ...data.capability import measure_capability
    from ...plant.factory import make_plant

    if "mission" not in memo:
        cap = measure_capability(make_plant(spec, dict(args)))
        memo["mission"], memo["check"] = fit_mission(mission, cap)
    return memo["mission"]


def _task(task: str, p: Mapping):
    """The task the grid flies: its feasible variant when the settings carry one (stage.grid_variants)."""
    from dataclasses import replace

    from ...control.references import Reference, Sinusoid
    from ..stages.velocity import TASKS

    pieces = (p.get("references") or {}).get(task)
    if not pieces:
        return task
    ref = Reference([Sinusoid(a, b, c, f, s, float("inf") if e is None else e)
                     for a, b, c, f, s, e in pieces], f"{task}-{p['task_variant']}")
    return replace(TASKS[task], reference=lambda d: ref, boat_units=True)


def robustness_job(payload: Mapping[str, Any]) -> dict:
    """The engine's job function (see the module docstring); returns the point's numbers per model.
    One torch thread, as in an engine worker, so a job run in this process gives the worker's numbers."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _robustness_job(payload)
    finally:
        torch.set_num_threads(threads)


def _robustness_job(payload: Mapping[str, Any]) -> dict:
    from ...control.mission_run import run_mission
    from ...control.missions import get_mission
    from ...engine import report_progress
    from ..evaluation import evaluate_horizon, noisy_input_mse
    from ..stages.position import controller_for, path_metrics
    from ..stages.velocity import run_velocity_task

    from dataclasses import replace

    from .. import builds
    from ..jobs import payload_dataset

    p = payload
    built_at = builds.mark()[0]
    point, seed, H, direction = p["point"], int(p["seed"]), int(p["horizon"]), float(p["current_direction_deg"])
    args = p.get("plant_args") or {}
    spec = p.get("plant_spec", "builtin")
    t0 = time.perf_counter()
    train, val = payload_dataset(p["train"]), payload_dataset(p["val"])
    t_data, c_data = float(p["data_seconds"]["data"]), float(p["data_seconds"]["data_cpu"])
    models, training = _models(p, train, val)
    open_loop = {k: float(v) for k, v in evaluate_horizon(models, val, H).mse.items()}
    # the same windows with the point's measurement noise on the inputs: the open loop the controller meets
    open_loop_noisy = noisy_input_mse(models, val, H, float(point["noise_std"]), seed=10_000 + seed)
    fit: dict = {t: {} for t in p["tasks"] if t != S_MAP}
    s_fit: dict = {}
    s_map: dict = {}
    saturated: dict = {}  # task -> model -> share of updates with a thruster at a bound
    build_s, loop_s, compiled_here = {}, {}, 0
    runs = len(models) * len(p["tasks"])
    done = 0
    for name, model in models.items():
        build_s[name], loop_s[name] = 0.0, 0.0
        for task in p["tasks"]:
            t1 = time.perf_counter()
            if task == S_MAP:
                mission = get_mission(S_MAP)
                if p.get("s_u_ref") and float(p["s_u_ref"]) != mission.u_ref:
                    mission = replace(mission, u_ref=float(p["s_u_ref"]))
                if spec != "builtin":  # the S map fitted to the boat, as the position stage does
                    mission = _fitted_s_map(mission, spec, args, s_fit)
                ctrl = controller_for(model, H)
                b, compiled = ctrl.ocp.handle.seconds, ctrl.ocp.handle.built
                plant = _plant(point, seed, direction, initial_eta=mission.start, plant_args=args, spec=spec)
                run = run_mission(plant, ctrl, mission, record_predictions=False)
                s_map[name] = {**path_metrics(mission, run.true_eta[:, :2]), "status": run.status,
                               "completion_s": run.completion_s, "qp_failures": int(sum(run.failures.values())),
                               "saturation": (run.saturation or {}).get("share")}
            else:
                plant = _plant(point, seed, direction, plant_args=args, spec=spec)
                _, met = run_velocity_task(model, _task(task, p), H, seed=seed, duration=float(p["durations_s"][task]),
                                           noise_std=float(point["noise_std"]), plant=plant)
                b, compiled = met["build_s"], met["solver_built"]
                fit[task][name] = float(met["fit"])
                saturated.setdefault(task, {})[name] = met["saturation"]["share"]
            build_s[name] += b
            compiled_here += int(bool(compiled))
            loop_s[name] += time.perf_counter() - t1 - b
            done += 1
            report_progress(0.5 + 0.5 * done / runs)
    return {"point": dict(point), "seed": seed, "horizon": H, "fit": fit, "s_map": s_map, "saturation": saturated,
            "open_loop_mse": open_loop, "open_loop_mse_noisy": open_loop_noisy, "training": training,
            "seconds": {"data": t_data, "data_cpu": c_data,
                        "training": {k: v["fit_seconds"] for k, v in training.items()},
                        "training_cpu": {k: v["fit_cpu_seconds"] for k, v in training.items()},
                        "solver_builds": build_s, "solvers_compiled": compiled_here, "closed_loop": loop_s,
                        "total": time.perf_counter() - t0 + t_data + sum(
                            float(v["fit_seconds"]) for k, v in training.items() if k in p["networks"])},
            "builds": builds.job_builds(built_at),
            "rows": {"train": len(train), "val": len(val)},
            **({"s_map_fit": s_fit["check"].to_dict()} if s_fit.get("check") is not None else {})}


__all__ = ["AUGMENT", "GRID_SET", "NO_AUGMENT", "S_MAP", "TRAINING_VARIANTS", "current_vector", "data_job", "data_key",
           "network_config", "robustness_job", "training_variant"]

"""The velocity tasks of thesis 4.5 and one closed-loop run of a task (velocity.py has the study and the
stage; its module docstring the tasks' run lengths and fit windows)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ...config import NOISE_STD
from ...control import references as refs
from ...control.controller import RtiController
from ...control.loop import STALE_STATUS, ClosedLoopLog, run_closed_loop
from ...control.options import VelocityOcpOptions
from ...control.saturation import run_saturation
from ...models.metrics import fit_percent
from ...utils.io import atomic_write_bytes, atomic_write_json, atomic_write_text


@dataclass(frozen=True)
class VelocityTask:
    name: str
    reference: Callable[[float], refs.Reference]
    duration: float  # [s], our choice (module docstring)
    noise_std: float  # on measured (u, v, r)
    axis: int  # 0 surge, 2 yaw rate: the commanded component scored by the fit
    fit_from: float  # [s] start of the fit window (Tables 4.7/4.8)
    boat_units: bool = False  # the reference is already in the boat's units (a feasible variant): not rescaled


TASKS = {
    "yaw": VelocityTask("yaw", refs.yaw_task, 40.0, 0.0, 2, 0.0),
    "surge": VelocityTask("surge", refs.surge_task, 40.0, 0.0, 0, 2.0),
    "noisy-surge": VelocityTask("noisy-surge", refs.noisy_surge_task, 30.0, NOISE_STD, 0, 2.0),
    "noisy-yaw": VelocityTask("noisy-yaw", refs.noisy_yaw_task, 30.0, NOISE_STD, 2, 0.0),
}


def get_task(name: str) -> VelocityTask:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown velocity task {name!r}; choose one of {sorted(TASKS)}") from None


def task_fit(log: ClosedLoopLog, task: VelocityTask) -> float:
    """Eq. (4.8) on the true response; on a boat that reports no ground truth, on the measured one."""
    m = log.t >= task.fit_from - 1e-9
    y = log.true_nu[m, task.axis]
    if not np.all(np.isfinite(y)):
        y = log.nu[m, task.axis]
    return float(fit_percent(log.ref[m, task.axis], y))


def run_velocity_task(model, task: str | VelocityTask, horizon: int, *, seed: int = 0,
                      options: VelocityOcpOptions | None = None, duration: float | None = None,
                      noise_std: float | None = None, plant=None, controller: RtiController | None = None,
                      progress: bool = False, plant_spec: str = "builtin", plant_args=None) -> tuple[ClosedLoopLog, dict]:
    """One closed-loop run; returns (log, metrics).

    The plant: `plant` if given, else a fresh one from `plant_spec` (the built-in Heron by default).
    The task's reference is scaled to the velocity ranges of the model's boat (`references.boat_scale`,
    1 on the Heron), the thrust bounds are that boat's, and a plant declaring other limits is refused.
    """
    from ...models.boat import check_same_boat, model_boat
    from ...plant.base import plant_limits
    from ...plant.heron import HeronPlant
    from ...plant.wrappers import disturbed_plant

    task = get_task(task) if isinstance(task, str) else task
    duration = task.duration if duration is None else float(duration)
    sigma = task.noise_std if noise_std is None else float(noise_std)
    boat = model_boat(model)
    if plant is None:
        plant = (HeronPlant(seed=seed, noise_std=sigma) if plant_spec == "builtin" and not plant_args
                 else disturbed_plant(plant_spec, plant_args, seed=seed, noise_std=sigma))
    check_same_boat(boat, plant_limits(plant), "the plant", getattr(model, "name", "model"))  # before any build
    if controller is None:
        from ..prebuild import velocity_controller  # what experiments/prebuild.py compiles ahead

        controller = RtiController(model, options) if options else velocity_controller(model, horizon)
    scale = np.ones(3) if task.boat_units else refs.boat_scale(boat.nu_min, boat.nu_max)
    log = run_closed_loop(plant, controller, refs.scaled(task.reference(duration), scale), duration,
                          progress=progress)
    metrics = {"task": task.name, "model": getattr(model, "name", "model"), "horizon": controller.horizon,
               "duration_s": duration, "noise_std": sigma, "seed": seed, "fit": task_fit(log, task),
               "fit_window_from_s": task.fit_from, "fit_axis": "uvr"[task.axis],
               "timing_ms": log.timing_ms, "qp_failures": sum(log.failures.values()), "failures": log.failures,
               "build_s": controller.build_seconds, "solver_built": controller.ocp.handle.built,
               "boat": boat.name, "boat_is_heron": boat.is_heron, "boat_limits": boat.describe(),
               "reference_scale": [float(x) for x in scale],
               "thrust_bounds": [controller.options.thrust_min, controller.options.thrust_max],
               "weights": controller.options.weights_record(),
               "saturation": run_saturation(log.tau, log.status, controller.options.thrust_box(), STALE_STATUS)}
    return log, metrics


def write_run(out_dir: Path, log: ClosedLoopLog, metrics: dict, figure: bytes | None = None) -> None:
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "log.csv", log.to_csv())
    atomic_write_json(out_dir / "metrics.json", metrics)
    if figure is not None:
        atomic_write_bytes(out_dir / "figure.png", figure)


__all__ = ["TASKS", "VelocityTask", "get_task", "run_velocity_task", "task_fit", "write_run"]

"""Velocity-control experiments of thesis 4.5 on the built-in Heron: tasks, runs, the study, the pipeline stage.

Figures are in velocity_figures.py, Tables 4.6-4.8 in velocity_tables.py.

Tasks (references in control/references.py):
- "yaw" (4.5.1) and "surge" (4.5.2): two halves with different biases, noiseless, H in {5, 12, 20};
- "noisy-surge" and "noisy-yaw" (4.5.3): sigma = config.NOISE_STD on the measured (u, v, r), H = 20,
  the noise-trained networks (the identified models fly as they are).
Run length: the thesis does not state it. Its figures show several periods of the 0.3 Hz / 0.2 Hz
sinusoids in each half; we use 40 s for the two-half tasks (20 s = 6 periods per half) and 30 s for
the noisy ones (6 periods).
Fit: eq. (4.8) between the reference and the TRUE (noise-free) response; window t >= 2 s for surge
(Table 4.7), the whole run for yaw rate (Table 4.8); the noiseless tasks use the same windows.
Timing: per update, preparation and solve separately, wall clock and thread CPU (Table 4.6, from the
noiseless yaw runs), and beside it plain acados timed in the same process (experiments/peers/timing.py).
"""
from __future__ import annotations

import sys
from pathlib import Path

from ...config import HORIZONS, NOISE_STD, TS
from ...control import references as refs
from ...control.feasible import RULE
from ...control.loop import ClosedLoopLog
from ...control.weights import THESIS_VELOCITY_Q, THESIS_VELOCITY_R
from ...models.base import load_predictor
from ...models.registry import label
from ...utils.io import atomic_write_bytes, atomic_write_json
from ...utils.progress import progress_bar
from ..peers.timing import peer_setting, timed_on_plant
from ..prebuild import NMPC, PEER, velocity_controller
from ..study_models import (identified_models, identified_paths, in_study_order, is_reference, network_dirs,
                            references, study_horizons, unavailable_references)
from .velocity_ceilings import CEILINGS_VERSION, ceiling_block, open_loop_ceilings
from .velocity_figures import plot_velocity
from .velocity_tables import format_velocity_tables
from .velocity_tasks import TASKS, VelocityTask, get_task, run_velocity_task, task_fit, write_run  # noqa: F401
from .velocity_variants import VARIANT_SEEDS


# ------------------------------------------------------------------------------------ study
def run_velocity_study(models: dict, noisy_models: dict, out_dir, progress: bool = True, *, seed: int = 0,
                       horizons=HORIZONS, duration: dict | None = None, noisy_horizon: int = 20,
                       plant_spec: str = "builtin", plant_args=None, tasks=None, noise_std: float | None = None,
                       peers: dict | None = None) -> dict:
    """All of 4.5: yaw and surge at each H with `models[H][name]`, noisy tasks at H = 20 with `noisy_models`.

    models: {H (int or str): {name: Predictor}}; noisy_models: {name: Predictor} (H = 20). Models run
    in the study's order (`study_models`), any other name after them.
    Writes per-run log CSVs, figures and velocity.json under out_dir; returns the summary dict
    {"timing_ms", "fit", "noisy_fit", "qp_failures", "figures", "durations_s"}.
    peers: {"enabled", "updates"} (peers.timing.peer_setting): after each yaw run, time plain acados beside
    ours (timing_ms[H][name]["peer"]); None or disabled: not timed.
    """
    out = Path(out_dir)
    dur = {k: t.duration for k, t in TASKS.items()} | dict(duration or {})
    res = {"timing_ms": {}, "fit": {"yaw": {}, "surge": {}}, "noisy_fit": {"surge": {}, "yaw": {}},
           "qp_failures": {}, "build_s": {}, "figures": [], "durations_s": dur}
    jobs = []
    tasks = list(TASKS) if tasks is None else list(tasks)  # the study file's [tasks] velocity
    for H in horizons:
        hm = models.get(H, models.get(str(H), {}))
        for task in ("yaw", "surge"):
            if task not in tasks:
                continue
            for name in in_study_order(hm):
                jobs.append((task, H, name, hm[name]))
    for task in ("noisy-surge", "noisy-yaw"):
        if task not in tasks:
            continue
        for name in in_study_order(noisy_models):
            jobs.append((task, noisy_horizon, name, noisy_models[name]))
    bar = progress_bar(total=len(jobs), desc="velocity NMPC runs", unit="run", enabled=progress, leave=True)
    groups: dict[tuple[str, int], dict[str, ClosedLoopLog]] = {}
    for task, H, name, model in jobs:
        bar.set_postfix_str(f"{task} H={H} {name}")
        sigma = noise_std if noise_std is not None and TASKS[task].noise_std > 0 else None
        log, met = run_velocity_task(model, task, H, seed=seed, duration=dur[task], noise_std=sigma,
                                     plant_spec=plant_spec,
                                     plant_args=plant_args)
        res.setdefault("boat", met["boat"])
        res.setdefault("boat_is_heron", met["boat_is_heron"])
        res.setdefault("boat_limits", met["boat_limits"])
        res.setdefault("thrust_bounds", {})[name] = met["thrust_bounds"]
        res.setdefault("reference_scale", met["reference_scale"])
        res.setdefault("weights", met["weights"])
        run_dir = out / f"{task}_H{H}" / name
        write_run(run_dir, log, met)
        groups.setdefault((task, H), {})[name] = log
        h = str(H)
        res["qp_failures"].setdefault(task, {}).setdefault(h, {})[name] = met["qp_failures"]
        res.setdefault("saturation", {}).setdefault(task, {}).setdefault(h, {})[name] = met["saturation"]["share"]
        res["build_s"].setdefault(h, {})[name] = met["build_s"]
        if task == "yaw":
            t = met["timing_ms"]
            res["timing_ms"].setdefault(h, {})[name] = {k: t[k] for k in (
                "mean", "median", "max", "prep_mean", "solve_mean", "prep_max", "solve_max", "cpu_mean", "cpu_median")
                if k in t}
            if peers and peers.get("enabled", True) and is_reference(name):
                res["timing_ms"][h][name]["peer"] = {"skipped": "a reference model: not timed against plain acados"}
            elif peers and peers.get("enabled", True):
                bar.set_postfix_str(f"yaw H={H} {name} vs plain acados")
                res["timing_ms"][h][name]["peer"] = _peer_run(model, H, peers, seed, plant_spec, plant_args)
        if task in ("yaw", "surge"):
            res["fit"][task].setdefault(h, {})[name] = met["fit"]
        else:
            res["noisy_fit"][task.split("-")[1]][name] = met["fit"]
        bar.update(1)
    bar.close()
    for (task, H), logs in groups.items():
        noisy = task.startswith("noisy")
        png = plot_velocity(logs, f"{task} tracking, H = {H} ({H * TS:.1f} s)", noisy=noisy)
        rel = f"fig_{task}_H{H}.png"
        atomic_write_bytes(out / rel, png)
        res["figures"].append(rel)
    atomic_write_json(out / "velocity.json", res)
    return res


def _peer_run(model, H: int, peers: dict, seed: int, plant_spec: str, plant_args) -> dict:
    """Ours and plain acados on the noiseless yaw task, interleaved (peers.timing.velocity_vs_plain)."""
    from ...models.boat import model_boat
    from ..peers.timing import PEER_UPDATES, velocity_vs_plain

    if not timed_on_plant(plant_spec, plant_args) or not model_boat(model).is_heron:
        return {"skipped": "plain acados is timed on the built-in Heron only"}
    n = int(peers.get("updates") or PEER_UPDATES)
    reference = TASKS["yaw"].reference(n * TS)
    return velocity_vs_plain(model, velocity_controller(model, H), reference, n, seed)


# ------------------------------------------------------------------------------------ pipeline stage
QUICK_DURATION_S = 12.0  # --quick: a few reference periods per task, enough to exercise every path


def velocity_settings(ctx) -> dict:
    horizons = study_horizons(ctx)
    dur = {k: (QUICK_DURATION_S if ctx.quick else t.duration) for k, t in TASKS.items()}
    return {"horizons": horizons, "noisy_horizon": max(horizons), "durations_s": dur,
            "seed": int(ctx.options.get("seed", 0)), "Q": THESIS_VELOCITY_Q, "R": THESIS_VELOCITY_R,
            "tasks": list(ctx.options.get("velocity_tasks") or TASKS),
            "noise_std": float(ctx.options.get("noise_std", NOISE_STD)), "peers": peer_setting(ctx),
            "ceilings": CEILINGS_VERSION,
            "variants": {"enabled": bool(ctx.options.get("variants", True)), "seeds": VARIANT_SEEDS, "rule": RULE}}


def _solver_entries(ctx, s: dict) -> list[dict]:
    """The velocity NMPCs (and plain-acados peers) the stage's runs construct: experiments/prebuild.py."""
    plain = s["peers"]["enabled"] and timed_on_plant(ctx.options.get("plant", "builtin"), ctx.options.get("plant_args"))
    horizons = list(s["horizons"]) if {"yaw", "surge"} & set(s["tasks"]) else []  # the two-half tasks fly every H
    if {"noisy-surge", "noisy-yaw"} & set(s["tasks"]) and s["noisy_horizon"] not in horizons:
        horizons.append(s["noisy_horizon"])  # the noise-trained networks: the clean ones' architecture
    folders = dict(identified_paths(ctx))
    nets = network_dirs(ctx)
    out = []
    for H in horizons:
        dirs = folders | {m: ctx.stage_dir("neural") / hs[str(H)] for m, hs in nets.items() if str(H) in hs}
        for m, d in dirs.items():
            out.append({"model_dir": str(d), "horizon": H, "solver": NMPC})
            if plain and "yaw" in s["tasks"] and not is_reference(m):  # timed beside ours on the yaw runs
                out.append({"model_dir": str(d), "horizon": H, "solver": PEER})
    return out


def _run_velocity(ctx, folder: Path) -> dict:
    s = velocity_settings(ctx)
    from ..prebuild import prebuild

    prebuild(_solver_entries(ctx, s), workers=ctx.options.get("workers"), progress=ctx.progress,
             desc="velocity solver builds", engine=ctx.engine)
    dirs = _model_dirs(ctx, s)
    # each folder loaded once: the identified models are in every horizon's dict and the noisy one
    folders = dict.fromkeys(str(p) for by_name in (*dirs[0].values(), dirs[1]) for p in by_name.values())
    loaded = {p: load_predictor(p) for p in folders}
    fixed = {m: loaded[str(p)] for m, p in identified_paths(ctx).items()}
    models = {H: {m: loaded[str(p)] for m, p in by_name.items()} for H, by_name in dirs[0].items()}
    noisy_models = {m: loaded[str(p)] for m, p in dirs[1].items()}
    spec, args = ctx.options.get("plant", "builtin"), ctx.options.get("plant_args")
    res = run_velocity_study(models, noisy_models, folder, ctx.progress, seed=s["seed"], horizons=s["horizons"],
                             duration=s["durations_s"], noisy_horizon=s["noisy_horizon"], plant_spec=spec,
                             plant_args=args, tasks=s["tasks"], noise_std=s["noise_std"], peers=s["peers"])
    res["ceilings"] = _ceilings(ctx, s, res, fixed, folder)
    if s["variants"]["enabled"]:
        from .velocity_variant_stage import run_variants

        res["variants"] = run_variants(ctx, s, models, noisy_models, fixed, folder, run_task=run_velocity_task,
                                       model_dirs=dirs)
    from .velocity_variant_stage import thesis_comparison

    res["comparison"] = thesis_comparison(res, s["noise_std"])
    atomic_write_json(folder / "velocity.json", res)
    return res


def _model_dirs(ctx, s: dict) -> tuple[dict, dict]:
    """The folders of the stage's models: {H: {name: folder}} (the identified models and the networks
    of that horizon) and the noisy tasks' {name: folder}. The thesis does not retrain the physics
    model on noisy data (4.5.3): the noisy tasks fly it as is, beside the noise-trained networks."""
    fixed = identified_paths(ctx)
    neural = ctx.stage_dir("neural")
    nets, noisy = network_dirs(ctx), network_dirs(ctx, noisy=True)
    H0 = str(s["noisy_horizon"])
    return ({H: dict(fixed) | {m: neural / hs[str(H)] for m, hs in nets.items() if str(H) in hs} for H in s["horizons"]},
            dict(fixed) | {m: neural / hs[H0] for m, hs in noisy.items() if H0 in hs})


def _ceilings(ctx, s: dict, res: dict, fixed: dict, folder: Path) -> dict:
    """Each task's open-loop ceiling (on the study's plant's equations) and truth-NMPC rows."""
    import time

    from ...models.boat import HERON_RECORD, model_boat

    boat = model_boat(next(iter(fixed.values()))) if fixed else HERON_RECORD
    scale = refs.boat_scale(boat.nu_min, boat.nu_max)
    t0 = time.perf_counter()
    if ctx.progress:
        print("velocity: open-loop ceilings of the tasks (dynamic programs, searches)", file=sys.stderr, flush=True)
    ol = open_loop_ceilings({t: TASKS[t] for t in s["tasks"]}, s["durations_s"], scale, boat.thrust_bounds,
                            plant_spec=ctx.options.get("plant", "builtin"), plant_args=ctx.options.get("plant_args"),
                            seed=s["seed"], folder=folder)
    block = ceiling_block(res, ol, references(), unavailable_references(ctx))
    res["ceilings_seconds"] = round(time.perf_counter() - t0, 1)
    return block


def _report_velocity(ctx, res: dict) -> str:
    from ..report.captions import figure_md

    rel = f"stages/{ctx.stage_dir('velocity').name}"
    figs = "\n".join(figure_md(f"{rel}/{f}") for f in res.get("figures", []))
    from .velocity_variant_stage import variants_report

    vfigs = "\n".join(figure_md(f"{rel}/{f}") for f in (res.get("variants") or {}).get("figures", []))
    return ("## Velocity NMPC (thesis 4.5, Tables 4.6-4.8, Figs. 4.14-4.23)\n\n" + weights_line(res.get("weights"))
            + format_velocity_tables(res) + "\n" + figs + "\n\n" + variants_report(res) + "\n" + vfigs)


def weights_line(w: dict | None) -> str:
    """The report's line on the weights a stage flew with ("" for results from before they were recorded)."""
    if not w:
        return ""
    f = w.get("factors") or {}
    fmt = lambda v: ", ".join(f"{x:.4g}" for x in v)  # noqa: E731
    scaled = f and not all(k == 1.0 for k in f.get("velocity", []) + f.get("thrust", []))
    how = (f" (factors from the Heron's ranges: velocities {fmt(f['velocity'])}, thrusts {fmt(f['thrust'])}; "
           "each weight divided by its factor squared)" if scaled else "")
    return f"Weights: Q = ({fmt(w['Q'])}), R = ({fmt(w['R'])}), Q_f = ({fmt(w['Qf'])}); {w['source']}{how}.\n\n"


def _summary_velocity(res: dict) -> str:
    parts = [f"noisy {task} fit " + ", ".join(f"{label(m)} {res['noisy_fit'][task][m]:.1f} %"
                                                for m in in_study_order(res["noisy_fit"][task]))
             for task in ("surge", "yaw") if res["noisy_fit"].get(task)]
    bound = [t for t, c in (res.get("ceilings") or {}).items() if c.get("measures_the_thrusters")]
    if bound:
        parts.append("the truth NMPC saturates in over half the updates of " + ", ".join(bound)
                     + " (they measure the thrusters, not the model)")
    return "; ".join(parts)


def _publish_velocity(doc: dict, res: dict) -> None:
    doc["velocity"] = {k: res[k] for k in ("timing_ms", "fit", "noisy_fit", "qp_failures", "boat", "thrust_bounds",
                                           "reference_scale", "weights", "saturation", "ceilings", "variants",
                                           "comparison") if k in res}
    if "ceilings" in res:
        doc.setdefault("ceilings", {})["velocity"] = res["ceilings"]


def stages() -> list:
    from ..pipeline import Stage

    return [Stage("velocity", "velocity NMPC experiments (Tables 4.6-4.8)", _run_velocity,
                  settings=velocity_settings, requires=(*identified_models(), "neural"),
                  publish=_publish_velocity,
                  report=_report_velocity, summary=_summary_velocity, weight=100.0)]

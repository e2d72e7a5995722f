"""Our NMPC timed beside plain acados in the same process: the "x plain acados" columns
of Tables 4.6 and 4.10.

Per model and horizon, after the study's own run: our controller and the same OCP written in plain
acados (experiments/plain_acados*.py) each fly the task in their own closed loop on the built-in
Heron, noiseless, in turns of PEER_TURN updates each with the order swapped every round, so the load
of a shared machine falls on both alike. (Update by update, each update would find the caches the
other's update left: plain acados's update touches more memory than ours (~1 MB), and that
alternation slowed ours 1.5x and plain acados's 1.03x against each flown alone, docs/speed.md; in
turns each update finds its own controller's data in the caches, as on a boat.) Per update: wall
clock (time.perf_counter) and the calling thread's CPU time (time.thread_time, which leaves out
preemptions); the first update (cold start) is left out. The ratio is plain acados / ours on the
thread-CPU median (> 1: ours is faster).
Same problem check: from a reset, both make the loop's first update, and again with the reference
scaled by 0.05 (an interior solution: the task's first plan sits mostly on the thrust bounds); the
first thrusts must agree to FIRST_THRUST_TOL, else the row is marked.
"""
from __future__ import annotations

import gc
import time

import numpy as np

from ...config import TS

FIRST_THRUST_TOL = 1e-6  # [N] the same OCP gives the same first thrust
PEER_UPDATES = 150  # per controller: a bounded extra cost per study
QUICK_PEER_UPDATES = 30
PEER_TURN = 25  # updates of one controller per turn: its caches warm (the turn's first update cold, left to the median)


def peer_setting(ctx) -> dict:
    """{"enabled", "updates"} from the run's options: the study's `peers` key (default on), off in a
    quick run unless `quick_peers` (reproduce --peers) asks for it; `peer_updates` (<= 30 when quick)."""
    o = ctx.options
    on = bool(o.get("peers", True)) and (not ctx.quick or bool(o.get("quick_peers", False)))
    n = int(o.get("peer_updates") or PEER_UPDATES)
    if ctx.quick:
        n = min(n, QUICK_PEER_UPDATES)
    return {"enabled": on, "updates": n}


def timed_on_plant(plant_spec: str, plant_args) -> bool:
    """Plain acados is timed on the built-in Heron only (its peers are written for the Heron's OCP)."""
    return plant_spec == "builtin" and not plant_args


def summarize(wall: list, cpu: list, skip: int = 1) -> dict:
    w, c = np.asarray(wall[skip:]) * 1e3, np.asarray(cpu[skip:]) * 1e3
    return {"median_ms": float(np.median(w)), "mean_ms": float(w.mean()), "cpu_median_ms": float(np.median(c)),
            "cpu_mean_ms": float(c.mean()), "n": int(w.size)}


def interleave(updates: list, n_updates: int, block: int = 1) -> None:
    """Call each loop's update(k), k = 0 .. n_updates - 1, `block` consecutive updates of one loop per
    turn, the loops' order rotated every round; no GC pauses inside. Each loop's own updates run in
    order whatever the block (the same closed loops). block = 1: the loops alternate update by update,
    so every update of one follows the other's and finds its caches evicted by it; a larger block
    keeps a loop's caches warm as when it flies alone, while the machine's load still falls on both
    within a round."""
    if block < 1:
        raise ValueError(f"block must be >= 1 update, got {block}")
    gc.collect()
    gc.disable()
    try:
        for r, k0 in enumerate(range(0, n_updates, block)):
            for j in np.roll(np.arange(len(updates)), -r):
                for k in range(k0, min(k0 + block, n_updates)):
                    updates[j](k)
    finally:
        gc.enable()


def _timed(controller, rec: dict, *args):
    w0, c0 = time.perf_counter(), time.thread_time()
    tau = controller(*args)
    c1, w1 = time.thread_time(), time.perf_counter()
    rec["wall"].append(w1 - w0)
    rec["cpu"].append(c1 - c0)
    return tau


def _first_thrust_diff(controller, plain, problems: list) -> float:
    """Max |first thrust of plain acados - ours| over the problems (call arguments), each from a reset."""
    diff = 0.0
    for args in problems:
        plans = []
        for p in (controller, plain):
            p.reset()
            p(*args)
            plans.append(np.asarray(controller.plan if p is controller else p.last_plan(), float))
        diff = max(diff, float(np.max(np.abs(plans[1][0] - plans[0][0]))))
    return diff


def _result(recs: list, first_thrust_diff: float, fails: list, n: int, build_s: float) -> dict:
    ours, plain = summarize(**recs[0]), summarize(**recs[1])
    return {"usv_nmpc": ours, "plain_acados": plain,
            "ratio_cpu_median": plain["cpu_median_ms"] / ours["cpu_median_ms"],
            "ratio_wall_median": plain["median_ms"] / ours["median_ms"],
            "first_thrust_diff": float(first_thrust_diff),
            "first_thrust_ok": bool(first_thrust_diff <= FIRST_THRUST_TOL),
            "tolerance": FIRST_THRUST_TOL, "updates": int(n), "turn": int(min(PEER_TURN, n)),
            "qp_failures": {"usv_nmpc": int(fails[0]), "plain_acados": int(fails[1])},
            "plain_build_or_load_s": float(build_s)}


def _race(controller, plain, make_plant, loop_args, n_updates: int, diff: float) -> dict:
    """Ours and plain acados each fly their own closed loop on a fresh make_plant(), interleaved;
    loop_args(first observation) -> args(k, observation): the call arguments at update k of that loop."""
    recs, updates = [], []
    for p in (controller, plain):
        p.reset()
        plant = make_plant()
        rec, state = {"wall": [], "cpu": []}, {"obs": plant.reset()}
        args = loop_args(state["obs"])

        def update(k, p=p, plant=plant, rec=rec, state=state, args=args):
            tau = _timed(p, rec, *args(k, state["obs"]))
            state["obs"] = plant.step(tau)

        recs.append(rec)
        updates.append(update)
    f0 = sum(controller.failures.values())
    interleave(updates, n_updates, min(PEER_TURN, n_updates))
    fails = [sum(controller.failures.values()) - f0, plain.failures]
    return _result(recs, diff, fails, n_updates, plain.build_seconds)


def _velocity_options(o) -> dict:
    # the keys benchmarks/bench_peers.py passes too: the same options share one cached plain-acados build
    return {"Q": list(o.Q), "R": list(o.R), "Qf": list(o.terminal_weight), "stage_cost_scale": o.stage_cost_scale,
            "thrust_min": o.thrust_min,
            "thrust_max": o.thrust_max, "qp_solver": o.qp_solver, "qp_solver_iter_max": o.qp_solver_iter_max}


def velocity_peer(model, options):
    """Plain acados on the OCP of our velocity NMPC of `model` with `options` (an RtiController's, the
    boat's thrust bounds applied: VelocityOcpOptions.bounded_for)."""
    from .plain_acados import PlainAcados

    return PlainAcados(model, options.horizon, _velocity_options(options), TS)


def velocity_vs_plain(model, controller, reference, n_updates: int = PEER_UPDATES, seed: int = 0) -> dict:
    """Our velocity `controller` (an RtiController of `model`) against plain acados on `reference`
    (the noiseless yaw task), interleaved; see the module docstring. {"skipped": why} if not comparable."""
    from ...plant.heron import HeronPlant

    o, H = controller.options, controller.horizon
    if abs(o.stage_cost_scale - TS) > 1e-15:
        return {"skipped": "the plain peer weighs stages by Ts (tf = H Ts); these options scale them otherwise"}
    plain = velocity_peer(model, o)
    obs = HeronPlant(seed=seed).reset()
    window = reference.window(0.0, H, TS)
    diff = _first_thrust_diff(controller, plain, [(obs.nu, window), (obs.nu, 0.05 * window)])

    def loop_args(obs0):
        t0 = float(obs0.t)
        return lambda k, ob: (ob.nu, reference.window(float(ob.t) - t0, H, TS))

    return _race(controller, plain, lambda: HeronPlant(seed=seed), loop_args, n_updates, diff)


def position_peer_skip(model, H: int) -> str | None:
    """Why plain acados cannot fly this model's position OCP (None: it can)."""
    if model.transition(H).structure != "recursive":
        return "the plain-acados position peer takes recursive models only"
    return None


def mission_weights(mission) -> tuple:
    """(Q, R, Qf) of a map as the position peer compiles them in (and ours is given them)."""
    return (mission.Q, mission.R, mission.Q if mission.Qf is None else mission.Qf)


def position_peer(model, options, weights):
    """Plain acados on the position OCP of our NMPC of `model` with `options` (a PositionController's) and
    the map's `weights` (compiled into the peer)."""
    from .plain_acados_position import PlainAcadosPosition

    opts = {"thrust_min": options.thrust_min, "thrust_max": options.thrust_max, "qp_solver": options.qp_solver,
            "qp_solver_iter_max": options.qp_solver_iter_max}
    return PlainAcadosPosition(model, options.horizon, opts, weights, TS)


def position_vs_plain(model, controller, mission, n_updates: int = PEER_UPDATES, seed: int = 0) -> dict:
    """Our PositionController (weights set) against plain acados on `mission` (the star map) from its
    start, noiseless, interleaved. Recursive models only; {"skipped": why} otherwise."""
    from ...plant.heron import HeronPlant

    H, o = controller.horizon, controller.options
    why = position_peer_skip(model, H)
    if why:
        return {"skipped": why}
    if abs(o.stage_cost_scale - o.ts) > 1e-15:
        return {"skipped": "the plain peer weighs stages by Ts (tf = H Ts); these options scale them otherwise"}
    weights = mission_weights(mission)
    controller.set_weights(*weights)
    plain = position_peer(model, o, weights)
    obs = HeronPlant(seed=seed, initial_eta=mission.start).reset()
    tracker = mission.tracker(TS, H)
    tracker.update(0.0, obs.eta)
    ref = tracker.reference(np.asarray(obs.eta, float))
    diff = _first_thrust_diff(controller, plain, [(obs.nu, obs.eta, ref), (obs.nu, obs.eta, 0.05 * ref)])

    def loop_args(obs0):
        tr = mission.tracker(TS, H)

        def args(k, ob):
            eta = np.asarray(ob.eta, float)
            tr.update(k * TS, eta)
            return ob.nu, eta, tr.reference(eta)
        return args

    return _race(controller, plain, lambda: HeronPlant(seed=seed, initial_eta=mission.start), loop_args,
                 n_updates, diff)


def ratio_cell(peer: dict | None) -> str:
    """The table cell: "3.21x" (plain acados CPU median / ours), "(!)" when the first thrusts differ."""
    if not peer or "ratio_cpu_median" not in peer:
        return "-"
    mark = "" if peer.get("first_thrust_ok", True) else " (!)"
    return f"{peer['ratio_cpu_median']:.2f}x{mark}"


def ratio_note(peers: list[dict]) -> str:
    """The sentence under a table: what the column is, and any first-thrust mismatch."""
    ran = [p for p in peers if p and "ratio_cpu_median" in p]
    if not ran:
        return ""
    worst = max(p["first_thrust_diff"] for p in ran)
    n, turn = ran[0]["updates"], ran[0].get("turn", 1)  # results before turns: update by update
    bad = sum(not p["first_thrust_ok"] for p in ran)
    how = "update by update" if turn == 1 else f"in turns of {turn} updates"
    s = (f'"× plain acados": plain acados\'s thread-CPU median per update / ours, both flown in this process '
         f"{how} ({n} updates each, noiseless, built-in Heron; > 1: ours is faster). "
         f"First thrust vs plain acados: max |difference| {worst:.1e} N")
    s += (f"; {bad} row(s) marked (!) differ by more than {FIRST_THRUST_TOL:g} N: not the same OCP there."
          if bad else f" (tolerance {FIRST_THRUST_TOL:g} N: the same OCP).")
    return s

"""Position NMPC peers: usv-nmpc's PositionController against the same OCP in plain acados,
usv_nmpc/experiments/plain_acados_position.py (the one copy the study times too; its docstring says
how it is written and what it flies)."""
from __future__ import annotations

import numpy as np

from usv_nmpc.experiments.peers.plain_acados import solver_stats
from usv_nmpc.experiments.peers.plain_acados_position import PlainAcadosPosition


class UsvNmpcPosition:
    """usv-nmpc's PositionController as shipped, behind the same calls."""

    def __init__(self, model, H: int, weights):
        from usv_nmpc.control.options import PositionOcpOptions
        from usv_nmpc.control.position_controller import PositionController

        self.controller = PositionController(model, PositionOcpOptions(horizon=H))
        self.controller.set_weights(*weights)
        self.build_seconds = float(self.controller.build_seconds)
        o = self.controller.options
        self.options = {"thrust_min": o.thrust_min, "thrust_max": o.thrust_max, "qp_solver": o.qp_solver,
                        "qp_solver_iter_max": o.qp_solver_iter_max}
        if abs(o.stage_cost_scale - o.ts) > 1e-15:
            raise ValueError("the plain peer weighs stages by Ts (tf = H Ts); usv-nmpc's stage_cost_scale differs")

    def reset(self) -> None:
        self.controller.reset()

    def __call__(self, nu, eta, ref):
        return self.controller(nu, eta, ref)

    def last_plan(self) -> np.ndarray:
        return self.controller.plan

    def stats(self) -> dict:
        return solver_stats(self.controller.ocp.solver)

    @property
    def failures(self) -> int:
        return int(self.controller.failure_count)


def make_peers(model, H: int, Ts: float, plain_opts: dict | None = None):
    from usv_nmpc.control.missions import star_mission

    mission = star_mission()
    weights = (mission.Q, mission.R, mission.Q if mission.Qf is None else mission.Qf)
    usv = UsvNmpcPosition(model, H, weights)
    usv.label = "usv-nmpc position"
    plain = PlainAcadosPosition(model, H, dict(usv.options, **(plain_opts or {})), weights, Ts)
    plain.label = "plain acados position"
    return mission, [usv, plain]


def same_ocp_check(peers, mission, H: int, Ts: float, seed: int) -> list[dict]:
    """First update of each peer from a reset on the star map's first problem, and on it with the
    reference scaled by 0.05: max |difference| of the first thrust and plan against usv-nmpc."""
    from usv_nmpc.plant.heron import HeronPlant

    obs = HeronPlant(seed=seed, initial_eta=mission.start).reset()
    tracker = mission.tracker(Ts, H)
    tracker.update(0.0, obs.eta)
    ref = tracker.reference(np.asarray(obs.eta, float))
    out = [{"first_thrust_diff": 0.0, "first_plan_diff": 0.0, "vs": "usv-nmpc RTI"} for _ in peers]
    for r in (ref, 0.05 * ref):
        plans = []
        for p in peers:
            p.reset()
            p(obs.nu, obs.eta, r)
            plans.append(np.asarray(p.last_plan(), float))
            p.reset()
        for o, plan in zip(out, plans):
            o["first_thrust_diff"] = max(o["first_thrust_diff"], float(np.max(np.abs(plan[0] - plans[0][0]))))
            o["first_plan_diff"] = max(o["first_plan_diff"], float(np.max(np.abs(plan - plans[0]))))
    return out


def run_interleaved(peers, mission, n_updates: int, H: int, Ts: float, seed: int, block: int = 1) -> list[dict]:
    """Each peer flies the star map in its own closed loop, `block` updates of each per turn (order
    rotated every round)."""
    from peers.loop import timed_update
    from usv_nmpc.experiments.peers.timing import interleave
    from usv_nmpc.plant.heron import HeronPlant

    plants = [HeronPlant(seed=seed, initial_eta=mission.start) for _ in peers]
    obs = [p.reset() for p in plants]
    trackers = [mission.tracker(Ts, H) for _ in peers]
    rec = [{"wall": [], "cpu": [], "stats": [], "tau": []} for _ in peers]
    for p in peers:
        p.reset()

    def update(j):
        def step(k):
            eta = np.asarray(obs[j].eta, float)
            trackers[j].update(k * Ts, eta)
            ref = trackers[j].reference(eta)
            obs[j] = plants[j].step(timed_update(peers[j], rec[j], obs[j].nu, eta, ref))
        return step

    interleave([update(j) for j in range(len(peers))], n_updates, block)
    return rec

"""One timed update of a peer, as both benchmark loops (velocity, position) record it."""
from __future__ import annotations

import time

import numpy as np


def timed_update(peer, rec: dict, *args) -> np.ndarray:
    """tau = peer(*args), recorded in rec: wall clock and thread CPU (a subprocess peer's own times if it
    keeps them in last_times), then, outside the timed region, the acados timers and the thrust."""
    w0, c0 = time.perf_counter(), time.thread_time()
    tau = peer(*args)
    c1, w1 = time.thread_time(), time.perf_counter()
    remote = getattr(peer, "last_times", None)
    wall, cpu = (remote if remote is not None else (w1 - w0, c1 - c0))
    rec["wall"].append(wall)
    rec["cpu"].append(cpu)
    rec["stats"].append(peer.stats())
    rec["tau"].append(np.asarray(tau, float).copy())
    return tau

"""Peers of the usv-nmpc velocity NMPC for benchmarks/bench_peers.py.

Each peer is a controller with the closed loop's call `tau = controller(nu_measured, ref_window)`
and `reset()`, `stats()` (acados timers of the last update, {} if none) and `name`:

- usv_nmpc.py: the project's controller as shipped (one adapter over its public API).
- plain_acados.py: the same OCP as a user of acados_template writes it (as the thesis did); the code
  lives in usv_nmpc/experiments/plain_acados*.py (the study times it too), re-exported here.
- dompc.py: do-mpc + IPOPT for the Fossen model, run in a subprocess of a separate venv.
- loop.py: one timed update, recorded alike by the velocity and the position loops.
- models.py: the models (a folder of trained ones, or stand-ins with the thesis's shapes).
"""

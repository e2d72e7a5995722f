"""The plain-acados velocity peer: one copy of the code, in usv_nmpc/experiments/plain_acados.py
(the study times it beside ours for Table 4.6); re-exported here for the benchmarks."""
from usv_nmpc.experiments.peers.plain_acados import STATS, PlainAcados, build_solver, quiet_fd  # noqa: F401

"""acados NMPCs around any predictor's `Transition`, the one closed loop, references and missions.

options (acados set-up shared by both OCPs) -> solver (shared build, cache key, x0 wiring, solve) ->
velocity_ocp / pose + position_ocp -> controller (RtiController) / position_controller ->
loop (run_loop, run_closed_loop) / mission_run (run_mission); references, missions, weights;
acados_env (the acados install and the solver cache). Generated-code extensions: ../codegen.
"""

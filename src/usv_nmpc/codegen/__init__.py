"""Every extension of acados's generated code, between models/ and control/.

- `sources`: from a Transition's `CodegenHooks` to C sources (the model step and its Jacobian,
  the x0 map, the condensed prediction) and the weight block they read, or None where the model
  has no hook (then CasADi's code is used).
- `kernels`, `multistep`: the C of standard layers (LSTM / GRU cells, Dense layers) for recursive
  and condensed predictors; `weights`: the weight block and its registry in a solver library.
- `pose_step`, `casadi_abi`: the pose around a model step, and CasADi's generated-code ABI.
- `stage_io`: acados's `custom_update` with the per-stage data of one RTI update in one call.
- `generate`: `SolverCode` (what one solver adds) and `generate_solver`, the code generation with
  it; `acados_patches` holds what acados_template 0.2 offers no extension point for.
- `x0`: the Python side of a compiled x0 map.
"""

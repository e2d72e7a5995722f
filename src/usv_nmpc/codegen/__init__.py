"""Every extension of acados's generated code, between models/ and control/.

- `sources`: from a Transition's `CodegenHooks` to C sources (the model step and its Jacobian,
  the x0 map), or None where the model has no hook (then CasADi's code is used).
- `lstm`, `pose_step`, `casadi_abi`: the hand-written C (CasADi's generated-code ABI).
- `stage_io`: acados's `custom_update` with the per-stage data of one RTI update in one call.
- `generate`: `SolverCode` (what one solver adds) and `generate_solver`, the code generation with
  it; `acados_patches` holds what acados_template 0.2 offers no extension point for.
- `x0`: the Python side of a compiled x0 map.
"""

"""Settings of the NMPCs: one acados set-up (Appendix A) shared by the velocity and position OCPs."""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import ClassVar, Sequence

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS
from . import cpu_target
from .weights import THESIS_VELOCITY_Q, THESIS_VELOCITY_R, BoatUnits, check_weights

NY_X = 7  # position output h_x: x, y, cos psi, sin psi, u, v, r (eq. 3.21)


@dataclass
class AcadosOptions:
    """The acados solver settings both OCPs use; defaults are the thesis's (Appendix A)."""

    horizon: int = 20  # H [steps of Ts]
    # Input bounds [N] (eq. 3.8): one value for both thrusters or a (F_left, F_right) pair; None: those of
    # the boat the model was identified on (model.json "boat", models/boat.py), the Heron's Table 4.1 -19.88 / 33.6 N.
    thrust_min: float | tuple[float, float] | None = None
    thrust_max: float | tuple[float, float] | None = None
    nlp_solver_type: str = "SQP_RTI"  # one SQP step per update (2.2.5, Appendix A)
    hessian_approx: str = "GAUSS_NEWTON"  # 2.2.5, Appendix A
    qp_solver: str = "FULL_CONDENSING_HPIPM"  # 2.2.5, Appendix A
    nlp_solver_max_iter: int = 1  # Appendix A (only read by "SQP", e.g. the converged reference solve)
    qp_solver_iter_max: int = 50  # acados default; HPIPM IPM iterations per QP
    tol: float = 1e-4  # stopping tolerance of a full "SQP" solve (not used by RTI); cost scale is Q ~ 1e4
    sqp_max_iter: int = 30  # iteration cap of the converged reference solve (benchmark only)
    qp_solver_cond_ric_alg: int = 1  # HPIPM condensing Riccati: 1 square-root (acados default), 0 classical
    # HPIPM full condensing: 0 "N2-nx3" (acados's fixed choice), 1 "N3-nx2" (cheaper for nx >> nu N);
    # None: per (nx, H) by the measured rule of control/condensing.py (N3-nx2 at the thesis's horizons)
    hpipm_cond_alg: int | None = None
    hpipm_mode: str = "BALANCE"  # acados default; HPIPM IPM tuning (SPEED_ABS, SPEED, BALANCE, ROBUST)
    ext_fun_compile_flags: str = "-O2"  # C flags of the generated model/cost code (acados default)
    # compile that code for this machine's CPU (-march=native added; the same numbers, control/cpu_target.py);
    # False: the compiler's portable default, code any CPU of the architecture runs
    native_cpu: bool = True
    use_cython: bool = True  # Cython wrapper: ~1 us per set/get instead of ~9 us (ctypes)
    # recursive OCPs: x0, references and warm start in one C call per update (codegen/stage_io.py)
    # instead of ~4H + 5 wrapper calls (~0.1 ms at H = 20); False keeps the Python set/get path
    c_stage_io: bool = True
    # recursive OCPs with the stage I/O: acados's SQP_RTI step without the temporary QP it re-creates
    # (and zeroes) twice per call (codegen/rti_step.py; same calls, same numbers); False: acados's own
    c_rti_step: bool = True
    # recursive OCPs with a linear output cost and our RTI step: condense on the cost outputs in that
    # step, the QP in the inputs by HPIPM's dense IPM (codegen/output_condensing.py; the same QP, to
    # rounding and the QP tolerance); False: HPIPM's full condensing (hpipm_cond_alg)
    output_condensing: bool = True

    # fields that do not change the compiled code (the wrapper; the stage I/O is in the codegen key)
    RUN_TIME: ClassVar[tuple[str, ...]] = ("use_cython", "c_stage_io")

    def __post_init__(self):
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer number of steps, got {self.horizon!r}")
        self.horizon = int(self.horizon)
        if self.hpipm_cond_alg not in (None, 0, 1):
            raise ValueError(f"hpipm_cond_alg must be 0 (N2-nx3), 1 (N3-nx2) or None (by horizon and state size), "
                             f"got {self.hpipm_cond_alg!r}")
        if self.hpipm_mode not in ("SPEED_ABS", "SPEED", "BALANCE", "ROBUST"):
            raise ValueError(f"hpipm_mode must be SPEED_ABS, SPEED, BALANCE or ROBUST, got {self.hpipm_mode!r}")
        for name in ("thrust_min", "thrust_max"):
            v = getattr(self, name)
            if isinstance(v, (list, tuple, np.ndarray)):
                if len(v) != 2:
                    raise ValueError(f"{name} must be one value or a (F_left, F_right) pair, got {v!r}")
                setattr(self, name, (float(v[0]), float(v[1])))
        if self.thrust_min is not None and self.thrust_max is not None and not np.all(
                np.asarray(self.thrust_min) < np.asarray(self.thrust_max)):
            raise ValueError(f"thrust bounds must satisfy min < max, got [{self.thrust_min}, {self.thrust_max}] N")

    def bounded_for(self, model) -> "AcadosOptions":
        """These options with unset thrust bounds taken from the model's boat (the Heron's without a record)."""
        from ..models.boat import thrust_bounds

        if self.thrust_min is not None and self.thrust_max is not None:
            return self
        lo, hi = thrust_bounds(model) if model is not None else (THRUST_MIN, THRUST_MAX)
        return replace(self, thrust_min=lo if self.thrust_min is None else self.thrust_min,
                       thrust_max=hi if self.thrust_max is None else self.thrust_max)

    def thrust_box(self, steps: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(lbu, ubu) of `steps` stacked (F_left, F_right) inputs, from thrust_min / thrust_max (set them first)."""
        if self.thrust_min is None or self.thrust_max is None:
            raise ValueError("thrust bounds are unset: call bounded_for(model) first")
        lo = np.broadcast_to(np.asarray(self.thrust_min, float), (2,))
        hi = np.broadcast_to(np.asarray(self.thrust_max, float), (2,))
        return np.tile(lo, steps), np.tile(hi, steps)

    @property
    def gauss_newton(self) -> bool:
        return self.hessian_approx == "GAUSS_NEWTON"

    def compile_flags(self) -> str:
        """The C flags acados's Makefile compiles the solver's generated code with."""
        if self.native_cpu and cpu_target.native_target() is not None:
            return f"{self.ext_fun_compile_flags} {cpu_target.NATIVE_FLAG}"
        return self.ext_fun_compile_flags

    def solver_key(self) -> dict:
        """The options that change the compiled solver (a native build: with the CPU target it is for)."""
        d = asdict(self)
        for k in self.RUN_TIME:
            d.pop(k)
        d["native_cpu"] = cpu_target.native_target() if self.native_cpu else None
        return d


def _check_cost(opts, n_q: int) -> None:
    for name, n in (("Q", n_q), ("R", 2), ("Qf", n_q)):
        if getattr(opts, name) is not None:
            setattr(opts, name, check_weights(getattr(opts, name), n, name))
    if not opts.stage_cost_scale > 0:
        raise ValueError(f"stage_cost_scale must be > 0, got {opts.stage_cost_scale!r}")


@dataclass
class VelocityOcpOptions(AcadosOptions):
    """Settings of the velocity NMPC; defaults are the thesis's. The weights are compiled in.

    Q and R left unset are the thesis's relative to the Heron's ranges: `bounded_for(model)` carries
    them into the units of the model's boat (control/weights.py; on the Heron exactly 1e4 and 0.5).
    Given ones are SI and used as they are.
    """

    horizon: int = 20  # H: 5, 12, 20 in Table 4.6; 20 for the noisy runs (4.5.3)
    Q: Sequence[float] | None = None  # (u, v, r) tracking weights; None: Section 4.5's 1e4 (Heron units)
    R: Sequence[float] | None = None  # (F_left, F_right) effort weights; None: Section 4.5's 0.5 (Heron units)
    Qf: Sequence[float] | None = None  # terminal weight; None -> Q (eq. 3.5 leaves it to tuning)
    # Stage costs weigh Ts against the terminal cost, as acados does with the usual tf = H Ts (its
    # Lagrange term is integrated over each time step); 1.0 gives eq. (3.5) literally. The thesis ran
    # acados, so this is what its numbers came from; the position NMPC does the same.
    stage_cost_scale: float = TS
    # Filled in here, read by bounded_for: which of Q, R are the thesis's (in Heron units), and the
    # factors they were carried into the boat's units with (None: not yet carried).
    thesis_weights: tuple[str, ...] = ()
    weight_units: dict | None = None

    RUN_TIME: ClassVar[tuple[str, ...]] = AcadosOptions.RUN_TIME + ("thesis_weights", "weight_units")

    def __post_init__(self):
        super().__post_init__()
        given = tuple(self.thesis_weights)
        if self.Q is None:
            self.Q, given = THESIS_VELOCITY_Q, given + ("Q",)
        if self.R is None:
            self.R, given = THESIS_VELOCITY_R, given + ("R",)
        self.thesis_weights = tuple(dict.fromkeys(given))
        _check_cost(self, 3)

    def bounded_for(self, model) -> "VelocityOcpOptions":
        """Thrust bounds as AcadosOptions.bounded_for; the thesis's weights in the units of the model's boat."""
        from ..models.boat import model_boat

        out = super().bounded_for(model)
        if out.weight_units is not None:
            return out  # carried already
        units = BoatUnits.of(model_boat(model)) if model is not None else BoatUnits()
        Q, R, _ = units.velocity_weights(out.Q, out.R)
        return replace(out, Q=Q if "Q" in out.thesis_weights else out.Q, R=R if "R" in out.thesis_weights else out.R,
                       weight_units=units.to_dict())

    @property
    def terminal_weight(self) -> tuple[float, ...]:
        return tuple(self.Q if self.Qf is None else self.Qf)

    def weights_record(self) -> dict:
        """The weights this NMPC runs with, and where they came from (metrics.json "weights")."""
        from .weights import weights_record

        thesis = [n for n in ("Q", "R") if n in self.thesis_weights]
        given = [n for n in ("Q", "R") if n not in self.thesis_weights] + (["Qf"] if self.Qf is not None else [])
        parts = []
        if thesis:
            parts.append(f"{', '.join(thesis)}: Section 4.5 relative to the Heron's ranges, in the boat's units")
        if given:
            parts.append(f"{', '.join(given)}: given (SI)")
        out = weights_record(self.Q, self.R, self.terminal_weight, "; ".join(parts))
        if self.weight_units is not None:
            out["factors"] = dict(self.weight_units)
        return out

    def solver_key(self) -> dict:
        d = super().solver_key()
        d["Qf"] = self.terminal_weight
        return d


@dataclass
class PositionOcpOptions(AcadosOptions):
    """Settings of the position NMPC; defaults are the thesis's. The weights are not compiled in:
    a mission brings its own (`PositionController.set_weights`); Q / R here only set the solver's
    initial ones and default to None (then unit weights until a mission sets them)."""

    horizon: int = 20  # H: 20 in every position experiment (4.6)
    tol: float = 1e-6  # only read by a full "SQP" solve
    ts: float = TS  # 0.1 s, Delta t of the pose update (3.23-3.24)
    Q: Sequence[float] | None = None  # (x, y, cos psi, sin psi, u, v, r) stage weights (4.6: per map)
    R: Sequence[float] | None = None  # (F1, F2) effort weights (4.6: per map)
    Qf: Sequence[float] | None = None  # terminal weight on h_x (3.25); None -> Q (4.6 leaves it to tuning)
    # acados multiplies each stage cost by its time step and the terminal cost by 1; with the
    # horizon's real duration (tf = H Ts, acados's usual set-up) the stages weigh Ts = 0.1 against
    # the terminal's 1. Eq. (3.25) is written without it; we keep that scaling explicitly (the solver
    # itself runs with unit steps), since without it the terminal pull is 10x weaker and the S-map
    # tracking much worse (mean distance 0.86 m vs 0.34 m, Fossen). 1.0 gives eq. (3.25) literally.
    stage_cost_scale: float = TS

    RUN_TIME: ClassVar[tuple[str, ...]] = AcadosOptions.RUN_TIME + ("Q", "R", "Qf", "stage_cost_scale")

    def __post_init__(self):
        super().__post_init__()
        if not self.ts > 0:
            raise ValueError(f"ts must be a positive sample time in s, got {self.ts!r}")
        _check_cost(self, NY_X)

    @property
    def terminal_weight(self) -> tuple[float, ...] | None:
        return None if self.Q is None and self.Qf is None else tuple(self.Q if self.Qf is None else self.Qf)

"""Constants of the Heron and of the thesis set-up, each traced to its source.

Module-level values are the facts everything else shares; the typed configuration of
each stage lives beside the stage as a dataclass whose defaults point back here.
"""
from __future__ import annotations

import numpy as np

TS = 0.1  # control / identification sample time [s] (thesis 4.2, 3.3.1)

# Table 4.1: normalized /cmd_drive command -> thrust [N] (heron.md, "Thrusters").
CMD_TABLE = np.array([-1.0, -0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
THRUST_TABLE = np.array(
    [-19.88, -16.52, -12.60, -5.60, -1.40, 0.00, 2.24, 9.52, 21.28, 28.00, 33.60]
)
THRUST_MIN = float(THRUST_TABLE[0])  # -19.88 N, Table 4.1 at command -1
THRUST_MAX = float(THRUST_TABLE[-1])  # 33.6 N, Table 4.1 at command +1

# Table 4.4: physical limits used for min-max normalization to [-1, 1].
NU_MIN = np.array([-1.781828, -1.484772, -1.503650])  # u [m/s], v [m/s], r [rad/s]
NU_MAX = np.array([2.679578, 1.492883, 1.504609])
TAU_MIN = np.array([THRUST_MIN, THRUST_MIN])  # F_left, F_right [N]
TAU_MAX = np.array([THRUST_MAX, THRUST_MAX])
# heron.md "Thrusters": full ahead on both (33.6 N) settles at about 2.74 m/s; the S map's 2.5 m/s is 91 % of it.
HERON_TOP_SPEED = 2.74

# Names in the field's words, in the order used by every array in the package.
NU_NAMES = ("u", "v", "r")  # surge, sway, yaw rate (body frame FLU, heron.md)
ETA_NAMES = ("x", "y", "psi")  # world ENU position and yaw
TAU_NAMES = ("F_left", "F_right")  # thruster 1 = left, 2 = right (heron.md)
DATASET_COLUMNS = ("t",) + TAU_NAMES + NU_NAMES + ETA_NAMES

# Section 4.4.2: history lengths used by both networks.
H_VEL = 5
H_THRUST = 5
HORIZONS = (5, 12, 20)  # Table 4.5 / 4.6 horizons

# Thesis 4.5.3 (and 4.6): sigma of the zero-mean Gaussian noise on the measured velocities (u, v, r)
# in the noisy velocity tasks, the position missions, and the noise-trained networks' data.
NOISE_STD = 0.1

# Table 4.2: the thesis's identified discrete Fossen parameters (for side-by-side reports).
THESIS_FOSSEN_PARAMS = {
    "alpha1": 0.947464, "alpha2": -0.0103382, "alpha3": 0.0928303, "alpha4": 0.0000317,
    "alpha5": 0.00324865, "beta1": 0.943917, "beta2": -0.0182524, "beta3": -0.103244,
    "gamma1": 0.947303, "gamma2": -0.0441524, "gamma3": 0.000520024, "gamma4": -0.00250532,
    "gamma5": -0.00339975,
}
# Table 4.3: training fit [%] and joint MSE of the thesis's Fossen model.
THESIS_FOSSEN_FIT = {"u": 92.67, "v": 85.67, "r": 94.09}
THESIS_FOSSEN_MSE = 0.007278
# Table 4.5: validation MSE(H) [physical units].
THESIS_ID_MSE = {
    "5": {"seq2seq": 0.000123, "msmlp": 0.000165, "fossen": 0.001331},
    "12": {"seq2seq": 0.000377, "msmlp": 0.000487, "fossen": 0.003084},
    "20": {"seq2seq": 0.000829, "msmlp": 0.001973, "fossen": 0.004467},
}
# Table 4.6: NMPC time per update [ms], noiseless yaw-rate tracking.
THESIS_VEL_TIMING_MS = {
    "5": {"fossen": (1.029, 2.528), "msmlp": (1.191, 2.613), "seq2seq": (2.571, 4.145)},
    "12": {"fossen": (1.825, 3.554), "msmlp": (1.702, 2.758), "seq2seq": (5.110, 7.631)},
    "20": {"fossen": (2.778, 4.552), "msmlp": (2.261, 3.602), "seq2seq": (8.417, 10.402)},
}
# Tables 4.7 / 4.8: fit [%] under noisy measurements, H = 20.
THESIS_NOISY_FIT = {
    "surge": {"fossen": 77.32, "msmlp": 83.33, "seq2seq": 90.56},
    "yaw": {"fossen": 87.88, "msmlp": 87.89, "seq2seq": 90.57},
}
# Tables 4.9 / 4.10: star map completion time [s] and timing (mean, max) [ms].
THESIS_STAR_COMPLETION_S = {"fossen": 58.4, "msmlp": 63.5, "seq2seq": 57.2}
THESIS_STAR_TIMING_MS = {"fossen": (3.638, 5.665), "msmlp": (2.274, 5.285), "seq2seq": (8.512, 14.423)}
# Table 4.11: S map mean / max distance [m] and fit [%].
THESIS_S_MAP = {
    "fossen": {"mean_dist": 0.2157, "max_dist": 0.5786, "fit": 96.4832},
    "seq2seq": {"mean_dist": 0.1607, "max_dist": 0.3772, "fit": 97.4438},
    "msmlp": {"mean_dist": 0.4129, "max_dist": 1.1519, "fit": 93.2210},
}

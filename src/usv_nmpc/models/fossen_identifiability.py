"""Identifiability of the Fossen model: can a record determine the 13 parameters at all?"""
from __future__ import annotations

import math

import numpy as np

from ..data.dataset import ExcitationError, excitation_report, records_label
from .fossen_dynamics import N_PARAMS, PARAM_NAMES, SURGE, SWAY, YAW, regressors


# Regressor diagnostics of Belsley, Kuh & Welsch (Regression Diagnostics, 1980, ch. 3): each
# equation's regressors scaled to unit length, not centred (eq. 3.1 has no intercept); condition
# index eta_k = s_max / s_k of that matrix; a parameter takes part in near-dependency k when more
# than half of its estimate's variance comes from it. BKW read eta > 30 as a moderate-to-strong
# dependency and eta ~ 1000 as one that leaves the parameters involved with no reliable digit.
# The thesis excitation (`collect`, seeds 0-11, noise 0 and 0.1) gives eta 5-20 on 120-764 s records,
# up to 27 on 40-60 s ones.
COND_WARN = 30.0  # above: the parameters involved are poorly excited (a warning naming them)
COND_ERROR = 1e3  # above: they are unidentifiable (an error)
ZERO_REGRESSOR_RMS = 1e-9  # a regressor whose RMS is below this is zero in every row
REGRESSORS = ("u", "|u|u", "v r", "r^2", "F_left + F_right", "v", "|v|v", "u r",
              "r", "|r|r", "u v", "u r", "F_left - F_right")  # of each parameter, in PARAM_NAMES order
EQUATIONS = (("surge", SURGE), ("sway", SWAY), ("yaw", YAW))
# The parameters whose regressor holds a signal that the dataset's excitation check looks at.
_SIGNAL_PARAMS = {
    "F_left": ("alpha5", "gamma5"), "F_right": ("alpha5", "gamma5"),
    "F_left + F_right": ("alpha5",), "F_left - F_right": ("gamma5",),
    "u": ("alpha1", "alpha2", "beta3", "gamma3", "gamma4"), "v": ("alpha3", "beta1", "beta2", "gamma3"),
    "r": ("alpha3", "alpha4", "beta3", "gamma1", "gamma2", "gamma4"),
}


def _names(idx) -> str:
    return ", ".join(PARAM_NAMES[i] for i in idx)


def _ordered(params) -> list[str]:
    return [n for n in PARAM_NAMES if n in set(params)]


def regressor_diagnostics(nu: np.ndarray, tau: np.ndarray) -> dict:
    """Per equation: zero regressors, condition number and the near-dependencies (BKW, above).

    {"surge": {"condition": float, "zero": [param], "dependencies": [{"condition_index", "params"}]}, ...}
    """
    phis = regressors(nu[:-1], tau[:-1])
    out = {}
    for (eq, cols), phi in zip(EQUATIONS, phis):
        idx = np.arange(N_PARAMS)[cols]
        rms = np.sqrt(np.mean(phi ** 2, axis=0))
        live = rms >= ZERO_REGRESSOR_RMS
        entry = {"zero": [PARAM_NAMES[i] for i in idx[~live]], "condition": math.inf if not live.any() else 1.0,
                 "dependencies": []}
        if live.sum() >= 2:
            X = phi[:, live] / np.linalg.norm(phi[:, live], axis=0)
            _, sv, vt = np.linalg.svd(X, full_matrices=False)
            with np.errstate(divide="ignore"):
                cond_idx = sv[0] / sv
                share = vt.T ** 2 / sv ** 2  # (param, k): variance of parameter j from component k
            share = np.nan_to_num(share, nan=0.0, posinf=1e300)
            share /= share.sum(axis=1, keepdims=True)
            entry["condition"] = float(cond_idx[-1])
            for k in range(1, len(sv)):
                if cond_idx[k] > COND_WARN:
                    involved = np.flatnonzero(share[:, k] > 0.5)
                    if len(involved) < 2:  # the dependency's variance is split: name its two largest shares
                        involved = np.sort(np.argsort(share[:, k])[-2:])
                    entry["dependencies"].append({"condition_index": float(cond_idx[k]),
                                                  "params": [PARAM_NAMES[i] for i in idx[live][involved]]})
        out[eq] = entry
    return out


def identifiability(ds, what: str = "training") -> dict:
    """Check that a record can identify the 13 parameters; ExcitationError if it cannot.

    Returns {"excitation": dataset report, "regressors": diagnostics, "warnings": [str]}; a warning
    names the poorly excited parameters.
    """
    nu, tau = np.asarray(ds.nu, float), np.asarray(ds.tau, float)
    rep = excitation_report(ds)
    diag = regressor_diagnostics(nu, tau)
    errors, warnings, lost = [], [], set()
    for sig in rep.still:
        lost.update(_SIGNAL_PARAMS.get(sig, ()))
    errors += rep.errors
    for eq, d in diag.items():  # what the regressors add to the signals the excitation report names
        zero = [n for n in d["zero"] if n not in lost]
        if zero:
            regs = ", ".join(REGRESSORS[PARAM_NAMES.index(n)] for n in zero)
            errors.append(f"{eq} regressor{'s' if len(zero) > 1 else ''} {regs} "
                          f"{'are' if len(zero) > 1 else 'is'} zero in every row")
            lost.update(zero)
        bad = [dep for dep in d["dependencies"] if dep["condition_index"] > COND_ERROR]
        collinear = _ordered({n for dep in bad for n in dep["params"]})
        if any(n not in lost for n in collinear):
            regs = ", ".join(REGRESSORS[PARAM_NAMES.index(n)] for n in collinear)
            errors.append(f"{eq} regressors {regs} are (nearly) collinear (condition number "
                          f"{d['condition']:.3g} > {COND_ERROR:g})")
        lost.update(collinear)
        for dep in d["dependencies"]:
            if dep["condition_index"] <= COND_ERROR:
                i = [PARAM_NAMES.index(n) for n in dep["params"]]
                warnings.append(f"{eq} parameters {_names(i)} are poorly excited: regressors "
                                f"{', '.join(REGRESSORS[j] for j in i)} nearly collinear "
                                f"(condition index {dep['condition_index']:.3g} > {COND_WARN:g})")
    if errors:
        tail = f"; unidentifiable: {', '.join(_ordered(lost))}" if lost else ""
        raise ExcitationError(f"{records_label(ds, what + ' dataset')}: cannot identify the Fossen model: "
                              + "; ".join(errors) + tail)
    data_warnings = []
    for w, sig in zip(rep.warnings, _weak_signals(rep)):
        hit = _ordered(_SIGNAL_PARAMS.get(sig, ()))
        data_warnings.append(w + (f": {', '.join(hit)} poorly excited" if hit else ""))
    warnings = data_warnings + warnings
    return {"excitation": rep.to_json(), "regressors": diag, "warnings": warnings}


def _weak_signals(rep) -> list:
    """The signal each of the report's warnings is about (None for duration / moving fraction)."""
    out = []
    for w in rep.warnings:
        out.append(next((s for s in rep.weak if w.startswith(s + " ")), None))
    return out

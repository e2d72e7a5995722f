"""MS-MLP: a multi-step MLP that predicts the whole velocity horizon in one pass (thesis 3.2.2, Fig. 3.1).

Input (eq. 3.2), normalized with Table 4.4 and flattened time-major:
    [nu_{k-Hv+1} (u, v, r), ..., nu_k,  tau_{k-Hu} (F_left, F_right), ..., tau_{k-1},  tau_k, ..., tau_{k+H-1}]
Network (eq. 2.6): L tanh hidden layers of n neurons, a linear output in R^{3H} (time-major too).
Residual (eq. 3.3) in normalized units: nu~_{k+j} = nu~_k + f(x)_j, nu_hat = denorm(nu~); so f is a
normalized velocity change and the loss (eq. 3.4) is taken on normalized targets.

CasADi export (eq. 3.14, 3.19): f_mlp_vel(nu_hist_flat, tau_hist_flat, tau_future_flat) -> nu_hat flat
(3H), physical in and out, built from MX with DM weight matrices; transition() gives the condensed
OCP form (3.20) with x = [nu_hist_flat; tau_hist_flat] and u = tau_future_flat.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import H_THRUST, H_VEL
from .registry import ModelInfo
from .base import CodegenHooks, Transition, register
from .layers import Affine, Dense, MultiStepNet
from .casadi_ops import dm
from .neural import NeuralPredictor, check_training_fields


@dataclass
class MSMLPConfig:
    horizon: int = 20  # H, steps of Ts predicted in one pass (Table 4.5; 20 = 2 s used for control)
    layers: int = 2  # L hidden layers (selected architecture, 4.4.3)
    width: int = 64  # n neurons per hidden layer (selected architecture, 4.4.3)
    vel_history: int = H_VEL  # H_v = 5 velocity samples ending at nu_k (4.4.2)
    thrust_history: int = H_THRUST - 1  # tau_{k-Hu+1}..tau_{k-1} with H_u = 5 (eq. 3.2b): 4 thrusts
    epochs: int = 1000  # 4.4.2
    batch_size: int = 1024  # 4.4.2 (3.2.3 says 512; the training-setup section is the later word)
    lr: float = 1e-2  # initial Adam step (3.2.3, 4.4.2)
    lr_step_epochs: int = 100  # halve every 100 epochs (3.2.3)
    lr_gamma: float = 0.5  # (3.2.3)
    grad_clip: float | None = None  # not used in the thesis; the MLP trains stably at 1e-2
    seed: int = 0  # weights init, shuffling and training noise
    noise_std: float = 0.0  # train-time velocity noise std [physical units]; 0.1 for 4.5.3
    noise_on_targets: bool = False  # False: augment the velocity inputs only (4.5.3); True: as if measured
    torch_threads: int | None = None  # None -> 1 (small nets; see training.resolve_threads)

    def __post_init__(self):
        check_training_fields(self)
        if self.vel_history < 1 or self.thrust_history < 0:
            raise ValueError(f"MSMLPConfig needs vel_history >= 1 and thrust_history >= 0, got "
                             f"{self.vel_history}, {self.thrust_history}")


def _net_class():
    import torch
    from torch import nn

    class MSMLPNet(nn.Module):
        """Normalized (B,Hv,3), (B,Hu,2), (B,H,2) -> normalized nu_hat (B,H,3), residual on nu~_k."""

        def __init__(self, vel_history: int, thrust_history: int, horizon: int, layers: int, width: int):
            super().__init__()
            self.horizon = horizon
            n_in = 3 * vel_history + 2 * thrust_history + 2 * horizon
            dims = [n_in] + [width] * layers
            self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
            self.out = nn.Linear(dims[-1], 3 * horizon)

        def forward(self, nu_hist, tau_hist, tau_future):
            b = nu_hist.shape[0]
            x = torch.cat([nu_hist.reshape(b, -1), tau_hist.reshape(b, -1), tau_future.reshape(b, -1)], dim=1)
            for layer in self.hidden:
                x = torch.tanh(layer(x))
            return nu_hist[:, -1:, :] + self.out(x).reshape(b, self.horizon, 3)  # eq. (3.3)

    return MSMLPNet


@register
class MSMLP(NeuralPredictor):
    """Multi-step MLP predictor; `MSMLP(config=None, **overrides)`, e.g. `MSMLP(horizon=12, width=32)`."""

    name = "msmlp"
    config_cls = MSMLPConfig
    # Thesis 4.4.3: 2 hidden layers of 64 selected; 4.4.2: 1000 epochs.
    info = ModelInfo(label="MS-MLP", color="tab:blue", is_network=True, default_epochs=MSMLPConfig.epochs,
                     thesis_epochs=1000, architecture={"layers": 2, "width": 64}, order=20)

    @classmethod
    def estimate_train_seconds(cls, horizon: int, layers: int, width: int, epochs: int) -> float:
        # measured on thesis-size data (7641 rows): 2x64 ~0.04 s/epoch at any H
        return 0.04 * (0.6 + 0.4 * layers * width / 128) * (1 + horizon / 100) * epochs

    def __init__(self, config: MSMLPConfig | None = None, *, normalization=None, **overrides):
        super().__init__(config, normalization=normalization, **overrides)
        self._casadi = None

    @property
    def vel_history(self) -> int:
        return int(self.config.vel_history)

    @property
    def thrust_history(self) -> int:
        return int(self.config.thrust_history)

    @property
    def trained_horizon(self) -> int:
        return int(self.config.horizon)

    def architecture(self) -> dict:
        c = self.config
        return {"type": "msmlp", "vel_history": c.vel_history, "thrust_history": c.thrust_history,
                "horizon": c.horizon, "layers": c.layers, "width": c.width, "activation": "tanh",
                "residual": "normalized", "input_dim": 3 * c.vel_history + 2 * c.thrust_history + 2 * c.horizon}

    @staticmethod
    def build_net(architecture: dict):
        a = architecture
        return _net_class()(a["vel_history"], a["thrust_history"], a["horizon"], a["layers"], a["width"])

    def _on_new_weights(self) -> None:
        self._casadi = None

    # --- CasADi
    def casadi_function(self):
        """f_mlp_vel(nu_hist_flat (3Hv), tau_hist_flat (2Hu), tau_future_flat (2H)) -> nu_hat (3H), physical.

        All vectors are time-major: nu_hist_flat = [u, v, r at k-Hv+1, ..., u, v, r at k], and the
        output is [u, v, r at k+1, ..., at k+H]. Normalization (3.9) and denormalization (3.10)
        are inside, so this is eq. (3.14) with the residual of eq. (3.3).
        """
        if self._casadi is not None:
            return self._casadi
        import casadi as ca

        w = self.numpy_weights()
        hv, hu, h = self.vel_history, self.thrust_history, self.horizon
        nm = self.normalization
        nu_h = ca.MX.sym("nu_hist", 3 * hv)
        tau_h = ca.MX.sym("tau_hist", 2 * hu)
        tau_f = ca.MX.sym("tau_future", 2 * h)
        mu_nu, sg_nu = np.asarray(nm.nu.mu, float), np.asarray(nm.nu.sigma, float)
        mu_tau, sg_tau = np.asarray(nm.tau.mu, float), np.asarray(nm.tau.sigma, float)
        nu_n = (nu_h - dm(np.tile(mu_nu, hv))) / dm(np.tile(sg_nu, hv))
        parts = [nu_n]
        if hu:
            parts.append((tau_h - dm(np.tile(mu_tau, hu))) / dm(np.tile(sg_tau, hu)))
        parts.append((tau_f - dm(np.tile(mu_tau, h))) / dm(np.tile(sg_tau, h)))
        z = ca.vertcat(*parts)
        for i in range(self.config.layers):
            z = ca.tanh(ca.mtimes(dm(w[f"hidden.{i}.weight"]), z) + dm(w[f"hidden.{i}.bias"]))
        f = ca.mtimes(dm(w["out.weight"]), z) + dm(w["out.bias"])
        nu_k_n = nu_n[3 * (hv - 1):3 * hv]
        nu_hat = (ca.repmat(nu_k_n, h, 1) + f) * dm(np.tile(sg_nu, h)) + dm(np.tile(mu_nu, h))
        self._casadi = ca.Function("f_mlp_vel", [nu_h, tau_h, tau_f], [nu_hat],
                                   ["nu_hist", "tau_hist", "tau_future"], ["nu_hat"])
        return self._casadi

    def initial_state(self, nu_hist, tau_hist) -> np.ndarray:
        """x0 = [nu_hist_flat; tau_hist_flat] from (>= Hv, 3) and (>= Hu, 2) histories (latest rows used)."""
        nu_hist = np.asarray(nu_hist, float)
        tau_hist = np.asarray(tau_hist, float).reshape(-1, 2)
        hv, hu = self.vel_history, self.thrust_history
        if nu_hist.ndim != 2 or nu_hist.shape[1] != 3 or len(nu_hist) < hv or len(tau_hist) < hu:
            raise ValueError(f"msmlp initial_state needs nu_hist ({hv}, 3) and tau_hist ({hu}, 2), got "
                             f"{nu_hist.shape} and {tau_hist.shape}")
        return np.concatenate([nu_hist[len(nu_hist) - hv:].ravel(), tau_hist[len(tau_hist) - hu:].ravel()])

    def transition(self, horizon: int) -> Transition:
        """Condensed form (3.19-3.20): one stage, u = the 2H thrust plan, x = histories (constant)."""
        import casadi as ca

        self.check_horizon(horizon)
        f = self.casadi_function()
        hv, hu = self.vel_history, self.thrust_history
        x = ca.MX.sym("x", 3 * hv + 2 * hu)
        u = ca.MX.sym("tau_plan", 2 * horizon)
        # inlined, not a call node: smaller generated C for the OCP (gcc -O2 of value + Jacobian 5.4 -> 3.6 s here)
        nu_horizon = f.call([x[:3 * hv], x[3 * hv:], u], True, False)[0]
        return Transition(structure="condensed", x=x, u=u, x_next=x, nu=x[3 * (hv - 1):3 * hv],
                          initial_state=self.initial_state, nu_horizon=nu_horizon, horizon=horizon,
                          name=self.name, hooks=CodegenHooks(multistep=self.multistep_layers()))

    def multistep_layers(self) -> MultiStepNet:
        """The network of eq. (3.19) as standard layers: [x; u] = [nu_hist; tau_hist; plan] normalized,
        the tanh layers, the linear output, and the residual on the normalized nu_k (eq. 3.3)."""
        w, nm = self.numpy_weights(), self.normalization
        hv, hu, h = self.vel_history, self.thrust_history, self.horizon
        mu_nu, sg_nu = np.asarray(nm.nu.mu, float), np.asarray(nm.nu.sigma, float)
        mu_tau, sg_tau = np.asarray(nm.tau.mu, float), np.asarray(nm.tau.sigma, float)
        layers = tuple(Dense(w[f"hidden.{i}.weight"], w[f"hidden.{i}.bias"], "tanh") for i in range(self.config.layers))
        layers += (Dense(w["out.weight"], w["out.bias"]),)
        in_norm = Affine(np.concatenate([np.tile(mu_nu, hv), np.tile(mu_tau, hu), np.tile(mu_tau, h)]),
                         np.concatenate([np.tile(sg_nu, hv), np.tile(sg_tau, hu), np.tile(sg_tau, h)]))
        return MultiStepNet(layers, in_norm, Affine(np.tile(mu_nu, h), np.tile(sg_nu, h)), 3 * hv + 2 * hu,
                            tuple(3 * (hv - 1) + j % 3 for j in range(3 * h)))

"""Seq2Seq LSTM: an encoder reads the recent past, a decoder rolls the planned thrusts forward (3.2.4, Fig. 3.2).

Encoder (3.2.4.1, eq. 3.16): an LSTM over the normalized pairs (nu_t, tau_{t-1}) for t = k-Hh+1..k,
i.e. nu_hist (Hh rows ending at nu_k) beside tau_hist = tau_{k-Hh}..tau_{k-1}; its final (h, c)
of every layer start the decoder.
Decoder (3.2.4.2, eq. 3.17): a second LSTM (own weights) fed the normalized tau_k..tau_{k+H-1}.
Head (eq. 3.18): tanh MLP with one hidden layer on the top decoder hidden state -> normalized nu,
*absolute* (not residual), as eq. (3.18) writes nu_hat = f_head,vel(h); denormalized afterwards.
The decoder is recursive, so any horizon can be predicted; `horizon` is the training horizon.

CasADi export (3.11-3.13), MX with DM weights, gates in PyTorch order (i, f, g, o), both PyTorch
biases added (b_ih + b_hh, folded into one constant):
    f_enc_vel(nu_hist_flat (3Hh), tau_hist_flat (2Hh)) -> (h, c)   (outside the OCP; NumPy twin `encode`)
    f_dec(tau (2, physical), h, c) -> (h+, c+)
    f_head_vel(h) -> nu (3, physical)
with h, c stacking the layers bottom to top ([h_layer0; h_layer1; ...]), each of the hidden size.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import H_VEL
from .registry import ModelInfo
from .base import CodegenHooks, LstmEncoder, LstmStep, Transition, register
from .neural import NeuralPredictor, check_training_fields, dm, mx_sigmoid


@dataclass
class Seq2SeqConfig:
    horizon: int = 20  # training horizon H (Table 4.5; 20 = 2 s used for control); prediction allows any H
    layers: int = 1  # LSTM layers in the encoder and in the decoder, each (selected, 4.4.3)
    width: int = 32  # LSTM hidden size (selected, 4.4.3)
    head_hidden: int = 32  # one tanh hidden layer in the output head (3.2.4.2, 4.4.2)
    history: int = H_VEL  # H_hist = 5 (nu_t, tau_{t-1}) pairs, same for velocity and thrust (3.2.4.1, 4.4.2)
    epochs: int = 2000  # 4.4.2
    batch_size: int = 512  # 4.4.2
    lr: float = 5e-2  # initial Adam step (4.4.2)
    lr_step_epochs: int = 200  # "a scheduler reduces the step size" (4.4.2): halve every 200 epochs (choice)
    lr_gamma: float = 0.5  # -> 5e-2 / 2^9 ~ 1e-4 in the last 200 epochs
    grad_clip: float | None = 1.0  # global grad-norm clip: keeps the LSTM stable at lr = 5e-2 (choice)
    seed: int = 0  # weights init, shuffling and training noise
    noise_std: float = 0.0  # train-time velocity noise std [physical units]; 0.1 for 4.5.3
    noise_on_targets: bool = False  # False: augment the velocity inputs only (4.5.3); True: as if measured
    torch_threads: int | None = None  # None -> 1 (small nets; see neural.resolve_threads)

    def __post_init__(self):
        check_training_fields(self)
        for name in ("head_hidden", "history"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"Seq2SeqConfig.{name} must be an integer >= 1, got {v!r}")


def _net_class():
    import torch
    from torch import nn

    class Seq2SeqNet(nn.Module):
        """Normalized (B,Hh,3), (B,Hh,2), (B,H,2) -> normalized absolute nu_hat (B,H,3)."""

        def __init__(self, layers: int, width: int, head_hidden: int):
            super().__init__()
            self.encoder = nn.LSTM(5, width, layers, batch_first=True)
            self.decoder = nn.LSTM(2, width, layers, batch_first=True)
            self.head = nn.Sequential(nn.Linear(width, head_hidden), nn.Tanh(), nn.Linear(head_hidden, 3))

        def encode(self, nu_hist, tau_hist):
            _, (h, c) = self.encoder(torch.cat([nu_hist, tau_hist], dim=-1))
            return h, c  # (layers, B, width) each

        def forward(self, nu_hist, tau_hist, tau_future):
            h, c = self.encode(nu_hist, tau_hist)
            out, _ = self.decoder(tau_future, (h, c))
            return self.head(out)  # eq. (3.18), absolute

    return Seq2SeqNet


class NumpyEncoder:
    """The encoder pass (3.16) in plain NumPy for the preparation step: physical histories -> (h, c).

    Input projections of all steps are one matmul; per step and layer one mat-vec and one tanh over
    the 4n gate pre-activations (sigmoid(z) = (1 + tanh(z/2)) / 2, scaled per gate).
    """

    def __init__(self, weights: dict[str, np.ndarray], layers: int, width: int, history: int, normalization):
        n = width
        self.layers, self.n, self.history = layers, n, history
        self.w_ih = [weights[f"encoder.weight_ih_l{i}"] for i in range(layers)]
        self.w_hh = [weights[f"encoder.weight_hh_l{i}"] for i in range(layers)]
        self.b = [weights[f"encoder.bias_ih_l{i}"] + weights[f"encoder.bias_hh_l{i}"] for i in range(layers)]
        # fold the input normalization into layer 0: W (z - mu)/sigma + b = (W/sigma) z + (b - W mu/sigma)
        mu = np.concatenate([normalization.nu.mu, normalization.tau.mu]).astype(float)
        sg = np.concatenate([normalization.nu.sigma, normalization.tau.sigma]).astype(float)
        # pre-scale the gate rows by 1/2 for i, f, o (sigmoid via tanh) and 1 for g, so one tanh serves all
        scale = np.full(4 * n, 0.5)
        scale[2 * n:3 * n] = 1.0
        self.w0_s = (scale[:, None] * (self.w_ih[0] / sg)).T.copy()  # (5, 4n): rows x matrix
        self.b0_s = scale * (self.b[0] - self.w_ih[0] @ (mu / sg))
        self.w_ih_s = [scale[:, None] * w for w in self.w_ih]
        self.w_hh_s = [scale[:, None] * w for w in self.w_hh]
        self.b_s = [scale * b for b in self.b]

    def __call__(self, nu_hist: np.ndarray, tau_hist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, L = self.n, self.layers
        pre0 = nu_hist @ self.w0_s[:3] + tau_hist @ self.w0_s[3:] + self.b0_s  # (Hh, 4n), scaled
        h: list = [None] * L
        c: list = [None] * L
        for t in range(len(pre0)):
            inp = None
            for l in range(L):
                if l == 0:
                    z = pre0[t] if h[0] is None else pre0[t] + self.w_hh_s[0] @ h[0]
                else:
                    z = self.w_ih_s[l] @ inp + self.b_s[l]
                    if h[l] is not None:
                        z += self.w_hh_s[l] @ h[l]
                a = np.tanh(z)
                s = a * 0.5 + 0.5  # sigmoid of the i, f, o rows; the g rows of `a` are tanh already
                ig = s[:n] * a[2 * n:3 * n]
                c[l] = ig if c[l] is None else s[n:2 * n] * c[l] + ig
                h[l] = s[3 * n:] * np.tanh(c[l])
                inp = h[l]
        if L == 1:
            return h[0], c[0]
        return np.concatenate(h), np.concatenate(c)


def _mx_lstm_cell(x, h, c, w_ih, w_hh, b, n):
    """One PyTorch LSTM cell step in MX: gates (i, f, g, o), b = b_ih + b_hh."""
    import casadi as ca

    z = ca.mtimes(dm(w_ih), x) + ca.mtimes(dm(w_hh), h) + dm(b)
    i, f = mx_sigmoid(z[0:n]), mx_sigmoid(z[n:2 * n])
    g, o = ca.tanh(z[2 * n:3 * n]), mx_sigmoid(z[3 * n:4 * n])
    c_next = f * c + i * g
    return o * ca.tanh(c_next), c_next


@register
class Seq2Seq(NeuralPredictor):
    """Encoder-decoder LSTM predictor; `Seq2Seq(config=None, **overrides)`, e.g. `Seq2Seq(width=16)`."""

    name = "seq2seq"
    config_cls = Seq2SeqConfig
    # Thesis 4.4.3: 1 encoder + 1 decoder LSTM layer of 32 selected; 4.4.2: 2000 epochs.
    info = ModelInfo(label="Seq2Seq LSTM", color="tab:green", is_network=True, default_epochs=Seq2SeqConfig.epochs,
                     thesis_epochs=2000, architecture={"layers": 1, "width": 32}, order=10)

    @classmethod
    def estimate_train_seconds(cls, horizon: int, layers: int, width: int, epochs: int) -> float:
        # measured on thesis-size data (7641 rows): 1x32 ~0.07 + 0.0235 H s/epoch
        return (0.07 + 0.0235 * horizon) * layers ** 0.9 * (0.7 + 0.3 * width / 32) * epochs
    trained_horizon = None  # recursive decoder: any prediction horizon

    def __init__(self, config: Seq2SeqConfig | None = None, *, normalization=None, **overrides):
        super().__init__(config, normalization=normalization, **overrides)
        self._encoder_np = None
        self._casadi = None

    @property
    def vel_history(self) -> int:
        return int(self.config.history)

    @property
    def thrust_history(self) -> int:
        return int(self.config.history)

    @property
    def state_size(self) -> int:
        """Length of h (and of c): layers x hidden size."""
        return int(self.config.layers * self.config.width)

    def architecture(self) -> dict:
        c = self.config
        return {"type": "seq2seq", "history": c.history, "horizon": c.horizon, "layers": c.layers,
                "width": c.width, "head_hidden": c.head_hidden, "encoder_input": ["u", "v", "r", "F_left", "F_right"],
                "decoder_input": ["F_left", "F_right"], "head": "tanh", "output": "absolute"}

    @staticmethod
    def build_net(architecture: dict):
        a = architecture
        return _net_class()(a["layers"], a["width"], a["head_hidden"])

    def _on_new_weights(self) -> None:
        self._encoder_np = None
        self._casadi = None

    # --- encoder outside the OCP
    def encode(self, nu_hist, tau_hist) -> tuple[np.ndarray, np.ndarray]:
        """(h, c), each (layers*width,), from nu_hist (Hh, 3) and tau_hist (Hh, 2) in physical units (NumPy)."""
        if self._encoder_np is None:
            c = self.config
            self._encoder_np = NumpyEncoder(self.numpy_weights(), c.layers, c.width, c.history, self.normalization)
        hh = self.config.history
        nu_hist = np.asarray(nu_hist, float)
        tau_hist = np.asarray(tau_hist, float)
        if nu_hist.shape[0] != hh or tau_hist.shape[0] != hh:  # longer histories: use the latest rows
            if nu_hist.ndim != 2 or tau_hist.ndim != 2 or len(nu_hist) < hh or len(tau_hist) < hh:
                raise ValueError(f"seq2seq encoder needs nu_hist ({hh}, 3) and tau_hist ({hh}, 2), got "
                                 f"{nu_hist.shape} and {tau_hist.shape}")
            nu_hist, tau_hist = nu_hist[len(nu_hist) - hh:], tau_hist[len(tau_hist) - hh:]
        return self._encoder_np(nu_hist, tau_hist)

    def initial_state(self, nu_hist, tau_hist) -> np.ndarray:
        """x0 = [nu_k; h_k; c_k] (eq. 3.16): measured velocity and the encoder state."""
        h, c = self.encode(nu_hist, tau_hist)
        return np.concatenate((nu_hist[-1], h, c))

    # --- CasADi
    def casadi_functions(self) -> dict:
        """{"f_enc_vel", "f_dec", "f_head_vel"} as casadi.Function (MX, physical units at the edges)."""
        if self._casadi is not None:
            return self._casadi
        import casadi as ca

        w = self.numpy_weights()
        cfg, nm = self.config, self.normalization
        L, n, hh = cfg.layers, cfg.width, cfg.history
        mu_nu, sg_nu = np.asarray(nm.nu.mu, float), np.asarray(nm.nu.sigma, float)
        mu_tau, sg_tau = np.asarray(nm.tau.mu, float), np.asarray(nm.tau.sigma, float)

        def lstm(prefix):
            return [(w[f"{prefix}.weight_ih_l{i}"], w[f"{prefix}.weight_hh_l{i}"],
                     w[f"{prefix}.bias_ih_l{i}"] + w[f"{prefix}.bias_hh_l{i}"]) for i in range(L)]

        def step(params, x, h, c):
            hs, cs = [], []
            for i, (w_ih, w_hh, b) in enumerate(params):
                hi, ci = _mx_lstm_cell(x, h[i * n:(i + 1) * n], c[i * n:(i + 1) * n], w_ih, w_hh, b, n)
                hs.append(hi)
                cs.append(ci)
                x = hi
            return ca.vertcat(*hs), ca.vertcat(*cs)

        enc, dec = lstm("encoder"), lstm("decoder")
        # f_enc_vel (3.11): normalization at the input, Hh steps unrolled from zero state
        nu_h = ca.MX.sym("nu_hist", 3 * hh)
        tau_h = ca.MX.sym("tau_hist", 2 * hh)
        h = ca.MX.zeros(L * n)
        c = ca.MX.zeros(L * n)
        for t in range(hh):
            x_t = ca.vertcat((nu_h[3 * t:3 * t + 3] - dm(mu_nu)) / dm(sg_nu),
                             (tau_h[2 * t:2 * t + 2] - dm(mu_tau)) / dm(sg_tau))
            h, c = step(enc, x_t, h, c)
        f_enc = ca.Function("f_enc_vel", [nu_h, tau_h], [h, c], ["nu_hist", "tau_hist"], ["h", "c"])
        # f_dec (3.12, 3.17): physical thrust in (its normalization embedded), latent state out
        tau = ca.MX.sym("tau", 2)
        h0 = ca.MX.sym("h", L * n)
        c0 = ca.MX.sym("c", L * n)
        h1, c1 = step(dec, (tau - dm(mu_tau)) / dm(sg_tau), h0, c0)
        f_dec = ca.Function("f_dec", [tau, h0, c0], [h1, c1], ["tau", "h", "c"], ["h_next", "c_next"])
        # f_head_vel (3.13, 3.18): top-layer hidden state -> physical velocity
        hs = ca.MX.sym("h", L * n)
        top = hs[(L - 1) * n:L * n]
        z = ca.tanh(ca.mtimes(dm(w["head.0.weight"]), top) + dm(w["head.0.bias"]))
        nu = (ca.mtimes(dm(w["head.2.weight"]), z) + dm(w["head.2.bias"])) * dm(sg_nu) + dm(mu_nu)
        f_head = ca.Function("f_head_vel", [hs], [nu], ["h"], ["nu"])
        self._casadi = {"f_enc_vel": f_enc, "f_dec": f_dec, "f_head_vel": f_head}
        return self._casadi

    def transition(self, horizon: int, *, analytic_jacobian: bool = True, c_code: bool = True) -> Transition:
        """Recursive form (3.17-3.18): x = [nu; h; c], u = tau, x+ = [f_head_vel(h+); h+; c+].

        With one LSTM layer and `analytic_jacobian`, hooks.jacobian holds d x+ / d [x; u] in
        closed form (models/lstm_jacobian.py) in these same symbols; the OCP builder compiles it
        instead of CasADi's AD (cheaper per RTI step). Deeper decoders are left to AD.
        With `c_code` too, hooks.lstm_step / lstm_encoder carry the weights from which codegen/
        writes the step + Jacobian (the hot per-stage call) and the encoder pass (x0) as C.
        """
        import casadi as ca

        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        fns = self.casadi_functions()
        m = self.state_size
        x = ca.MX.sym("x", 3 + 2 * m)
        u = ca.MX.sym("tau", 2)
        # inlined (always_inline=True) rather than call nodes: measured on the Jacobian of x_next,
        # the generated C was 25 % smaller, gcc -O2 3x faster and evaluation ~5x faster
        h_next, c_next = fns["f_dec"].call([u, x[3:3 + m], x[3 + m:]], True, False)
        nu_next = fns["f_head_vel"].call([h_next], True, False)[0]
        x_next = ca.vertcat(nu_next, h_next, c_next)
        hooks = CodegenHooks()
        if analytic_jacobian and self.config.layers == 1:
            step = self._lstm_step()
            hooks = CodegenHooks(jacobian=self._analytic_jacobian(step, x, u), lstm_step=step if c_code else None,
                                 lstm_encoder=self._lstm_encoder() if c_code else None)
        return Transition(structure="recursive", x=x, u=u, x_next=x_next, nu=x[:3],
                          initial_state=self.initial_state, name=self.name, hooks=hooks)

    def _lstm_step(self) -> LstmStep:
        """The single-layer decoder step + head with its normalization (for the analytic Jacobian and C)."""
        w, nm = self.numpy_weights(), self.normalization
        return LstmStep(w["decoder.weight_ih_l0"], w["decoder.weight_hh_l0"], w["decoder.bias_ih_l0"],
                        w["decoder.bias_hh_l0"], ((w["head.0.weight"], w["head.0.bias"]), (w["head.2.weight"], w["head.2.bias"])),
                        "tanh", tau_mean=nm.tau.mu, tau_scale=nm.tau.sigma, nu_mean=nm.nu.mu, nu_scale=nm.nu.sigma)

    def _lstm_encoder(self) -> LstmEncoder:
        """The single-layer encoder pass x0 = [nu_k; h; c] (for its C twin in the preparation step)."""
        w, nm = self.numpy_weights(), self.normalization
        mu = np.concatenate([nm.nu.mu, nm.tau.mu]).astype(float)
        sg = np.concatenate([nm.nu.sigma, nm.tau.sigma]).astype(float)
        return LstmEncoder(w["encoder.weight_ih_l0"], w["encoder.weight_hh_l0"], w["encoder.bias_ih_l0"],
                           w["encoder.bias_hh_l0"], mu, sg, int(self.config.history))

    @staticmethod
    def _analytic_jacobian(step: LstmStep, x, u):
        """d x_next / d [x; u] of the single-layer decoder step + head, as an MX expression in x, u."""
        import casadi as ca

        from .lstm_jacobian import decoder_transition

        xs, us, _, _, jac = decoder_transition(step)
        return ca.Function("seq2seq_jacobian", [xs, us], [jac]).call([x, u], True, False)[0]

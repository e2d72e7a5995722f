"""The training pass of the Seq2Seq GRU: its layers' forward and a hand-written backward through time.

torch's nn.LSTM trains on a fused oneDNN kernel on the CPU, nn.GRU does not: its autograd graph
holds a dozen small nodes per step and layer, each with its own strided gate slices. Here one
layer's whole sequence is one autograd node whose backward is written out (the GRU equations of
models/gru.py, gates in PyTorch's r, z, n convention). The function is the same as nn.GRU's; the
numbers agree to float rounding (tests/test_gru.py), not bit for bit.

Layout: feature-major (features, time, batch), so every gate block of a step is one contiguous
(n, B) slab. One matmul per step computes all four pre-activations from [h; x; 1]:
rows (z, r, W_hn h + b_hn, W_in x + b_in), the biases as a column against a row of ones.
The weight gradient is one matmul over all steps after the backward loop. The large per-step
buffers come from a `Workspace` reused from batch to batch: fresh tensors of this size cost page
faults, 14 % of a batch here.

Used only while training (`Seq2SeqNet.forward` in train mode with autograd on); evaluation and
predict() run nn.GRU, so a trained model's predictions do not depend on this module.
"""
from __future__ import annotations

import warnings

import torch


class Workspace:
    """Free buffers of the training pass, by shape; a buffer is handed out again only after the
    backward that reads it has run (a graph dropped without backward just lets its buffers go)."""

    def __init__(self):
        self._free: dict = {}

    def take(self, shape: tuple, like):
        free = self._free.get((shape, like.dtype))
        return free.pop() if free else like.new_empty(shape)

    def give(self, *tensors) -> None:
        for t in tensors:
            self._free.setdefault((tuple(t.shape), t.dtype), []).append(t)

    def clear(self) -> None:
        self._free.clear()

    def __deepcopy__(self, memo):  # a copied network starts with no buffers
        return Workspace()


def _pack(w_ih, w_hh, b_ih, b_hh):
    """torch's (r, z, n) rows -> one (4n, n + m + 1) matrix acting on [h; x; 1], rows (z, r, hn, in)."""
    n, m = w_hh.shape[1], w_ih.shape[1]
    w = w_hh.new_zeros(4 * n, n + m + 1)
    r, z, c = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)
    w[:n, :n], w[:n, n:n + m], w[:n, -1] = w_hh[z], w_ih[z], b_ih[z] + b_hh[z]
    w[n:2 * n, :n], w[n:2 * n, n:n + m], w[n:2 * n, -1] = w_hh[r], w_ih[r], b_ih[r] + b_hh[r]
    w[2 * n:3 * n, :n], w[2 * n:3 * n, -1] = w_hh[c], b_hh[c]
    w[3 * n:, n:n + m], w[3 * n:, -1] = w_ih[c], b_ih[c]
    return w


def _unpack_grad(d, n: int, m: int):
    """The (4n, n + m + 1) gradient of the packed matrix -> grads of w_ih, w_hh, b_ih, b_hh (r, z, n rows)."""
    z, r, hn, xn = d[:n], d[n:2 * n], d[2 * n:3 * n], d[3 * n:]
    h, x = slice(0, n), slice(n, n + m)
    return (torch.cat([r[:, x], z[:, x], xn[:, x]]), torch.cat([r[:, h], z[:, h], hn[:, h]]),
            torch.cat([r[:, -1], z[:, -1], xn[:, -1]]), torch.cat([r[:, -1], z[:, -1], hn[:, -1]]))


def _forward_steps(w: torch.Tensor, xh: torch.Tensor, pre: torch.Tensor, cand: torch.Tensor, n: int) -> None:
    """The recurrence: column t of xh is [h_t; x_t; 1], step t writes h_{t+1} into column t + 1."""
    for t in range(pre.shape[0]):
        p = pre[t]
        torch.mm(w, xh[:, t], out=p)
        zr = p[:2 * n]
        zr.sigmoid_()
        c = cand[t]
        torch.addcmul(p[3 * n:], zr[n:], p[2 * n:3 * n], out=c)  # W_in x + b_in + r (W_hn h + b_hn)
        c.tanh_()
        torch.lerp(c, xh[:n, t], zr[:n], out=xh[:n, t + 1])  # (1 - z) n + z h


def _backward_steps(pre: torch.Tensor, cand: torch.Tensor, xh: torch.Tensor, grad_h: torch.Tensor,
                    w_h: torch.Tensor, dpre: torch.Tensor, sd: torch.Tensor, dn: torch.Tensor,
                    n2: torch.Tensor, n: int) -> torch.Tensor:
    """Back through the steps: dpre[:, t] gets the grads of step t's pre-activations; returns dL/dh_0
    without the part through the step's matmul (the caller adds it)."""
    steps = pre.shape[0]
    dh = grad_h[:, steps - 1]
    for t in range(steps - 1, -1, -1):
        p, c, d = pre[t], cand[t], dpre[:, t]
        zr, z = p[:2 * n], p[:n]
        if t < steps - 1:
            dh = torch.addmm(grad_h[:, t], w_h, dpre[:3 * n, t + 1]).addcmul_(dh, pre[t + 1, :n])
        torch.addcmul(zr, zr, zr, value=-1.0, out=sd)  # sigmoid'(z, r) = s (1 - s)
        torch.addcmul(dh, dh, z, value=-1.0, out=dn)  # dL/dn = dh (1 - z)
        torch.mul(c, c, out=n2)
        d_in = d[3 * n:]
        torch.addcmul(dn, dn, n2, value=-1.0, out=d_in)  # through tanh: (1 - n^2)
        torch.mul(d_in, p[n:2 * n], out=d[2 * n:3 * n])  # times r
        torch.mul(d_in, p[2 * n:3 * n], out=d[n:2 * n])  # dL/dr, times sigmoid' below
        torch.sub(xh[:n, t], c, out=d[:n])
        d[:n].mul_(dh)  # dL/dz = dh (h - n), times sigmoid' below
        d[:2 * n].mul_(sd)
    return dh * pre[0, :n]


def _script(fn):
    """TorchScript runs a loop without the Python interpreter: 25 % less time in these loops here.
    torch 2.x deprecates it, so the plain function is the fallback (the same ops, the same numbers)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return torch.jit.script(fn)
        except Exception:  # a torch without TorchScript
            return fn


_forward_steps_fast, _backward_steps_fast = _script(_forward_steps), _script(_backward_steps)


class _GRULayer(torch.autograd.Function):
    """x (m, T, B), h0 (n, B), torch's GRU parameters -> hidden states h_1..h_T as (n, T, B)."""

    @staticmethod
    def forward(ctx, ws, x, h0, w_ih, w_hh, b_ih, b_hh):
        m, steps, batch = x.shape
        n = w_hh.shape[1]
        w = _pack(w_ih, w_hh, b_ih, b_hh)
        xh = x.new_empty(n + m + 1, steps + 1, batch)  # column t: [h_t; x_t; 1], h_0 = h0
        xh[:n, 0] = h0
        xh[n:n + m, :steps] = x
        xh[n:n + m, steps] = 0.0
        xh[n + m] = 1.0
        pre = ws.take((steps, 4 * n, batch), x)  # z, r (activated in place), W_hn h + b_hn, W_in x + b_in
        cand = ws.take((steps, n, batch), x)  # the candidate state n_t
        _forward_steps_fast(w, xh, pre, cand, n)
        ctx.save_for_backward(xh, w, pre, cand)
        ctx.sizes, ctx.ws = (n, m), ws
        return xh[:n, 1:]

    @staticmethod
    def backward(ctx, grad_h):
        xh, w, pre, cand = ctx.saved_tensors
        n, m = ctx.sizes
        steps, batch = pre.shape[0], pre.shape[2]
        w_h = w[:3 * n, :n].t().contiguous()  # (n, 3n): dL/dh_{t-1} from the z, r, hn pre-activation grads
        dpre = ctx.ws.take((4 * n, steps, batch), xh)  # grads of the pre-activations (z, r, hn, in)
        scratch = [xh.new_empty(k * n, batch) for k in (2, 1, 1)]
        dh0 = _backward_steps_fast(pre, cand, xh, grad_h, w_h, dpre, *scratch, n)
        grads = [None] * 7  # ws, x, h0, w_ih, w_hh, b_ih, b_hh
        flat = dpre.view(4 * n, steps * batch)
        if ctx.needs_input_grad[1]:
            grads[1] = (w[:, n:n + m].t() @ flat).view(m, steps, batch)
        if ctx.needs_input_grad[2]:
            grads[2] = torch.addmm(dh0, w_h, dpre[:3 * n, 0])
        dw = flat @ xh[:, :steps].reshape(n + m + 1, steps * batch).t()
        grads[3:] = _unpack_grad(dw, n, m)
        ctx.ws.give(pre, cand, dpre)
        return tuple(grads)


def gru_layer(x, h0, w_ih, w_hh, b_ih, b_hh, workspace: Workspace | None = None):
    """One GRU layer over a feature-major sequence: x (m, T, B), h0 (n, B) -> h_1..h_T (n, T, B)."""
    return _GRULayer.apply(workspace or Workspace(), x, h0, w_ih, w_hh, b_ih, b_hh)


def _params(rnn, layer: int):
    return tuple(getattr(rnn, f"{k}_l{layer}") for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))


def seq2seq_gru_forward(net, nu_hist, tau_hist, tau_future, workspace: Workspace | None = None):
    """Seq2SeqNet.forward for GRU cells in the layout above: (B,Hh,3), (B,Hh,2), (B,H,2) -> (B,H,3)."""
    enc, dec = net.encoder, net.decoder
    ws = workspace or Workspace()
    layers, n = enc.num_layers, enc.hidden_size
    batch, steps = tau_future.shape[0], tau_future.shape[1]
    x = torch.cat([nu_hist, tau_hist], dim=-1).permute(2, 1, 0)
    h = x.new_zeros(n, batch)
    finals = []
    for layer in range(layers):
        x = gru_layer(x, h, *_params(enc, layer), workspace=ws)
        finals.append(x[:, -1])
    x = tau_future.permute(2, 1, 0)
    for layer in range(layers):
        x = gru_layer(x, finals[layer], *_params(dec, layer), workspace=ws)
    first, act, last = net.head  # Linear, tanh, Linear, on (features, H B)
    hid = act(torch.addmm(first.bias[:, None], first.weight, x.reshape(n, steps * batch)))
    out = torch.addmm(last.bias[:, None], last.weight, hid)
    return out.view(-1, steps, batch).permute(2, 1, 0)  # eq. (3.18), absolute

"""Training time of every registered network on thesis-size data (7641 training / 1800 validation rows),
against the training code as it was before the hand-written GRU pass, in the same run.

Each network of the registry (MS-MLP 2 x 64, Seq2Seq LSTM and GRU 1 x 32: their ModelInfo.architecture)
trains a few epochs at each horizon with one torch thread (the package default) twice:

- "new": the package as it is (model.fit);
- "peer": the same model class and training loop with the network's forward of the previous code
  (`_peer_forward` below, a frozen copy: nn.LSTM / nn.GRU and their autograd in training too).

The two are timed interleaved (--repeat rounds, the order swapped every round, so a load change on a
shared machine hits both alike) and the median round is printed: seconds per epoch (wall clock and
process CPU time, from the second epoch on; validation included), epochs per second and the
ratio new / peer in epochs per second. The machine, torch version and load average are printed
before and after. A last line times the first network with torch's own thread count against one.

With --compare-epochs N (default 20), every network also trains N epochs both ways at the largest
horizon (seed 0, schedule compressed to N), and the new code a second time: the largest differences
of the loss history, of the validation MSE(H) (eq. 4.7, physical units) and of the predictions on
the validation windows are printed, and whether the second run repeats the first exactly.
With --mse-epochs N, every network is trained N epochs and its validation MSE(H) printed.

    .venv/bin/python benchmarks/bench_training.py [--epochs 6] [--horizons 5 12 20] [--repeat 3]
        [--compare-epochs 20] [--mse-epochs 0]
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import types

import numpy as np
import torch

from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.data.windows import make_windows
from usv_nmpc.models import registry
from usv_nmpc.models.seq2seq import EncoderDecoder


def _peer_forward(self, nu_hist, tau_hist, tau_future):
    """Seq2SeqNet.forward of the previous code: the torch recurrent modules in training as in evaluation."""
    out, _ = self.decoder(tau_future, self.encode(nu_hist, tau_hist))
    return self.head(out)


def peer_class(cls):
    """`cls` training with the previous forward; the MS-MLP's training code did not change (peer = itself)."""
    if not issubclass(cls, EncoderDecoder):
        return cls

    class Peer(cls):
        @classmethod
        def build_net(klass, architecture):
            net = cls.build_net(architecture)
            net.forward = types.MethodType(_peer_forward, net)
            return net

    Peer.__name__ = f"Peer{cls.__name__}"
    return Peer


def make_model(name: str, horizon: int, epochs: int, *, peer: bool = False, threads: int | None = 1):
    cls, info = registry.predictor_class(name), registry.model_info(name)
    cls = peer_class(cls) if peer else cls
    return cls(horizon=horizon, seed=0, torch_threads=threads, **dict(info.architecture), **cls.schedule_for(epochs))


def timed_fit(model, train_ds, val_ds) -> tuple[float, float]:
    """(wall, CPU) seconds per epoch of model.fit from the end of epoch 1 to the end of the last epoch."""
    marks = []
    model.fit(train_ds, val_ds, progress=False,
              callback=lambda *_: marks.append((time.perf_counter(), time.process_time())))
    if len(marks) < 2:
        raise SystemExit("--epochs must be >= 2 (the first epoch is not timed)")
    (w0, c0), (w1, c1) = marks[0], marks[-1]
    return (w1 - w0) / (len(marks) - 1), (c1 - c0) / (len(marks) - 1)


def val_mse(model, ds, horizon: int) -> tuple[float, np.ndarray]:
    w = make_windows(ds.nu, ds.tau, model.vel_history, model.thrust_history, horizon)
    pred = model.predict(w.nu_hist, w.tau_hist, w.tau_future)
    return float(((pred - w.target) ** 2).sum(-1).mean()), pred


def machine() -> str:
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
            f"load average {tuple(round(x, 2) for x in os.getloadavg())}")


def compare(name: str, train_ds, val_ds, horizon: int, epochs: int) -> None:
    a = make_model(name, horizon, epochs).fit(train_ds, val_ds, progress=False)
    a2 = make_model(name, horizon, epochs).fit(train_ds, val_ds, progress=False)
    p = make_model(name, horizon, epochs, peer=True).fit(train_ds, val_ds, progress=False)
    ha, hp = np.array(a.history), np.array(p.history)
    mse_a, pred_a = val_mse(a, val_ds, horizon)
    mse_p, pred_p = val_mse(p, val_ds, horizon)
    same = np.array_equal(ha, np.array(a2.history)) and a.artifact_hash() == a2.artifact_hash()
    print(f"{registry.label(name):14} max |d train loss| {np.abs(ha[:, 1] - hp[:, 1]).max():.2e} "
          f"(rel {np.abs(ha[:, 1] / hp[:, 1] - 1).max():.1e}), max |d val loss| {np.abs(ha[:, 2] - hp[:, 2]).max():.2e}, "
          f"best epoch {a.training['best_epoch']} / {p.training['best_epoch']}, "
          f"MSE({horizon}) {mse_a:.6e} / {mse_p:.6e} (d {mse_a - mse_p:+.1e}), "
          f"max |d prediction| {np.abs(pred_a - pred_p).max():.1e}; second run identical: {same}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=6, help="epochs per timed run (the first is not timed)")
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 12, 20])
    ap.add_argument("--repeat", type=int, default=3, help="interleaved timing rounds (median printed)")
    ap.add_argument("--compare-epochs", type=int, default=20, help="0: skip the numbers comparison")
    ap.add_argument("--mse-epochs", type=int, default=0, help="also train this many epochs and print MSE(H)")
    args = ap.parse_args()
    nets = registry.network_models()
    train_ds = collect_dataset(764.1, 0, progress=False)
    val_ds = collect_dataset(180.0, 1, progress=False)
    print(machine())
    print(f"{'model':14} {'H':>3} {'new s/epoch':>16} {'peer s/epoch':>16} {'new ep/s':>9} {'peer ep/s':>9} "
          f"{'ratio':>6} {'CPU ratio':>9} {'full training (new)':>20}")
    for H in args.horizons:
        rounds: dict = {name: {"new": [], "peer": []} for name in nets}
        for r in range(max(1, args.repeat)):
            for name in nets:
                for which in (("new", "peer") if r % 2 == 0 else ("peer", "new")):
                    model = make_model(name, H, args.epochs, peer=which == "peer")
                    rounds[name][which].append(timed_fit(model, train_ds, val_ds))
        for name in nets:
            (nw, nc), (pw, pc) = ((statistics.median(t[0] for t in rounds[name][k]),
                                   statistics.median(t[1] for t in rounds[name][k])) for k in ("new", "peer"))
            info = registry.model_info(name)
            full = info.thesis_epochs or info.default_epochs
            print(f"{registry.label(name):14} {H:>3} {nw:7.3f} ({nc:.3f} CPU) {pw:7.3f} ({pc:.3f} CPU) {1 / nw:9.2f} "
                  f"{1 / pw:9.2f} {pw / nw:6.2f} {pc / nc:9.2f} {nw * full / 60:9.1f} min ({full} ep)")
    print(machine())
    H = max(args.horizons)
    default = torch.get_num_threads()
    one = timed_fit(make_model(nets[0], H, args.epochs), train_ds, val_ds)[0]
    many = timed_fit(make_model(nets[0], H, args.epochs, threads=default), train_ds, val_ds)[0]
    print(f"{registry.label(nets[0])} H={H} (new): 1 thread {one:.3f} s/epoch, {default} threads (torch default) "
          f"{many:.3f} s/epoch, ratio default/ours = {many / one:.2f}")
    if args.compare_epochs:
        print(f"\nnew vs peer after {args.compare_epochs} epochs at H={H} (seed 0, schedule compressed; "
              f"losses normalized, MSE and predictions physical):")
        for name in nets:
            compare(name, train_ds, val_ds, H, args.compare_epochs)
    if args.mse_epochs:
        print(f"\nvalidation MSE({H}) after {args.mse_epochs} epochs (seed 0, schedule compressed):")
        for name in nets:
            model = make_model(name, H, args.mse_epochs).fit(train_ds, val_ds, progress=False)
            print(f"{registry.label(name):14} MSE({H}) = {val_mse(model, val_ds, H)[0]:.3e}   "
                  f"(best epoch {model.training['best_epoch']})")


if __name__ == "__main__":
    main()

"""Training time of every registered network on thesis-size data (7641 training / 1800 validation rows).

Times a few epochs of each network of the registry (MS-MLP 2 x 64, Seq2Seq LSTM and GRU 1 x 32:
their ModelInfo.architecture) at each horizon with one torch thread (the package default),
extrapolates to the thesis's epoch counts (ModelInfo.thesis_epochs, else the default, thesis
4.4.2), and states each as a ratio to the first network in table order timed in the same run.
A second baseline is that network's epoch with torch's own thread count. The models are timed
interleaved (--repeat rounds, each model once per round) and the median round is printed, so a
load change on a shared machine hits every model alike. With --mse-epochs N,
every network is also trained N epochs (schedule compressed to N) at the largest horizon and its
validation MSE(H) (eq. 4.7) printed.

    .venv/bin/python benchmarks/bench_training.py [--epochs 10] [--horizons 5 12 20] [--repeat 3] [--mse-epochs 60]
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics

import torch

from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.data.windows import make_windows
from usv_nmpc.models import registry


def train(name: str, train_ds, val_ds, horizon: int, epochs: int, threads: int | None):
    cls, info = registry.predictor_class(name), registry.model_info(name)
    model = cls(horizon=horizon, seed=0, torch_threads=threads, **dict(info.architecture), **cls.schedule_for(epochs))
    model.fit(train_ds, val_ds, progress=False)
    return model, model.training["train_time_s"] / model.training["epochs_run"]  # the epoch loop only


def val_mse(model, ds, horizon: int) -> float:
    w = make_windows(ds.nu, ds.tau, model.vel_history, model.thrust_history, horizon)
    pred = model.predict(w.nu_hist, w.tau_hist, w.tau_future)
    return float(((pred - w.target) ** 2).sum(-1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 12, 20])
    ap.add_argument("--repeat", type=int, default=3, help="interleaved timing rounds (median printed)")
    ap.add_argument("--mse-epochs", type=int, default=0, help="also train this many epochs and print MSE(H)")
    args = ap.parse_args()
    nets = registry.network_models()
    train_ds = collect_dataset(764.1, 0, progress=False)
    val_ds = collect_dataset(180.0, 1, progress=False)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{tuple(round(x, 2) for x in os.getloadavg())}, torch {torch.__version__}")
    print(f"{'model':14} {'H':>3} {'s/epoch':>8} {'ratio':>6} {'epochs':>7} {'full training':>14}")
    per = {}
    for H in args.horizons:
        rounds = [{name: train(name, train_ds, val_ds, H, args.epochs, threads=1)[1] for name in nets}
                  for _ in range(max(1, args.repeat))]
        for name in nets:
            spe = per[(name, H)] = statistics.median(r[name] for r in rounds)
            info = registry.model_info(name)
            full = info.thesis_epochs or info.default_epochs
            print(f"{registry.label(name):14} {H:>3} {spe:8.3f} {spe / per[(nets[0], H)]:6.2f} {full:>7} "
                  f"{spe * full / 60:11.1f} min")
    H = max(args.horizons)
    _, base = train(nets[0], train_ds, val_ds, H, args.epochs, threads=torch.get_num_threads())
    print(f"\n{registry.label(nets[0])} H={H}: 1 thread {per[(nets[0], H)]:.3f} s/epoch, {torch.get_num_threads()} "
          f"threads (torch default) {base:.3f} s/epoch, ratio default/ours = {base / per[(nets[0], H)]:.2f}")
    if args.mse_epochs:
        print(f"\nvalidation MSE({H}) after {args.mse_epochs} epochs (seed 0, schedule compressed):")
        for name in nets:
            model, spe = train(name, train_ds, val_ds, H, args.mse_epochs, threads=1)
            print(f"{registry.label(name):14} MSE({H}) = {val_mse(model, val_ds, H):.3e}   "
                  f"({spe:.3f} s/epoch, best epoch {model.training['best_epoch']})")


if __name__ == "__main__":
    main()

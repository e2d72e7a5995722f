"""Training time of the selected networks on thesis-size data (7641 training / 1800 validation rows).

Times a few epochs of the MS-MLP (2 x 64) and the Seq2Seq (1 x 32) at each horizon with one torch
thread (the package default) and extrapolates to the thesis's epoch counts (1000 / 2000, thesis
4.4.2). The baseline of the ratio is the same Seq2Seq epoch with torch's own thread count.

    .venv/bin/python benchmarks/bench_training.py [--epochs 10] [--horizons 5 12 20]
"""
from __future__ import annotations

import argparse
import os
import time

import torch

from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.models.msmlp import MSMLP
from usv_nmpc.models.seq2seq import Seq2Seq

THESIS_EPOCHS = {"msmlp": 1000, "seq2seq": 2000}  # thesis 4.4.2


def seconds_per_epoch(cls, train, val, horizon: int, epochs: int, threads: int | None) -> float:
    model = cls(horizon=horizon, epochs=epochs, seed=0, torch_threads=threads)
    t0 = time.perf_counter()
    model.fit(train, val, progress=False)
    return (time.perf_counter() - t0) / epochs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 12, 20])
    args = ap.parse_args()
    train = collect_dataset(764.1, 0, progress=False)
    val = collect_dataset(180.0, 1, progress=False)
    print(f"load average {os.getloadavg()}, cores {os.cpu_count()}, torch {torch.__version__}")
    print(f"{'model':8} {'H':>3} {'s/epoch':>8} {'epochs':>7} {'full training':>14}")
    per = {}
    for H in args.horizons:
        for name, cls in (("msmlp", MSMLP), ("seq2seq", Seq2Seq)):
            spe = seconds_per_epoch(cls, train, val, H, args.epochs, threads=1)
            per[(name, H)] = spe
            full = spe * THESIS_EPOCHS[name]
            print(f"{name:8} {H:>3} {spe:8.3f} {THESIS_EPOCHS[name]:>7} {full / 60:11.1f} min")
    H = max(args.horizons)
    base = seconds_per_epoch(Seq2Seq, train, val, H, args.epochs, threads=torch.get_num_threads())
    print(f"\nSeq2Seq H={H}: 1 thread {per[('seq2seq', H)]:.3f} s/epoch, {torch.get_num_threads()} threads "
          f"(torch default) {base:.3f} s/epoch, ratio default/ours = {base / per[('seq2seq', H)]:.2f}")
    print(f"thesis-length Seq2Seq H={H} training (2000 epochs): {per[('seq2seq', H)] * 2000 / 60:.1f} min "
          f"(target: under 10 min on 2 cores)")


if __name__ == "__main__":
    main()

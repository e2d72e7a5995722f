"""How far the Seq2Seq LSTM's training epoch is above its matrix products: the most a faster LSTM
kernel could gain with the same loss, batches, schedule and checkpoint rule.

One process, one torch thread (the package default), thesis-size data (7641 training / 1800
validation windows at H = 20), alternated rounds (--repeat), medians:

- "epoch": seconds per epoch of the shipped training (model.fit; from the second epoch on,
  validation included), as bench_training.py times it;
- "GEMM floor": the same epoch's matrix products alone, each run as torch.mm / addmm on tensors of
  its shapes: per batch and step, the encoder's and decoder's LSTM gates (forward) and their two
  backward products (d[x; h] and dW); the head's two Dense layers on every decoder step (forward and
  the two backward products); the validation windows' forward pass;
- "merged": the same products with the LSTM's weight gradient as one product over all steps (it
  waits on no step's result), as a fused kernel would run it (oneDNN's RNN does);
- a 1024^3 product, for what one core reaches at all.

epoch / floor is the ceiling on the speed-up of any LSTM training kernel that keeps these products
(the elementwise gate work, the optimizer and the data handling all at zero cost).

    .venv/bin/python benchmarks/bench_lstm_floor.py [--horizon 20] [--epochs 4] [--repeat 3]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

from bench_training import machine, make_model, timed_fit
from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.data.windows import make_windows


def _products(shapes: list[tuple[int, int, int]], reps: int) -> float:
    """Seconds for one pass over `shapes` (m, k, n): C(m x n) += A(m x k) B(k x n), best of `reps`."""
    mats = [(torch.randn(m, k), torch.randn(k, n), torch.zeros(m, n)) for m, k, n in set(shapes)]
    by_shape = {s: t for s, t in zip(set(shapes), mats)}
    order = [by_shape[s] for s in shapes]
    for a, b, c in order:  # warm
        c.addmm_(a, b)
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for a, b, c in order:
            c.addmm_(a, b)
        best = min(best, time.perf_counter() - t0)
    return best


def floor_shapes(n_train: int, n_val: int, batch: int, hist: int, H: int, width: int, head: int,
                 n_nu: int = 3, n_tau: int = 2, merged: bool = False) -> list[tuple[int, int, int]]:
    """(m, k, n) of every matrix product of one epoch (training batches, forward and backward; the
    validation windows, forward only). merged: the weight gradient as one product over all steps (it
    waits on no step's result), as oneDNN's RNN runs it; the gates and d[x, h] stay one per step (the
    inputs' share alone, k = 2-5, is a slower product than with h's share beside it)."""
    g = 4 * width
    shapes = []

    def lstm(B, steps, n_in, backward):
        k = n_in + width
        if merged:
            shapes.extend([(B, k, g)] * steps)
            if backward:
                shapes.extend([(B, g, k)] * steps)
                shapes.append((g, B * steps, k))  # dW = dgates^T [x, h], all steps at once
            return
        for _ in range(steps):
            shapes.append((B, k, g))  # gates = [x, h] W^T
            if backward:
                shapes.append((B, g, k))  # d[x, h] = dgates W
                shapes.append((g, B, k))  # dW += dgates^T [x, h]

    def head_layers(B, backward):
        for k, n in ((width, head), (head, n_nu)):
            shapes.append((B * H, k, n))
            if backward:
                shapes.append((B * H, n, k))
                shapes.append((k, B * H, n))

    for i in range(0, n_train, batch):
        B = min(batch, n_train - i)
        lstm(B, hist, n_nu + n_tau, True)
        lstm(B, H, n_tau, True)
        head_layers(B, True)
    for i in range(0, n_val, batch):
        B = min(batch, n_val - i)
        lstm(B, hist, n_nu + n_tau, False)
        lstm(B, H, n_tau, False)
        head_layers(B, False)
    return shapes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=4, help="epochs per timed training (the first is not timed)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    H = args.horizon
    train_ds = collect_dataset(764.1, 0, progress=False)
    val_ds = collect_dataset(180.0, 1, progress=False)
    model = make_model("seq2seq", H, args.epochs)
    cfg = model.config
    n_tr = len(make_windows(train_ds.nu, train_ds.tau, model.vel_history, model.thrust_history, H).target)
    n_va = len(make_windows(val_ds.nu, val_ds.tau, model.vel_history, model.thrust_history, H).target)
    args_ = (n_tr, n_va, cfg.batch_size, cfg.history, H, cfg.width, cfg.head_hidden)
    shapes, merged = floor_shapes(*args_), floor_shapes(*args_, merged=True)
    flop = sum(2 * m * k * n for m, k, n in shapes)
    assert sum(2 * m * k * n for m, k, n in merged) == flop  # merging keeps the arithmetic
    peak_shape = [(1024, 1024, 1024)]
    print(machine())
    print(f"Seq2Seq LSTM 1 x {cfg.width}, head {cfg.head_hidden}, H = {H}, batch {cfg.batch_size}: "
          f"{n_tr} training / {n_va} validation windows; {len(shapes)} products per step "
          f"({len(merged)} merged), {flop / 1e9:.2f} GFLOP per epoch")
    epochs, floors, floors_m, peaks = [], [], [], []
    for r in range(max(1, args.repeat)):
        for which in (("epoch", "floor") if r % 2 == 0 else ("floor", "epoch")):
            if which == "epoch":
                epochs.append(timed_fit(make_model("seq2seq", H, args.epochs), train_ds, val_ds)[0])
            else:
                floors.append(_products(shapes, 3))
                floors_m.append(_products(merged, 3))
                peaks.append(2 * 1024 ** 3 / _products(peak_shape, 5))
        print(f"  round {r + 1}: epoch {epochs[-1]:.3f} s, GEMM floor {floors[-1]:.3f} s "
              f"({flop / floors[-1] / 1e9:.1f} GFLOP/s), merged {floors_m[-1]:.3f} s "
              f"({flop / floors_m[-1] / 1e9:.1f} GFLOP/s); 1024^3 product {peaks[-1] / 1e9:.1f} GFLOP/s")
    e, f, fm = statistics.median(epochs), statistics.median(floors), statistics.median(floors_m)
    print(f"median: epoch {e:.3f} s; GEMM floor {f:.3f} s ({flop / f / 1e9:.1f} GFLOP/s), epoch / floor = {e / f:.2f}; "
          f"merged {fm:.3f} s ({flop / fm / 1e9:.1f} GFLOP/s), epoch / floor = {e / fm:.2f}; "
          f"1024^3 product {statistics.median(peaks) / 1e9:.1f} GFLOP/s "
          f"(epoch / floor: the most a faster LSTM kernel could gain, keeping these products)")
    print(machine())


if __name__ == "__main__":
    main()

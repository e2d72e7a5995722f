"""The training loop of the learned predictors, and the torch thread count it runs with.

Training (thesis 3.2.3, 4.4.2): an epoch is a seeded permutation of the windows cut into
mini-batches, Adam with a step learning-rate schedule, and one cheap full-batch pass over the
validation windows. The checkpoint with the lowest validation loss is kept (4.4.2). The loss is
eq. (3.4) on normalized targets: the mean over windows and horizon steps of the squared
Euclidean norm of the 3-vector error.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np


def resolve_threads(n: int | None) -> int:
    """torch_threads=None -> 1: these nets are too small to gain from more threads, and extra threads
    cost a lot on a loaded machine (docs/models-notes.md)."""
    if n is None:
        return 1
    if int(n) < 1:
        raise ValueError(f"torch_threads must be >= 1 or None, got {n}")
    return int(n)


@contextmanager
def torch_settings(threads: int | None) -> Iterator[None]:
    """The thread count for one training run; the previous count comes back after.

    torch.use_deterministic_algorithms is not switched on: it slows training (docs/models-notes.md),
    and the CPU kernels used here (Linear, LSTM, GRU, Adam) already give the same numbers for the
    same seed and thread count (tests/test_neural.py checks it).
    """
    import torch

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(resolve_threads(threads))
    try:
        yield
    finally:
        torch.set_num_threads(prev_threads)


# --------------------------------------------------------------------------------------- training

@dataclass
class TrainResult:
    epochs_run: int
    best_epoch: int  # 1-based epoch whose weights were kept
    best_val_loss: float
    initial_val_loss: float  # before the first update: a training run must beat it
    train_time_s: float
    history: list[tuple[int, float, float, float]] = field(default_factory=list)  # epoch, train, val, lr

    def summary(self) -> dict:
        return {
            "epochs_run": self.epochs_run,
            "best_epoch": self.best_epoch,
            "best_val_loss": self.best_val_loss,
            "initial_val_loss": self.initial_val_loss,
            "final_train_loss": self.history[-1][1] if self.history else None,
            "train_time_s": round(self.train_time_s, 3),
        }


def horizon_mse(pred, target):
    """Eq. (3.4): mean over windows and steps of ||Y - Y_hat||^2 (sum over u, v, r)."""
    return ((pred - target) ** 2).sum(-1).mean()


def train_network(net, train_inputs: Sequence, train_target, val_inputs: Sequence, val_target, *,
                  epochs: int, batch_size: int, lr: float, lr_step_epochs: int, lr_gamma: float,
                  grad_clip: float | None, seed: int, progress: bool = True,
                  callback: Callable[[int, float, float], object] | None = None,
                  desc: str = "training") -> TrainResult:
    """Mini-batch Adam on tensors already in memory; keeps the best-validation weights in `net`.

    `callback(epoch, train_loss, val_loss)` runs after every epoch (1-based); returning True stops
    the training early (the best checkpoint so far is kept).
    """
    import torch

    from ..utils.progress import progress_bar

    n = len(train_target)
    gen = torch.Generator().manual_seed(int(seed))
    # foreach: the same per-tensor kernels in one call (the same numbers, less overhead per batch)
    opt = torch.optim.Adam(net.parameters(), lr=lr, foreach=True)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, int(lr_step_epochs)), gamma=lr_gamma)
    params = [p for p in net.parameters() if p.requires_grad]

    def val_loss() -> float:
        net.eval()
        with torch.no_grad():
            loss = float(horizon_mse(net(*val_inputs), val_target))
        net.train()
        return loss

    best = val_loss()
    initial = best
    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    best_epoch = 0
    history = []
    t0 = time.perf_counter()
    bar = progress_bar(range(1, epochs + 1), desc=desc, unit="epoch", enabled=progress)
    net.train()
    epoch = 0
    for epoch in bar:
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for start in range(0, n, batch_size):
            idx = perm[start:start + batch_size]  # index_select: the same rows as x[idx], 3x faster
            loss = horizon_mse(net(*(x.index_select(0, idx) for x in train_inputs)),
                               train_target.index_select(0, idx))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip:
                torch.nn.utils.clip_grad_norm_(params, grad_clip, foreach=True)
            opt.step()
            total += loss.detach().item() * len(idx)
        train_loss = total / n
        lr_now = opt.param_groups[0]["lr"]
        sched.step()
        v = val_loss()
        if v < best:  # strict: ties keep the earlier (smaller-step) checkpoint
            best, best_epoch = v, epoch
            best_state = {k: t.detach().clone() for k, t in net.state_dict().items()}
        history.append((epoch, train_loss, v, lr_now))
        bar.set_postfix(train=f"{train_loss:.3e}", val=f"{v:.3e}", best=f"{best:.3e}", refresh=False)
        if not np.isfinite(train_loss):
            bar.close()
            raise FloatingPointError(f"{desc}: training loss became {train_loss} at epoch {epoch}; "
                                     f"lower the learning rate (lr={lr}) or set grad_clip")
        if callback is not None and callback(epoch, train_loss, v) is True:
            break
    bar.close()
    net.load_state_dict(best_state)
    net.eval()
    return TrainResult(epochs_run=epoch, best_epoch=best_epoch, best_val_loss=float(best),
                       initial_val_loss=float(initial), train_time_s=time.perf_counter() - t0, history=history)

"""The study's own configuration: the epoch budgets of the networks in each stage.

The whole study must run in about an hour on 2 cores. Measured single-thread training times on
thesis-size data (7641 rows): MS-MLP 2x64 0.024-0.046 s/epoch at any H; Seq2Seq 1x32 0.19 (H=5),
0.37 (H=12), 0.45-0.74 (H=20) s/epoch. A network not listed here gets its default epochs times
the smallest fraction a listed network gets (`study_models.budget_epochs`). See
docs/noise-training.md for why the Seq2Seq's 500 epochs are enough.
"""
from __future__ import annotations

EPOCH_BUDGETS: dict[str, dict[str, int]] = {
    # "neural" stage: MS-MLP at the thesis's 1000 epochs (4.4.2); Seq2Seq at 500 with the
    # learning-rate schedule compressed to the same number of halvings (H = 20: 250 -> 500
    # epochs took the validation MSE from 2.8e-4 to 1.7e-4, below the thesis's 8.3e-4).
    "neural": {"msmlp": 1000, "seq2seq": 500},
    "neural_noisy": {"msmlp": 1000, "seq2seq": 500},  # noise-trained, H = 20 only (4.5.3)
    # --quick: 150 s of data, an epoch is a few mini-batches; enough to rank, not thesis numbers.
    "neural_quick": {"msmlp": 200, "seq2seq": 100},
    # Sweeps rank architectures, they need not converge them (compressed schedules).
    "sweep": {"msmlp": 200, "seq2seq": 60},  # 2 x 2 grid, 3 horizons: ~550 core-seconds
    "sweep_full": {"msmlp": 300, "seq2seq": 100},  # 4 x 3 grid: ~3500 core-seconds
    "sweep_quick": {"msmlp": 50, "seq2seq": 30},
    # Latency study: the trend over latency matters, not the last digit (~400 core-seconds).
    "latency": {"msmlp": 300, "seq2seq": 150},
    "latency_quick": {"msmlp": 50, "seq2seq": 30},
    # Robustness grid: every point trains every network again, so the latency study's budget
    # (the ranking over a mismatch axis, not converged numbers); "neural_noisy" for the full epochs.
    "robustness": {"msmlp": 300, "seq2seq": 150},
    "robustness_quick": {"msmlp": 20, "seq2seq": 10},
}

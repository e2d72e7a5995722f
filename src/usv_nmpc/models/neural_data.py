"""Training data of the learned predictors: records -> sliding windows -> normalized float32 tensors.

All sliding windows are built once (data.windows), normalized to [-1, 1] with the Table 4.4
limits (eqs. 4.3-4.6), and kept in memory as tensors; windows never cross a record boundary.
"""
from __future__ import annotations

import hashlib
from dataclasses import fields

import numpy as np

from ..data.dataset import Dataset
from ..data.normalization import Normalization
from ..data.windows import Windows, make_windows


def as_datasets(data) -> list[Dataset]:
    """A Dataset or a sequence of Datasets (separate records; windows never cross a record boundary)."""
    items = [data] if isinstance(data, Dataset) else list(data)
    if not items or not all(isinstance(d, Dataset) for d in items):
        raise TypeError(f"expected a Dataset or a list of Datasets, got {type(data).__name__}")
    return items


def datasets_hash(items: list[Dataset]) -> str:
    """Dataset.content_hash() for one record; for several, the sha256 of their hashes in order."""
    if len(items) == 1:
        return items[0].content_hash()
    return hashlib.sha256("\n".join(d.content_hash() for d in items).encode()).hexdigest()


def concat_windows(parts: list[Windows]) -> Windows:
    if len(parts) == 1:
        return parts[0]
    return Windows(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Windows)))


def build_windows(records: list[tuple[np.ndarray, np.ndarray]], vel_history: int, thrust_history: int,
                  horizon: int, what: str) -> Windows:
    parts = []
    for i, (nu, tau) in enumerate(records):
        try:
            parts.append(make_windows(nu, tau, vel_history, thrust_history, horizon))
        except ValueError as exc:
            raise ValueError(f"{what} record {i}: {exc}") from None
    return concat_windows(parts)


def window_tensors(w: Windows, norm: Normalization):
    """Normalized float32 tensors (nu_hist, tau_hist, tau_future) and the normalized target."""
    import torch

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

    inputs = (t(norm.nu.normalize(w.nu_hist)), t(norm.tau.normalize(w.tau_hist)),
              t(norm.tau.normalize(w.tau_future)))
    return inputs, t(norm.nu.normalize(w.target))

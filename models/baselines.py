"""The honest-comparison baselines of DESIGN §2, scored on the shared test split.

* persistence: predict the previous applied torque, τ̂[k] = τ[k−1];
* linear extrapolation: τ̂[k] = 2·τ[k−1] − τ[k−2];
* nominal rigid-body model: τ̂[k] = RNEA(q[k], q̇[k], q̈[k]) on the plant's nominal parameters.

"The best trivial baseline" is the better (lower mean nMSE) of persistence and extrapolation.
The rigid-body model belongs to the plant (``runtime``), which ``models`` must not import: the
caller passes the plant's ``rnea`` callable in.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nirc import metrics
from nirc.dataset import Dataset
from nirc.errors import NircError

Rnea = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``rnea(q, qd, qdd) -> tau`` for one sample ([dof] arrays)."""


def _idx(ds: Dataset, idx: np.ndarray | None) -> np.ndarray:
    idx = metrics.test_indices(ds) if idx is None else np.asarray(idx, dtype=np.int64)
    if idx.size and (idx.min() < 2 or np.any(ds.episode[idx] != ds.episode[idx - 1])):
        raise NircError("baseline indices need a previous sample in the same episode")
    return idx


def persistence(ds: Dataset, idx: np.ndarray | None = None) -> np.ndarray:
    """τ[k−1] at each index k (default: the test indices), [len(idx), dof]."""
    idx = _idx(ds, idx)
    return ds.tau[idx - 1].copy()


def extrapolation(ds: Dataset, idx: np.ndarray | None = None) -> np.ndarray:
    """2·τ[k−1] − τ[k−2] at each index k (default: the test indices), [len(idx), dof]."""
    idx = _idx(ds, idx)
    if idx.size and np.any(ds.episode[idx] != ds.episode[idx - 2]):
        raise NircError("extrapolation indices need two previous samples in the same episode")
    return 2.0 * ds.tau[idx - 1] - ds.tau[idx - 2]


def nominal_rnea(ds: Dataset, rnea: Rnea, idx: np.ndarray | None = None) -> np.ndarray:
    """The nominal rigid-body model's torque at each index k (default: the test indices)."""
    idx = metrics.test_indices(ds) if idx is None else np.asarray(idx, dtype=np.int64)
    out = np.empty((len(idx), ds.dof))
    for r, k in enumerate(idx):
        out[r] = rnea(ds.q[k], ds.qd[k], ds.qdd[k])
    return out


def baseline_table(ds: Dataset, rnea: Rnea | None = None) -> dict:
    """Per-joint and mean nMSE of every baseline on the shared test split.

    Returns ``{"persistence": {"nmse": [...], "nmse_mean": x}, "extrapolation": {...},
    "nominal_rnea": {...} (only when ``rnea`` is given), "best_trivial": {"name": ...,
    "nmse": [...], "nmse_mean": x}, "test_samples": M}``.
    """
    idx = metrics.test_indices(ds)
    table: dict = {
        "persistence": metrics.score(ds, persistence(ds, idx), idx),
        "extrapolation": metrics.score(ds, extrapolation(ds, idx), idx),
    }
    if rnea is not None:
        table["nominal_rnea"] = metrics.score(ds, nominal_rnea(ds, rnea, idx), idx)
    best = min(("persistence", "extrapolation"), key=lambda k: table[k]["nmse_mean"])
    table["best_trivial"] = {"name": best, **table[best]}
    table["test_samples"] = int(len(idx))
    return table


__all__ = ["baseline_table", "extrapolation", "nominal_rnea", "persistence"]

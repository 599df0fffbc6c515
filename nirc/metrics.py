"""Accuracy metric of DESIGN §2 and the shared test split.

nMSE per joint = MSE of the prediction / variance of that joint's torque on the test split;
the headline figure is the mean over joints. Every model and baseline is scored on the same
samples, :func:`test_indices`: k ≥ train_end + 2 whose two predecessors belong to the same
episode, so that persistence and linear extrapolation are defined everywhere. The variance is
taken over the whole test split ``tau[train_end:]``.
"""

from __future__ import annotations

import numpy as np

from nirc.dataset import Dataset
from nirc.errors import NircError


def nmse_per_joint(pred: np.ndarray, true: np.ndarray, var: np.ndarray) -> np.ndarray:
    """``mean((pred − true)², axis=0) / var`` per joint; shapes [M, dof], [M, dof], [dof]."""
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if pred.shape != true.shape or pred.ndim != 2:
        raise NircError(f"prediction shape {pred.shape} does not match target shape {true.shape} ([M, dof])")
    if var.shape != (pred.shape[1],):
        raise NircError(f"variance shape {var.shape} does not match {pred.shape[1]} joints")
    if pred.shape[0] == 0:
        raise NircError("no samples to score (empty test split)")
    if np.any(~(var > 0)):
        j = int(np.flatnonzero(~(var > 0))[0])
        raise NircError(f"joint {j}: torque variance on the test split is {var[j]}, nMSE is undefined")
    return ((pred - true) ** 2).mean(axis=0) / var


def test_indices(ds: Dataset) -> np.ndarray:
    """The shared test samples: k in [train_end+2, N) with episode[k] == episode[k−1] == episode[k−2]."""
    idx = ds.test_indices()
    if idx.size == 0:
        raise NircError(
            f"dataset {ds.meta.get('source', ds.plant)}: no test samples (train_end {ds.train_end}, N {ds.n})"
        )
    return idx


def test_variance(ds: Dataset) -> np.ndarray:
    """Per-joint torque variance over the test split ``tau[train_end:]``."""
    return ds.test_variance()


def score(ds: Dataset, pred_test: np.ndarray, idx: np.ndarray | None = None) -> dict:
    """Score predictions on the test indices: ``{"nmse": [per joint], "nmse_mean": float}``.

    ``pred_test`` is [len(idx), dof] (rows in the order of ``idx``, default :func:`test_indices`).
    """
    idx = test_indices(ds) if idx is None else np.asarray(idx)
    per = nmse_per_joint(pred_test, ds.tau[idx], test_variance(ds))
    return {"nmse": [float(v) for v in per], "nmse_mean": float(per.mean())}


# Not pytest tests despite their names: keep pytest from collecting them where a test module imports them.
test_indices.__test__ = False  # type: ignore[attr-defined]
test_variance.__test__ = False  # type: ignore[attr-defined]

__all__ = ["nmse_per_joint", "score", "test_indices", "test_variance"]

"""The trained-model file ``model.pt`` (DESIGN §6): plain data, loadable with ``weights_only=True``.

Layout (a dict)::

    format       "nirc-model"          version  MODEL_VERSION
    config       plain dict: plant, joints, dof, dt, encoding, steps, rate_gain, seed, liquid{...}
                 (``LiquidConfig``), readout{hidden, prev_torque, residual}, prev_torque, residual,
                 and the learning protocol's settings (epochs, lr, weight_decay, patience,
                 zero_init_output, val_fraction)
    state        {name: tensor}: liquid.w_in [n, channels], liquid.w_rec [n, n], liquid.positions
                 [n, 3], liquid.inhibitory [n] bool, optional liquid.delta_i / liquid.delta_v [n]
                 (heterogeneous liquids), readout.<k>.weight [out, in] / readout.<k>.bias [out]
    norm         {x_mean, x_std, tau_mean, tau_std, feat_mean, feat_std, delta_std}: tensors
                 (delta_std: σ_Δ of the residual readout's output, per joint)
    encoder      {theta: tensor [3·dof]} (delta thresholds; stored for every encoder)
    history      plain dict (training curves, validation nMSE, PSO best-so-far per iteration)
    calibration  optional {raster: tensor [steps, channels]}: the encoded start of the training
                 data, for the compiler's calibration run (written by ``nirc train``)

Sparse weights (version 2): a state tensor that is large and mostly zero (the recurrent weights
of a 10,000-neuron liquid: 1 % dense, 800 MB as float64) is stored as its COO triplets, a dict
``{row, col, data, shape}`` of plain tensors (:mod:`nirc.sparse`), and loads as a scipy CSR
matrix. Files without such a tensor are written as version 1, which older readers accept.

The core reads it without importing ``models`` (the frontend of the compiler).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from nirc.atomic import atomic_write_bytes
from nirc.errors import NircError
from nirc.sparse import TRIPLET_PARTS, as_storable, from_triplets, issparse, to_triplets

MODEL_FORMAT = "nirc-model"
MODEL_VERSION = 2  # the newest this nirc reads; 2 adds sparse state tensors (see above)
DENSE_MODEL_VERSION = 1  # what a file without sparse tensors is written as
REQUIRED_STATE = ("liquid.w_in", "liquid.w_rec")
REQUIRED_NORM = ("x_mean", "x_std", "tau_mean", "tau_std", "feat_mean", "feat_std")


def save_model(path: str | os.PathLike, model: dict[str, Any]) -> Path:
    import torch

    state = {k: as_storable(v) if _is_matrix(v) else v for k, v in dict(model.get("state") or {}).items()}
    sparse = any(issparse(v) for v in state.values())
    version = MODEL_VERSION if sparse else DENSE_MODEL_VERSION
    model = {"format": MODEL_FORMAT, "version": version, **model, "state": state}
    validate_model(model, str(path))
    model["state"] = {k: to_triplets(v) if issparse(v) else v for k, v in state.items()}
    buf = io.BytesIO()
    torch.save(_to_plain(model, torch), buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_model(path: str | os.PathLike) -> dict[str, Any]:
    """Load and validate; tensors become float64/bool numpy arrays. Never executes code."""
    import torch

    path = str(path)
    if not os.path.isfile(path):
        raise NircError(f"{path}: no such model file")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for corrupt or unsafe files
        raise NircError(
            f"{path}: not a readable nirc model file ({type(e).__name__}: {str(e)[:200]})"
        ) from None
    model = _to_numpy(raw)
    if isinstance(model, dict) and isinstance(model.get("state"), dict):
        model["state"] = {k: _sparse_or_value(v, f"{path}: state {k}") for k, v in model["state"].items()}
    validate_model(model, path)
    return model


def _is_matrix(v: Any) -> bool:
    return issparse(v) or (isinstance(v, np.ndarray) and v.ndim == 2)


def _sparse_or_value(v: Any, owner: str) -> Any:
    """A stored triplet dict → CSR (checked); anything else unchanged."""
    if isinstance(v, dict) and set(v) == set(TRIPLET_PARTS):
        return from_triplets(*(np.asarray(v[k]) for k in TRIPLET_PARTS), owner=owner)
    return v


def _to_plain(obj: Any, torch) -> Any:
    """numpy arrays → tensors, numpy scalars → Python scalars: what weights_only loading accepts."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): _to_plain(v, torch) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_plain(v, torch) for v in obj]
    return obj


def _to_numpy(obj: Any) -> Any:
    if hasattr(obj, "detach") and hasattr(obj, "numpy"):
        return obj.detach().cpu().numpy()
    if isinstance(obj, dict):
        return {k: _to_numpy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_numpy(v) for v in obj]
    return obj


def validate_model(model: Any, path: str) -> None:
    if not isinstance(model, dict):
        raise NircError(f"{path}: not a nirc model (top level is {type(model).__name__}, expected a dict)")
    fmt, ver = model.get("format"), model.get("version")
    if fmt != MODEL_FORMAT:
        raise NircError(f"{path}: format {fmt!r} is not {MODEL_FORMAT!r}")
    if not isinstance(ver, int) or ver > MODEL_VERSION or ver < 1:
        raise NircError(
            f"{path}: model format version {ver!r} is not supported (this nirc reads up to "
            f"{MODEL_VERSION}); upgrade nirc"
        )
    for key in ("config", "state", "norm", "encoder"):
        if not isinstance(model.get(key), dict):
            raise NircError(f"{path}: missing or malformed section {key!r}")
    cfg, state = model["config"], model["state"]
    for key in ("dof", "steps", "encoding", "liquid", "prev_torque", "residual"):
        if key not in cfg:
            raise NircError(f"{path}: config lacks {key!r}")
    for key in REQUIRED_STATE:
        if key not in state:
            raise NircError(f"{path}: state lacks {key!r}")
    for key in REQUIRED_NORM:
        if key not in model["norm"]:
            raise NircError(f"{path}: norm lacks {key!r}")
    n = int(cfg["liquid"]["neurons"])
    w_in, w_rec = (v if issparse(v) else np.asarray(v) for v in (state["liquid.w_in"], state["liquid.w_rec"]))
    if w_rec.shape != (n, n):
        raise NircError(f"{path}: liquid.w_rec has shape {w_rec.shape}, expected ({n}, {n})")
    if w_in.ndim != 2 or w_in.shape[0] != n:
        raise NircError(f"{path}: liquid.w_in has shape {w_in.shape}, expected ({n}, channels)")
    for name, arr in state.items():
        if isinstance(arr, dict):
            raise NircError(f"{path}: state {name} is a dict but not sparse triplets {TRIPLET_PARTS}")
        a = arr.data if issparse(arr) else np.asarray(arr)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise NircError(f"{path}: state {name} contains non-finite values")

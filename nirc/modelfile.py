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

The core reads it without importing ``models`` (the frontend of the compiler).

Large sparse state arrays (the recurrent weights of a big liquid: ~12 % of entries nonzero) are
stored as ``{"sparse_shape": [..], "index": int32 [ndim, nnz], "value": [nnz]}`` (version 2) and
come back dense from :func:`load_model`, so a 1024-neuron liquid ships in a few MB.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from nirc.atomic import atomic_write_bytes
from nirc.errors import NircError

MODEL_FORMAT = "nirc-model"
MODEL_VERSION = 2
SPARSE_MIN_SIZE = 65_536  # arrays this large ...
SPARSE_MAX_DENSITY = 0.25  # ... and at most this dense are stored sparse
REQUIRED_STATE = ("liquid.w_in", "liquid.w_rec")
REQUIRED_NORM = ("x_mean", "x_std", "tau_mean", "tau_std", "feat_mean", "feat_std")


def save_model(path: str | os.PathLike, model: dict[str, Any]) -> Path:
    import torch

    model = {"format": MODEL_FORMAT, "version": MODEL_VERSION, **model}
    validate_model(model, str(path))
    stored = {**model, "state": {k: _pack(v) for k, v in model["state"].items()}}
    buf = io.BytesIO()
    torch.save(_to_plain(stored, torch), buf)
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
        model["state"] = {k: _unpack(v, path, k) for k, v in model["state"].items()}
    validate_model(model, path)
    return model


def _pack(a: Any) -> Any:
    """A large, mostly-zero float array as its nonzero entries (see the module docstring)."""
    a = np.asarray(a)
    if a.dtype.kind != "f" or a.size < SPARSE_MIN_SIZE:
        return a
    nz = np.nonzero(a)
    if len(nz[0]) > SPARSE_MAX_DENSITY * a.size:
        return a
    return {"sparse_shape": list(a.shape), "index": np.stack(nz).astype(np.int32), "value": a[nz]}


def _unpack(v: Any, path: str, name: str) -> Any:
    if not isinstance(v, dict):
        return v
    try:
        shape = tuple(int(n) for n in v["sparse_shape"])
        idx, val = np.asarray(v["index"], dtype=np.int64), np.asarray(v["value"])
        if idx.shape != (len(shape), val.shape[0]) or np.any(idx < 0) or np.any(idx.T >= np.array(shape)):
            raise ValueError("index out of range")
        if int(np.prod(shape)) > 2**34:
            raise ValueError(f"shape {shape} too large")
        out = np.zeros(shape, dtype=val.dtype)
        out[tuple(idx)] = val
        return out
    except (KeyError, TypeError, ValueError) as e:
        raise NircError(f"{path}: state {name} is a malformed sparse array ({e})") from None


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
    w_in, w_rec = np.asarray(state["liquid.w_in"]), np.asarray(state["liquid.w_rec"])
    if w_rec.shape != (n, n):
        raise NircError(f"{path}: liquid.w_rec has shape {w_rec.shape}, expected ({n}, {n})")
    if w_in.ndim != 2 or w_in.shape[0] != n:
        raise NircError(f"{path}: liquid.w_in has shape {w_in.shape}, expected ({n}, channels)")
    for name, arr in state.items():
        a = np.asarray(arr)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise NircError(f"{path}: state {name} contains non-finite values")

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

Sparse weights (version 3): a state tensor that is large and mostly zero (the recurrent weights
of a 10,000-neuron liquid: 1 % dense, 800 MB as float64) is stored as its COO triplets, a dict
``{row, col, data, shape}`` of plain tensors (:mod:`nirc.sparse`), and loads as a scipy CSR
matrix; the digest covers the stored triplets. Files without such a tensor are written as
version 2, which the previous reader accepts.

The core reads it without importing ``models`` (the frontend of the compiler).
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from nirc.atomic import atomic_write_bytes
from nirc.errors import NircError
from nirc.sparse import TRIPLET_PARTS, as_storable, from_triplets, issparse, to_triplets

MODEL_FORMAT = "nirc-model"
MODEL_VERSION = 3  # 2: a digest of every tensor and value; 3: sparse state tensors as triplets
DENSE_MODEL_VERSION = 2  # what a file without sparse tensors is written as
FIRST_DIGEST_VERSION = 2
"""Model files of version 1 predate the digest and are read without one (the shipped models among
them); from version 2 the digest is required and checked."""
REQUIRED_STATE = ("liquid.w_in", "liquid.w_rec")
REQUIRED_NORM = ("x_mean", "x_std", "tau_mean", "tau_std", "feat_mean", "feat_std")
ENVELOPE = ("format", "version", "digest")


def save_model(path: str | os.PathLike, model: dict[str, Any]) -> Path:
    import torch

    body = {k: v for k, v in model.items() if k not in ENVELOPE}
    state = {k: as_storable(v) if _is_matrix(v) else v for k, v in dict(body.get("state") or {}).items()}
    sparse = any(issparse(v) for v in state.values())
    version = MODEL_VERSION if sparse else DENSE_MODEL_VERSION
    model = {"format": MODEL_FORMAT, "version": version, **body, "state": state}
    validate_model(model, str(path))
    model["state"] = {k: to_triplets(v) if issparse(v) else v for k, v in state.items()}
    model["digest"] = {"sha256": model_digest(model)}  # over what is stored
    buf = io.BytesIO()
    torch.save(_to_plain(model, torch), buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_model(path: str | os.PathLike) -> dict[str, Any]:
    """Load and validate; tensors become float64/bool numpy arrays. Never executes code."""
    import pickle

    import torch

    from nirc.safezip import SafeZip

    path = str(path)
    if not os.path.isfile(path):
        raise NircError(f"{path}: no such model file")
    with SafeZip(path, "nirc model file"):  # declared sizes and compression ratios, before torch reads
        pass
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # torch's text here advises weights_only=False, i.e. running the file's code: never pass it on
        raise NircError(
            f"{path}: not a nirc model file: it holds Python objects other than tensors and plain "
            "containers, which nirc never loads (a safe load refuses to run a file's code)"
        ) from None
    except Exception as e:  # torch raises many types for corrupt files
        text = " ".join(str(e).split("\n")[0].split())[:200]
        raise NircError(f"{path}: not a readable nirc model file ({type(e).__name__}: {text})") from None
    model = _to_numpy(raw)
    stored = model.get("state") if isinstance(model, dict) else None
    if isinstance(stored, dict):
        model["state"] = {k: _sparse_or_value(v, f"{path}: state {k}") for k, v in stored.items()}
    validate_model(model, path)
    _check_digest({**model, "state": stored}, path)  # the digest is over the stored triplets
    return model


def _is_matrix(v: Any) -> bool:
    return issparse(v) or (isinstance(v, np.ndarray) and v.ndim == 2)


def _sparse_or_value(v: Any, owner: str) -> Any:
    """A stored triplet dict → CSR (checked); anything else unchanged."""
    if isinstance(v, dict) and set(v) == set(TRIPLET_PARTS):
        return from_triplets(*(np.asarray(v[k]) for k in TRIPLET_PARTS), owner=owner)
    return v


def model_digest(model: dict[str, Any]) -> str:
    """sha256 over every tensor (dtype, shape, bytes) and value of ``model`` but its digest, in
    key order: a flipped bit anywhere in the data changes it."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in model.items() if k != "digest"})
    return h.hexdigest()


def _feed(h, obj: Any) -> None:
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            h.update(repr(str(k)).encode())
            _feed(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, list | tuple):
        h.update(b"[")
        for v in obj:
            _feed(h, v)
        h.update(b"]")
    elif hasattr(obj, "detach") and hasattr(obj, "numpy"):
        _feed(h, obj.detach().cpu().numpy())
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"<{a.dtype.str}{a.shape}>".encode())
        h.update(a.view(np.uint8).reshape(-1).data if a.size else b"")
    elif isinstance(obj, np.generic):
        _feed(h, obj.item())
    else:
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


def _check_digest(model: dict[str, Any], path: str) -> None:
    d = model.get("digest")
    if d is None and model["version"] < FIRST_DIGEST_VERSION:
        return
    if not isinstance(d, dict) or not isinstance(d.get("sha256"), str):
        raise NircError(f"{path}: model file lacks its digest (digest.sha256), required from version 2")
    if d["sha256"] != model_digest(model):
        raise NircError(
            f"{path}: the tensors do not match the file's digest (the file is corrupt or was changed "
            "after it was written); retrain or restore it"
        )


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
    if not isinstance(fmt, str) or fmt != MODEL_FORMAT:
        raise NircError(f"{path}: format {str(fmt)[:40]!r} is not {MODEL_FORMAT!r}")
    if not isinstance(ver, int) or isinstance(ver, bool) or ver > MODEL_VERSION or ver < 1:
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
    _check_semantics(model, path)


def _numeric(v: Any, where: str) -> np.ndarray:
    if not isinstance(v, np.ndarray) or v.dtype.kind not in "biuf":
        raise NircError(f"{where} must be a numeric tensor, got {type(v).__name__} {str(v)[:40]!r}")
    return v


def _check_semantics(model: dict, path: str) -> None:
    """The rules of the compiler (nirc/passes/validate.py) and the machine's limits (nirc/limits.py),
    applied to the file's values, so that a loaded model is one ``nirc train`` could have written."""
    from nirc.limits import as_count, check_neurons, check_steps, is_number
    from nirc.passes.validate import HOST_VECTORS, decay_violations, host_violations, threshold_violations

    cfg, state, norm = model["config"], model["state"], model["norm"]
    liquid = cfg["liquid"]
    if not isinstance(liquid, dict):
        raise NircError(f"{path}: config.liquid must be an object, got {type(liquid).__name__}")
    for name, arr in state.items():
        a = _numeric(arr.data if issparse(arr) else arr, f"{path}: state {name}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise NircError(f"{path}: state {name} contains non-finite values")
    n = as_count(liquid.get("neurons"), f"{path}: config.liquid.neurons")
    w_in, w_rec = state["liquid.w_in"], state["liquid.w_rec"]
    if w_rec.shape != (n, n):
        raise NircError(f"{path}: liquid.w_rec has shape {w_rec.shape}, expected ({n}, {n})")
    if w_in.ndim != 2 or w_in.shape[0] != n:
        raise NircError(f"{path}: liquid.w_in has shape {w_in.shape}, expected ({n}, channels)")
    channels = int(w_in.shape[1])
    check_neurons(n, channels, f"{path}: config.liquid.neurons")
    check_steps(cfg["steps"], channels, n, f"{path}: config.steps")
    dt = cfg.get("dt", 0.01)
    if not is_number(dt) or not dt > 0:
        raise NircError(f"{path}: config.dt = {dt!r} must be a positive number of seconds")
    problems: list[str] = []
    for q in ("delta_i", "delta_v", "v_th", "bias"):
        v = state.get(f"liquid.{q}", liquid.get(q, 1.0 if q == "v_th" else 0.0))
        if isinstance(v, np.ndarray) and np.shape(v) in ((), (n,)):
            finite = bool(np.all(np.isfinite(v)))
        else:
            finite = is_number(v)
        if not finite:
            problems.append(f"liquid: {q} = {str(v)[:40]!r} must be a finite number or [{n}] of them")
        elif q == "v_th":
            problems += threshold_violations("liquid", v, integer=False)
        elif q != "bias":
            problems += decay_violations("liquid", q, v, integer=False)
    r = liquid.get("refractory", 0)
    if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r < 2**31:
        problems.append(f"liquid: refractory = {r!r} must be an integer ≥ 0")
    fields = {
        "encoding": cfg["encoding"],
        "dof": cfg["dof"],
        "prev_torque": cfg["prev_torque"],
        "residual": cfg["residual"],
        "rate_gain": cfg.get("rate_gain", 0.5),
        "encoder_seed": cfg.get("seed", 0),
        "plant": cfg.get("plant", ""),
        "joints": cfg.get("joints", []),
    }
    vectors = {k: norm.get(k) for k in HOST_VECTORS}
    if vectors["delta_std"] is None and isinstance(cfg["dof"], int):  # older files: unit σ_Δ
        vectors["delta_std"] = np.ones(cfg["dof"])
    vectors["theta"] = model["encoder"].get("theta")
    for k, v in vectors.items():
        if v is not None and not (isinstance(v, np.ndarray) and v.dtype.kind in "iuf"):
            problems.append(f"{k} must be a numeric tensor, got {type(v).__name__}")
            vectors[k] = None
    layers, k = [], 0
    while f"readout.{k}.weight" in state:
        layers.append((state[f"readout.{k}.weight"], state.get(f"readout.{k}.bias", np.zeros((0, 0)))))
        k += 1
    problems += host_violations(fields, vectors, layers, n, channels)
    if problems:
        more = f" (and {len(problems) - 6} more)" if len(problems) > 6 else ""
        raise NircError(f"{path}: invalid model: " + "; ".join(problems[:6]) + more)

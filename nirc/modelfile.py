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
MODEL_VERSION = 1
REQUIRED_STATE = ("liquid.w_in", "liquid.w_rec")
REQUIRED_NORM = ("x_mean", "x_std", "tau_mean", "tau_std", "feat_mean", "feat_std")


def save_model(path: str | os.PathLike, model: dict[str, Any]) -> Path:
    import torch

    model = {"format": MODEL_FORMAT, "version": MODEL_VERSION, **model}
    validate_model(model, str(path))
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
    validate_model(model, path)
    return model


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
    needs = ("dof", "steps", "encoding", "prev_torque", "residual")
    for key in needs + (("liquid",) if cfg.get("model", "lsm") != "snn" else ()):
        if key not in cfg:
            raise NircError(f"{path}: config lacks {key!r}")
    if cfg.get("model", "lsm") == "snn":
        _validate_snn(cfg, state, path)
        for key in REQUIRED_NORM:
            if key not in model["norm"]:
                raise NircError(f"{path}: norm lacks {key!r}")
        return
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


def _validate_snn(cfg: dict, state: dict, path: str) -> None:
    """A trained SNN (``config.model == "snn"``): ``config.snn`` lists populations
    {name, size, kind, delta_i, delta_v, v_th, bias} and connections {name, src, dst, shape,
    bias}; ``state`` holds ``snn.<connection>.weight`` [dst, src] (and ``.bias``) and the
    membrane readout ``readout.0.weight`` / ``readout.0.bias``."""
    net = cfg.get("snn")
    if not isinstance(net, dict) or not isinstance(net.get("populations"), list):
        raise NircError(f"{path}: an snn model lacks config.snn.populations")
    sizes = {str(net.get("input", "input")): None}
    for p in net["populations"]:
        if not isinstance(p, dict) or "name" not in p or "size" not in p:
            raise NircError(f"{path}: config.snn.populations holds a malformed entry")
        sizes[str(p["name"])] = int(p["size"])
    for c in net.get("connections") or []:
        key = f"snn.{c.get('name')}.weight"
        if key not in state:
            raise NircError(f"{path}: state lacks {key!r}")
        w = np.asarray(state[key])
        if c.get("src") not in sizes or c.get("dst") not in sizes or sizes[c["dst"]] is None:
            raise NircError(
                f"{path}: connection {c.get('name')} names unknown nodes {c.get('src')} -> {c.get('dst')}"
            )
        want0, want1 = sizes[c["dst"]], sizes[c["src"]]
        if w.ndim != 2 or w.shape[0] != want0 or (want1 is not None and w.shape[1] != want1):
            raise NircError(f"{path}: {key} has shape {w.shape}, expected ({want0}, {want1 or 'channels'})")
        if c.get("bias") and f"snn.{c['name']}.bias" not in state:
            raise NircError(f"{path}: state lacks 'snn.{c['name']}.bias'")
    if str(net.get("output")) not in sizes:
        raise NircError(f"{path}: config.snn.output {net.get('output')!r} is not a population")
    for name, arr in state.items():
        a = np.asarray(arr)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise NircError(f"{path}: state {name} contains non-finite values")

"""`nirc train`: dataset → model.pt (optionally with a PSO search of the liquid first)."""

from __future__ import annotations

import os
import sys
from dataclasses import replace

import numpy as np

from models.liquid import LiquidConfig
from models.lsm import TrainConfig, calibration_raster, train_lsm
from nirc.dataset import check_learnable, load_dataset
from nirc.errors import NircError
from nirc.limits import check_neurons, check_steps
from nirc.modelfile import save_model
from nirc.outputs import check_outputs


def config_from_args(a) -> TrainConfig:
    liquid = LiquidConfig(seed=a.seed)
    if a.neurons is not None:
        liquid = replace(liquid, neurons=a.neurons)
    cfg = TrainConfig(encoding=a.encoding, liquid=liquid, seed=a.seed)
    if a.steps is not None:
        cfg.steps = a.steps
    if a.epochs is not None:
        cfg.epochs = a.epochs
    if a.no_prev_torque:
        cfg.prev_torque, cfg.residual = False, False
    if a.search is None and (a.particles is not None or a.iterations is not None):
        raise NircError("--particles/--iterations apply to a search; add --search pso")
    if a.search and a.neurons is not None:
        raise NircError("--neurons conflicts with --search pso (the search chooses the liquid size)")
    return cfg


def check_resources(cfg: TrainConfig, ds) -> None:
    """The liquid and the steps per sample must fit this machine's memory (nirc/limits.py);
    training simulates one episode at a time."""
    channels = 2 * ds.x.shape[1]  # every encoder has two channels per input dimension
    n = check_neurons(cfg.liquid.neurons, channels, "--neurons")
    starts = ds.episode_starts()
    longest = int(np.max(np.diff(np.r_[starts, ds.n]))) if ds.n else 1
    check_steps(cfg.steps, channels, n, "--steps", samples=longest)


def check_trained(model: dict, data: str) -> None:
    """A fit whose loss or validation error is not finite is refused: nothing is written."""
    h = model["history"]
    losses = np.asarray(list(h.get("train_loss") or []) + list(h.get("val_loss") or []), dtype=float)
    val = float(h.get("val_nmse_mean", float("nan")))
    if not np.isfinite(val) or not np.all(np.isfinite(losses)):
        raise NircError(
            f"{data}: training diverged (validation nMSE {val:g}, "
            f"{int(np.sum(~np.isfinite(losses)))} non-finite loss value(s)); nothing was written"
        )


def run_train_command(a) -> None:
    stem = os.path.splitext(a.output)[0]
    search_outputs = [
        (stem + ".pso-checkpoint.npz", "the PSO checkpoint"),
        (stem + ".pso.png", "the PSO curve"),
    ]
    check_outputs([(a.output, "-o"), *(search_outputs if a.search else [])], [a.data])
    ds = load_dataset(a.data)
    cfg = config_from_args(a)
    check_learnable(ds, a.data)
    check_resources(cfg, ds)
    min_len = 200
    if ds.train_end < min_len or ds.n - ds.train_end < 10:
        raise NircError(
            f"{a.data}: dataset too short for training: {ds.train_end} training and "
            f"{ds.n - ds.train_end} test samples (need ≥ {min_len} and ≥ 10)"
        )
    history = {}
    if a.search == "pso":
        from models.pso import plot_curve, pso_search

        swarm = {k: v for k, v in (("particles", a.particles), ("iterations", a.iterations)) if v is not None}
        cfg, pso_hist = pso_search(
            ds,
            cfg,
            workers=a.workers,
            seed=a.seed,
            cluster=a.cluster,
            checkpoint=search_outputs[0][0],  # written after every iteration, for --resume
            resume=a.resume,
            **swarm,
        )
        history["pso"] = pso_hist
        figure = plot_curve(pso_hist, search_outputs[1][0])
        print(
            f"PSO best validation nMSE {pso_hist['best_cost']:.5f} with {pso_hist['best_liquid']} "
            f"(seed {pso_hist['best_seed']}; {pso_hist['seconds']:.1f} s on {pso_hist['backend']}); "
            f"curve: {figure}",
            file=sys.stderr,
        )
    elif a.resume or a.cluster:
        raise NircError("--resume/--cluster apply to a search; add --search pso")
    model = train_lsm(ds, cfg, progress=True, history=history)
    check_trained(model, a.data)
    model["calibration"] = {"raster": calibration_raster(model, ds)}
    save_model(a.output, model)
    h = model["history"]
    print(
        f"wrote {a.output}: {cfg.liquid.neurons}-neuron liquid, {cfg.encoding} encoding, T={cfg.steps}; "
        f"validation nMSE {h['val_nmse_mean']:.5f}; {h['mean_spikes_per_sample']:.0f} spikes/sample; "
        f"{h['train_seconds']:.1f} s"
    )

"""Particle-swarm search of the liquid structure (pyswarms), over the search space of
``models/search_space.py`` (the paper's Table I ranges for the paper's encoders).

Each particle is one point of that space, e.g. (n, P_input, C_ee, C_ei, C_ie, C_ii); its cost
is the validation nMSE on the tail of the training split of an LSM trained with that liquid.
Particles of one iteration are
evaluated in parallel worker processes. The best cost so far is recorded per iteration.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import numpy as np

from models import search_space
from models.lsm import TrainConfig, train_lsm

KEYS = tuple(d.key for d in search_space.PAPER_SPACE)  # the paper's dimensions

_DS = None
_CFG: TrainConfig | None = None
_BASE = None


def particle_config(base: TrainConfig, pos: np.ndarray) -> TrainConfig:
    return search_space.apply(base, search_space.space_for(base), pos)


def _init_worker(ds, cfg, base=None):
    global _DS, _CFG, _BASE
    import torch

    torch.set_num_threads(1)
    _DS, _CFG, _BASE = ds, cfg, base


def _evaluate(pos: np.ndarray) -> float:
    model = train_lsm(_DS, particle_config(_CFG, pos), progress=False, base_torque=_BASE)
    return float(model["history"]["val_nmse_mean"])


def pso_search(
    ds,
    base: TrainConfig,
    particles: int = 8,
    iterations: int = 8,
    workers: int | None = None,
    seed: int = 0,
    bounds: dict | None = None,
    progress: bool = True,
    base_torque=None,
) -> tuple[TrainConfig, dict]:
    """Returns the best config found and a history dict (best-so-far per iteration, all costs)."""
    import pyswarms as ps
    from tqdm import tqdm

    space = search_space.with_bounds(search_space.space_for(base), bounds)
    lo = np.array([d.lo for d in space], dtype=float)
    hi = np.array([d.hi for d in space], dtype=float)
    workers = workers or min(particles, os.cpu_count() or 1)
    rng_state = np.random.get_state()
    np.random.seed(seed)  # pyswarms draws its initial swarm and velocities from numpy's global generator
    opt = ps.single.GlobalBestPSO(
        n_particles=particles,
        dimensions=len(space),
        options={"c1": 1.5, "c2": 1.5, "w": 0.7},
        bounds=(lo, hi),
    )
    all_costs: list[list[float]] = []
    best_so_far: list[float] = []
    t0 = time.perf_counter()
    bar = tqdm(total=iterations * particles, desc="PSO", unit="particle", disable=not progress)
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(workers, initializer=_init_worker, initargs=(ds, base, base_torque)) as pool:

        def cost(swarm: np.ndarray) -> np.ndarray:
            out = []
            for c in pool.imap(_evaluate, list(swarm)):
                out.append(c)
                bar.update(1)
            all_costs.append(out)
            best_so_far.append(min([*(best_so_far[-1:] or []), *out]))
            bar.set_postfix(best=f"{best_so_far[-1]:.5f}")
            return np.asarray(out)

        best_cost, best_pos = opt.optimize(cost, iters=iterations, verbose=False)
    bar.close()
    np.random.set_state(rng_state)
    best_cfg = search_space.apply(base, space, np.asarray(best_pos))
    hist = {
        "particles": particles,
        "iterations": iterations,
        "best_so_far": best_so_far,
        "costs": all_costs,
        "best_cost": float(best_cost),
        "best_liquid": search_space.describe(best_cfg, space),
        "seconds": time.perf_counter() - t0,
        "workers": workers,
    }
    return best_cfg, hist

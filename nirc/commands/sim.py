"""`nirc sim`: an artifact's spiking part on a [steps, inputs] 0/1 raster → a trace .npz."""

from __future__ import annotations

import numpy as np

from backends.registry import load_executor
from nirc.artifact import load_artifact
from nirc.atomic import atomic_write
from nirc.errors import NircError
from nirc.targets import target_spec


def run_sim_command(artifact: str, raster_path: str, output: str, options: dict | None = None) -> None:
    """``options``: executor options; each goes to the targets that accept it (e.g. torch's dtype)."""
    art = load_artifact(artifact)
    try:
        raster = np.load(raster_path, allow_pickle=False)
    except Exception as e:
        raise NircError(f"{raster_path}: not a readable .npy raster ({type(e).__name__}: {e})") from None
    accepted = target_spec(art.target).options
    ex = load_executor(art, **{k: v for k, v in (options or {}).items() if k in accepted})
    out = ex.run_raster(raster)
    pops = art.population_names()
    arrays = {}
    for k, v in out.items():
        kind, _ = k.split("/", 1)
        arrays[kind if len(pops) == 1 else k] = v
        if len(pops) == 1 and kind == "spikes":
            arrays[k] = v
    atomic_write(output, lambda f: np.savez_compressed(f, **arrays))
    total = sum(int(v.sum()) for k, v in out.items() if k.startswith("spikes/"))
    print(f"wrote {output}: {len(raster)} steps, {total} spikes ({art.target})")

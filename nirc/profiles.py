"""The model configuration `nirc train` uses for each ``--prev-torque`` (and ``--base``) unless a
flag sets a part: the one place this rule lives. The parser (``nirc/cli.py``) prints it in
``nirc train --help``; ``models.lsm.config_for`` turns a profile into a ``TrainConfig``, and every
caller (the train command, ``nirc reproduce``, ``tools/make_pretrained.py``) goes through it.
Plain data, so the parser imports it without importing ``models``.

* ``applied`` / ``feedforward`` — the paper's configuration: delta code, 256-neuron liquid, MLP
  on the liquid's counts, beside the previous torque (it beats persistence; in the loop the applied
  torque acts as integral action);
* ``none`` (and every grey box, ``--base rnea``) — the network never sees a torque, so it must
  carry the absolute state: delta spikes cannot (they code changes; gravity and inertia depend on
  q), so it is a population code (10 fields per value over the training 0.5–99.5 % range, T = 8),
  a 1024-neuron liquid whose input synapses are scaled to the code's many spikes (w_in 0.02: with
  the delta liquid's 1.0 every neuron fires every step and the counts carry nothing), and an MLP
  readout on the liquid's and the input channels' counts. Measured by the research of issue 10
  (`nirc data --seed 7`, NOTES-issue10): at 80k samples input counts alone 0.119 on iCub, liquid +
  input counts 0.107 (RNEA 0.131); at 200k input counts 0.060, so `nirc data` defaults to 200k.
  The grey box (τ − RNEA) reaches 0.024–0.025 (iCub) / 0.038–0.040 (Baxter). Hidden 256,256 (512,512
  was no better at 80k and would make the shipped file ~10 MB); batches of 1024 and a short
  early-stopping budget keep the 150k-row readout fit to minutes.
"""

from __future__ import annotations

from typing import Any

TRAIN_PROFILES: dict[str, dict] = {
    "applied": {
        "encoding": "delta",
        "neurons": 256,
        "features": "liquid",
        "readout": "mlp",
        "hidden": [128, 64],
    },
    "feedforward": {
        "encoding": "delta",
        "neurons": 256,
        "features": "liquid",
        "readout": "mlp",
        "hidden": [128, 64],
    },
    "none": {
        "encoding": "population",
        "fields": 10,
        "width": 1.0,
        "gain": 1.0,
        "range_quantile": 0.005,
        "steps": 8,
        "neurons": 1024,
        "w_in": 0.02,
        "p_input": 0.25,
        "features": "both",
        "readout": "mlp",
        "hidden": [256, 256],
        "batch": 1024,
        "epochs": 60,
        "patience": 10,
    },
}


def profile_text(p: dict) -> str:
    return ", ".join(f"{k} {','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in p.items())


def train_profile(prev_torque: str, base: str = "none") -> dict[str, Any]:
    """The configuration defaults of ``nirc train`` for a torque input and base (TRAIN_PROFILES)."""
    if prev_torque not in TRAIN_PROFILES:
        from nirc.errors import NircError

        raise NircError(f"--prev-torque {prev_torque!r}: valid values are {', '.join(TRAIN_PROFILES)}")
    return {
        k: (list(v) if isinstance(v, list) else v)
        for k, v in TRAIN_PROFILES["none" if base != "none" else prev_torque].items()
    }


# the TrainConfig fields of a profile that belong to the liquid (models.liquid.LiquidConfig)
LIQUID_KEYS = ("neurons", "w_in", "p_input")

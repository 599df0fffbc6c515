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
  q), so it is a population code, a 1024-neuron liquid whose input synapses are scaled to the
  code's many spikes (w_in, P_input: the delta liquid's values saturate it), and an MLP readout on
  the liquid's and the input channels' counts (DESIGN §2: 0.086 on 80k simulated iCub samples).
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
        "neurons": 1024,
        "w_in": 0.05,
        "p_input": 0.05,
        "fields": 8,
        "width": 1.0,
        "gain": 1.0,
        "features": "both",
        "readout": "mlp",
        "hidden": [256, 128],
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

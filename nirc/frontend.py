"""Frontend: a trained ``model.pt`` (plain data, ``nirc.modelfile``) → IR graph.

Reads the model file as data; never imports ``models``.
"""

from __future__ import annotations

import numpy as np

from nirc.encoding import encoder_spec
from nirc.ir import Connection, Discretization, Graph, HostProgram, InputNode, OutputNode, Population
from nirc.modelfile import load_model
from nirc.readout import takes_prev_torque

LIQUID = "liquid"
INPUT = "input"


def readout_layers(state: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    layers, k = [], 0
    while f"readout.{k}.weight" in state:
        layers.append(
            (
                np.asarray(state[f"readout.{k}.weight"], dtype=np.float64),
                np.asarray(state[f"readout.{k}.bias"], dtype=np.float64),
            )
        )
        k += 1
    return layers


def model_to_graph(model: dict, source: str = "") -> Graph:
    cfg, st, norm = model["config"], model["state"], model["norm"]
    lq = cfg["liquid"]
    n = int(lq["neurons"])
    w_in = np.asarray(st["liquid.w_in"], dtype=np.float64)
    channels = w_in.shape[1]
    steps = int(cfg["steps"])
    control_dt = float(cfg.get("dt", 0.01))
    disc = Discretization(dt=control_dt / steps, steps_per_sample=steps)
    # per-neuron parameters (heterogeneous liquids) live in the state; scalars in the config
    per = {q: st.get(f"liquid.{q}", lq.get(q, 0.0)) for q in ("delta_i", "delta_v", "v_th", "bias")}
    pop = Population(LIQUID, n, **per, refractory=int(lq.get("refractory", 0)))
    kind = encoder_spec(str(cfg["encoding"])).kind  # what the chip's input receives
    host = HostProgram(
        encoding=cfg["encoding"],
        dof=int(cfg["dof"]),
        theta=np.asarray(model["encoder"]["theta"], dtype=np.float64),
        x_mean=np.asarray(norm["x_mean"], dtype=np.float64),
        x_std=np.asarray(norm["x_std"], dtype=np.float64),
        tau_mean=np.asarray(norm["tau_mean"], dtype=np.float64),
        tau_std=np.asarray(norm["tau_std"], dtype=np.float64),
        feat_mean=np.asarray(norm["feat_mean"], dtype=np.float64),
        feat_std=np.asarray(norm["feat_std"], dtype=np.float64),
        delta_std=np.asarray(norm.get("delta_std", np.ones(int(cfg["dof"]))), dtype=np.float64),
        layers=readout_layers(st),
        prev_torque=takes_prev_torque(cfg["prev_torque"]),
        residual=bool(cfg["residual"]),
        rate_gain=float(cfg.get("rate_gain", 0.5)),
        encoder_seed=int(cfg.get("seed", 0)),
        window_population=LIQUID,
        plant=str(cfg.get("plant", "")),
        joints=list(cfg.get("joints", [])),
    )
    return Graph(
        inputs={INPUT: InputNode(INPUT, channels, kind)},
        populations={LIQUID: pop},
        connections={
            "input_to_liquid": Connection("input_to_liquid", INPUT, LIQUID, w_in),
            # a sparse (CSR) recurrent weight stays sparse in the graph
            "liquid_to_liquid": Connection("liquid_to_liquid", LIQUID, LIQUID, st["liquid.w_rec"]),
        },
        outputs={"counts": OutputNode("counts", LIQUID)},
        discretization=disc,
        host=host,
        meta={"source": source, "source_kind": "model.pt", "control_dt": control_dt},
    )


def load_model_graph(path: str) -> Graph:
    return model_to_graph(load_model(path), source=str(path))

"""Frontend: a trained ``model.pt`` (plain data, ``nirc.modelfile``) → IR graph.

Reads the model file as data; never imports ``models``.
"""

from __future__ import annotations

import numpy as np

from nirc.encoding import encoder_params, encoder_spec
from nirc.ir import Connection, Discretization, Graph, HostProgram, InputNode, OutputNode, Population
from nirc.modelfile import load_model
from nirc.readout import prev_torque_mode

LIQUID = "liquid"
INPUT = "input"


def host_vectors(model: dict, dof: int) -> dict[str, np.ndarray]:
    """The encoder threshold and the normalisation statistics a host program carries (float64);
    files written before ``delta_std`` existed get a unit σ_Δ."""
    norm = model["norm"]
    vec = {k: np.asarray(norm[k], dtype=np.float64) for k in ("x_mean", "x_std", "tau_mean", "tau_std")}
    vec |= {k: np.asarray(norm[k], dtype=np.float64) for k in ("feat_mean", "feat_std")}
    vec["delta_std"] = np.asarray(norm.get("delta_std", np.ones(dof)), dtype=np.float64)
    vec["theta"] = np.asarray(model["encoder"]["theta"], dtype=np.float64)
    return vec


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


def liquid_graph(
    liquid: dict, state: dict, encoding: str, steps: int, control_dt: float, host: HostProgram | None = None
) -> Graph:
    """The spiking part: input → liquid (recurrent), the liquid's counts as the output. ``liquid``
    is the model config's liquid section, ``state`` holds ``liquid.w_in`` / ``liquid.w_rec`` (and
    per-neuron decays). Training runs this graph on the torch target to extract its features."""
    n = int(liquid["neurons"])
    w_in = np.asarray(state["liquid.w_in"], dtype=np.float64)
    disc = Discretization(dt=control_dt / int(steps), steps_per_sample=int(steps))
    # per-neuron parameters (heterogeneous liquids) live in the state; scalars in the config
    per = {q: state.get(f"liquid.{q}", liquid.get(q, 0.0)) for q in ("delta_i", "delta_v", "v_th", "bias")}
    pos = state.get("liquid.positions")
    pos = np.asarray(pos, dtype=np.float64) if pos is not None and np.shape(pos) == (n, 3) else None
    pop = Population(LIQUID, n, **per, refractory=int(liquid.get("refractory", 0)), positions=pos)
    kind = encoder_spec(str(encoding)).kind  # what the chip's input receives
    return Graph(
        inputs={INPUT: InputNode(INPUT, w_in.shape[1], kind)},
        populations={LIQUID: pop},
        connections={
            "input_to_liquid": Connection("input_to_liquid", INPUT, LIQUID, w_in),
            # a sparse (CSR) recurrent weight stays sparse in the graph
            "liquid_to_liquid": Connection("liquid_to_liquid", LIQUID, LIQUID, state["liquid.w_rec"]),
        },
        outputs={"counts": OutputNode("counts", LIQUID)},
        discretization=disc,
        host=host,
    )


def model_to_graph(model: dict, source: str = "") -> Graph:
    if model["config"].get("model", "lsm") == "snn":
        return snn_to_graph(model, source)
    cfg, st = model["config"], model["state"]
    steps = int(cfg["steps"])
    control_dt = float(cfg.get("dt", 0.01))
    readout = cfg.get("readout", {}) if isinstance(cfg.get("readout"), dict) else {}
    host = HostProgram(
        encoding=cfg["encoding"],
        dof=int(cfg["dof"]),
        **host_vectors(model, int(cfg["dof"])),
        layers=readout_layers(st),
        prev_torque=prev_torque_mode(cfg["prev_torque"]),
        residual=bool(cfg["residual"]),
        rate_gain=float(cfg.get("rate_gain", 0.5)),
        encoder_seed=int(cfg.get("seed", 0)),
        encoder_params=encoder_params(cfg, model["encoder"]),
        features=str(readout.get("features", cfg.get("features", "liquid"))),
        base=str(cfg.get("base") or "none"),
        torque_history=readout.get("torque_history", 1),
        window_population=LIQUID,
        plant=str(cfg.get("plant", "")),
        joints=list(cfg.get("joints", [])),
    )
    g = liquid_graph(cfg["liquid"], st, str(cfg["encoding"]), steps, control_dt, host)
    g.meta = {"source": source, "source_kind": "model.pt", "control_dt": control_dt}
    return g


def load_model_graph(path: str) -> Graph:
    return model_to_graph(load_model(path), source=str(path))


def snn_to_graph(model: dict, source: str = "") -> Graph:
    """A trained SNN (``config.model == "snn"``): its populations and connections as recorded in
    ``config.snn`` (plain data), weights ``snn.<connection>.weight`` / ``.bias``; the host reads
    the non-spiking output's membranes at the window's end (a "membrane" readout) and the state
    restarts at every sample as in training."""
    cfg, st = model["config"], model["state"]
    net = cfg["snn"]
    steps = int(cfg["steps"])
    control_dt = float(cfg.get("dt", 0.01))
    pops = {
        p["name"]: Population(
            p["name"],
            int(p["size"]),
            delta_i=p["delta_i"],
            delta_v=p["delta_v"],
            v_th=p["v_th"],
            bias=p["bias"],
            kind=str(p["kind"]),
        )
        for p in net["populations"]
    }
    conns = {
        c["name"]: Connection(
            c["name"],
            c["src"],
            c["dst"],
            np.asarray(st[f"snn.{c['name']}.weight"], dtype=np.float64),
            None if not c.get("bias") else np.asarray(st[f"snn.{c['name']}.bias"], dtype=np.float64),
        )
        for c in net["connections"]
    }
    inp = str(net["input"])
    channels = next(c.weight.shape[1] for c in conns.values() if c.src == inp)
    dof = int(cfg["dof"])
    host = HostProgram(
        encoding=cfg["encoding"],
        dof=dof,
        **host_vectors(model, dof),
        layers=readout_layers(st),
        prev_torque="none",
        residual=False,
        encoder_seed=int(cfg.get("seed", 0)),
        encoder_params=encoder_params(cfg, model["encoder"]),
        features="liquid",
        reset_per_sample=bool(cfg.get("reset_per_sample", True)),
        window_population=str(net["output"]),
        readout_kind="membrane",
        plant=str(cfg.get("plant", "")),
        joints=list(cfg.get("joints", [])),
    )
    return Graph(
        inputs={inp: InputNode(inp, channels, encoder_spec(str(cfg["encoding"])).kind)},
        populations=pops,
        connections=conns,
        outputs={"torque": OutputNode("torque", str(net["output"]))},
        discretization=Discretization(dt=control_dt / steps, steps_per_sample=steps),
        host=host,
        meta={
            "source": source,
            "source_kind": "model.pt",
            "model": "snn",
            "control_dt": control_dt,
            # the measured non-spiking baseline (models.snn.matching_ann), for the run report
            "ann_baseline": (model.get("history") or {}).get("ann_baseline"),
            "test_nmse_mean": (model.get("history") or {}).get("test_nmse_mean"),
        },
    )

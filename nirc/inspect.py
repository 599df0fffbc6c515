"""`nirc inspect`: what an artifact holds: populations, connections, cores and utilization,
quantization report, estimated energy per control step."""

from __future__ import annotations

from typing import Any

import numpy as np

from nirc.artifact import Artifact
from nirc.energy import load_profile
from nirc.energy.events import fan_out
from nirc.errors import NircError
from nirc.readout import prev_torque_mode
from nirc.sparse import nonzero_coords, nonzero_count


def estimated_energy_per_step(art: Artifact) -> dict[str, float] | None:
    """Energy per control sample from the calibration run's activity (an estimate before running)."""
    rep = art.manifest.get("reports", {})
    cal = rep.get("calibrate")
    if not cal or not cal.get("steps"):
        return None
    e = load_profile("loihi1")["events"]
    T = int(art.manifest["steps_per_sample"])
    steps = cal["steps"]
    neurons = sum(int(p["size"]) for p in art.manifest["populations"].values())
    spikes = sum(p["spikes"] for p in cal["populations"].values()) / steps * T
    fan: dict[str, float] = {}  # mean fan-out per source
    for c in art.connections():
        mean = float(np.mean(fan_out(c.weight))) if c.weight.shape[1] else 0.0
        fan[c.src] = fan.get(c.src, 0.0) + mean
    synops = sum(spikes * fan.get(p, 0) / max(1, len(cal["populations"])) for p in cal["populations"])
    hops = rep.get("place", {}).get("hops_per_step", 0.0) * T
    cal_steps = rep.get("calibrate", {}).get("steps", 1) or 1
    chip_hops = rep.get("place", {}).get("calibration_hops_chip", 0) / cal_steps * T
    host = art.manifest.get("host") or {}
    macs = sum(art.array(f"host/readout/{k}/weight").size for k in range(int(host.get("readout_layers", 0))))
    parts = {
        "synops": synops * e["synop"],
        "neuron_updates": neurons * T * e["update_inactive"],
        "spikes": spikes * e["spike"],
        "mesh_hops": hops * 0.5 * (e["hop_ew"] + e["hop_ns"]),
        "chip_hops": chip_hops * e["hop_chip"],
        "host_macs": macs * e["host_mac"],
    }
    parts["total"] = sum(parts.values())
    return parts


def inspect_dict(art: Artifact) -> dict[str, Any]:
    m = art.manifest
    cores = m.get("cores") or {}
    chip = m.get("chip") or {}
    core_rows = []
    conns = art.connections()  # once: a 10^5-neuron liquid's weight is rebuilt from 10^7 triplets
    for name in art.population_names():
        core = art.population_array_or_none(name, "core")
        if core is not None:
            core = np.asarray(core, dtype=np.int64).reshape(-1)
            ids, counts = np.unique(core, return_counts=True)
            # synapses onto each core: the nonzero entries of the rows (destinations) it holds
            per_core = np.zeros(int(core.max(initial=0)) + 1, np.int64)
            for conn in conns:
                if conn.dst == name:
                    rows, _ = nonzero_coords(conn.weight)
                    per_core += np.bincount(core[rows], minlength=per_core.size)
            for c, k in zip(ids.tolist(), counts.tolist(), strict=True):
                pos = cores.get("positions", [[0, 0]])[c] if cores.get("positions") else [0, 0]
                syn = int(per_core[c])
                row = {"core": c, "population": name, "neurons": k, "mesh_xy": pos, "synapses": syn}
                if chip:
                    row["neuron_utilization"] = k / chip["max_neurons_per_core"]
                    row["synaptic_memory_utilization"] = (
                        syn * chip["bits_per_synapse"] / 8 / chip["synaptic_memory_bytes"]
                    )
                core_rows.append(row)
    return {
        "file": art.path,
        "target": m["target"],
        "format": m["format"],
        "version": m["version"],
        "dt": m["dt"],
        "steps_per_sample": m["steps_per_sample"],
        "semantics": m["semantics"],
        "inputs": m["inputs"],
        "populations": m["populations"],
        "connections": {
            c.name: {**m["connections"][c.name], "nonzero": nonzero_count(c.weight)} for c in conns
        },
        "cores": {
            "count": cores.get("count"),
            "mesh": cores.get("mesh"),
            "chips": cores.get("chips", 1),
            "chip_shape": cores.get("chip_shape"),
            "map": core_rows,
        },
        "quantization": m.get("reports", {}).get("quantize"),
        "estimated_energy_per_step_j": estimated_energy_per_step(art),
        "host": m.get("host"),
        "warnings": m.get("warnings", []),
    }


def short_summary(art: Artifact) -> str:
    """One line: target, neurons, cores and chips, and the spike hops of the calibration run."""
    m = art.manifest
    n = sum(int(p["size"]) for p in m["populations"].values())
    cores = m.get("cores") or {}
    chips = int(cores.get("chips", 1) or 1)
    line = (
        f"target {m['target']}, {n} neurons in {len(m['populations'])} population(s), "
        f"{cores.get('count')} core(s) on {chips} chip(s)"
    )
    place = (m.get("reports") or {}).get("place")
    if place:
        line += f", {place.get('hops_per_step', 0.0):,.1f} mesh hops/step"
        if chips > 1:
            steps = (m.get("reports") or {}).get("calibrate", {}).get("steps", 0) or 1
            line += f" and {place.get('calibration_hops_chip', 0) / steps:,.1f} chip hops/step"
        line += " (calibration run)"
    return line


def host_line(h: dict[str, Any]) -> str:
    """The host program in one line: the encoder, what the readout sees and how it runs, the torque
    input, the plant (fields an older artifact lacks are left out)."""
    parts = []
    if h.get("encoding"):
        enc = h["encoding"] + " code"
        fields = (h.get("encoder_params") or {}).get("fields")
        parts.append(enc + (f" ({fields} fields per value)" if fields else ""))
    layers = h.get("readout_layers")
    if h.get("readout_kind") == "membrane":
        parts.append("readout: the window population's membranes (v after the window)")
    elif layers:
        on = {"liquid": "spike counts", "both": "spike counts + input counts", "input": "input counts"}
        what = on.get(h.get("features", "liquid"), h.get("features"))
        how = "int8" if h.get("readout_int8") else "float"
        parts.append(f"readout {layers}-layer ({how}) on {what}")
    mode = h.get("prev_torque")
    if mode is not None:
        try:
            mode = prev_torque_mode(mode)
        except NircError:  # shown as recorded; the artifact's validation names the problem
            mode = repr(mode)
        history = int(h.get("torque_history", 1) or 1)
        window = f" (last {history})" if mode != "none" and history > 1 else ""
        parts.append(f"torque input {mode}{window}")
    if h.get("base") and h["base"] != "none":
        parts.append(f"base {h['base']} added on the host")
    if h.get("reset_per_sample"):
        parts.append("state reset every sample")
    if h.get("plant"):
        parts.append(f"plant {h['plant']}")
    return "  host: " + ("; ".join(parts) if parts else "(no fields)")


def inspect_text(art: Artifact) -> str:
    d = inspect_dict(art)
    L = [
        f"{d['file']}: nirc artifact v{d['version']}, target {d['target']}",
        f"  time: dt {d['dt']:g} s, {d['steps_per_sample']} steps per control sample; "
        f"delay {d['semantics'].get('delay')}, reset {d['semantics'].get('reset')}",
    ]
    for n, i in d["inputs"].items():
        L.append(f"  input {n}: {i['size']} channels ({i['kind']})")
    for n, p in d["populations"].items():
        extra = f", scale {p['scale']:.4g}" if p.get("scale") else ""
        L.append(f"  population {n}: {p['size']} CUBA-LIF neurons, refractory {p['refractory']}{extra}")
    for n, c in d["connections"].items():
        L.append(
            f"  connection {n}: {c['src']} -> {c['dst']} {tuple(c['shape'])}, {c['nonzero']} synapses"
            + (" + bias" if c.get("bias") else "")
        )
    if d["host"]:
        L.append(host_line(d["host"]))
    cores = d["cores"]
    chips = cores.get("chips", 1)
    on = f", {chips} chips of {cores['chip_shape']}" if chips > 1 and cores.get("chip_shape") else ""
    L.append(f"  cores: {cores['count']} on a {cores['mesh']} mesh{on}")
    for r in cores["map"]:
        util = (
            f"  neurons {100 * r['neuron_utilization']:.0f}%"
            f"  syn-mem {100 * r['synaptic_memory_utilization']:.0f}%"
            if "neuron_utilization" in r
            else ""
        )
        L.append(
            f"    core {r['core']:3d} at {tuple(r['mesh_xy'])}: {r['population']} x{r['neurons']}, "
            f"{r['synapses']} synapses{util}"
        )
    q = d["quantization"]
    if q:
        L.append("  quantization (per tensor):")
        for name, t in q.get("tensors", {}).items():
            L.append(
                "    "
                + name
                + ": "
                + ", ".join(
                    f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in t.items()
                    if not isinstance(v, list | dict)
                )
            )
        for w in q.get("warnings", []):
            L.append(f"    warning: {w}")
    e = d["estimated_energy_per_step_j"]
    if e:
        L.append(
            f"  estimated energy per control step (calibration activity): {e['total'] * 1e9:.2f} nJ "
            + "("
            + ", ".join(f"{k} {v * 1e9:.2f}" for k, v in e.items() if k != "total")
            + " nJ)"
        )
    for w in d["warnings"]:
        L.append(f"  warning: {w}")
    return "\n".join(L)

"""Design rules as a list of named checks (nengo-loihi / Rockpool style).

Every check returns the violations it finds; ``validate`` runs them all and raises one
``DesignRuleError`` listing every violation. Messages name the node, the quantity, its value
and the limit, and say what to change.

The rules themselves are functions of plain values (:func:`decay_violations`,
:func:`threshold_violations`, :func:`host_violations`, :func:`steps_violations`): the graph checks
here apply them to the IR, and the loaders of ``model.pt`` (:mod:`nirc.modelfile`) and ``.nirc``
(:mod:`nirc.artifact`) apply the same functions to what they read, so a loaded model or artifact
is one the compiler could have produced (DESIGN §9).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nirc.errors import DesignRuleError
from nirc.ir import Graph
from nirc.loihi1 import MIN_DECAY_I, VTH_MAX
from nirc.passes.base import CompileContext
from nirc.sparse import nonzero_coords
from nirc.targets import target_spec

Check = Callable[[Graph, CompileContext], list[str]]


def check_connection_shapes(g: Graph, ctx: CompileContext) -> list[str]:
    out = []
    for c in g.connections.values():
        if c.src not in g.inputs and c.src not in g.populations:
            out.append(f"{c.name}: source {c.src!r} is not an input or population")
            continue
        if c.dst not in g.populations:
            out.append(f"{c.name}: target {c.dst!r} is not a population")
            continue
        want = (g.populations[c.dst].size, g.source_size(c.src))
        if c.weight.shape != want:
            out.append(f"{c.name}: weight shape {c.weight.shape} does not match {c.dst} x {c.src} = {want}")
    return out


def decay_violations(name: str, q: str, a: np.ndarray, integer: bool) -> list[str]:
    """δ_i, δ_v of population ``name`` (per neuron or scalar) in range, finite."""
    a = np.asarray(a, dtype=np.float64)
    lo, hi = (MIN_DECAY_I, 1.0) if q == "delta_i" and integer else (0.0, 1.0)
    bad = ~((a >= lo) & (a <= hi)) if lo > 0 else ~((a >= 0) & (a <= hi))  # NaN is bad too
    if np.any(bad):
        return [
            f"{name}: {q} = {a[bad].flat[0]:.6g} is outside [{lo:.6g}, {hi}] "
            f"({int(bad.sum())} neuron(s)); the discrete update needs 0 ≤ δ ≤ 1"
        ]
    return []


def threshold_violations(name: str, v_th: np.ndarray, integer: bool) -> list[str]:
    """Thresholds finite; > 0 on fixed point (a zero threshold fires on any positive voltage)."""
    v = np.asarray(v_th, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        return [f"{name}: v_th has non-finite values"]
    if integer and v.size and np.any(v <= 0):
        return [f"{name}: v_th = {v.min():.6g} must be > 0 on fixed point (vth ∈ [1, {VTH_MAX}])"]
    return []


def check_decays(g: Graph, ctx: CompileContext) -> list[str]:
    integer = target_spec(ctx.target).integer
    out = []
    for p in g.populations.values():
        for q in ("delta_i", "delta_v"):
            out += decay_violations(p.name, q, getattr(p, q), integer)
    return out


def check_thresholds(g: Graph, ctx: CompileContext) -> list[str]:
    integer = target_spec(ctx.target).integer
    return [
        v
        for p in g.populations.values()
        if p.kind == "lif"  # a non-spiking (li) population has no threshold
        for v in threshold_violations(p.name, p.v_th, integer)
    ]


def check_non_spiking(g: Graph, ctx: CompileContext) -> list[str]:
    """A non-spiking (li) population emits nothing: a connection from it would carry no events,
    so the graph means something the cores cannot do."""
    return [
        f"{c.name}: source {c.src!r} is a non-spiking (li) population, which never spikes; "
        "read its membrane on the host (window population) instead of connecting it"
        for c in g.connections.values()
        if c.src in g.populations and g.populations[c.src].kind == "li"
    ]


def check_fixedpoint_inputs(g: Graph, ctx: CompileContext) -> list[str]:
    if not target_spec(ctx.target).integer:
        return []
    return [
        f"{i.name}: input kind {i.kind!r} injects currents, but fixed-point cores take spikes only; "
        "use --encoding delta or rate, or a float target"
        for i in g.inputs.values()
        if i.kind != "spikes"
    ]


def check_reachable(g: Graph, ctx: CompileContext) -> list[str]:
    import networkx as nx  # here, not at the top: loading an artifact validates it, and networkx
    # would cost every `nirc sim` 0.25 s of start-up

    nxg = g.to_networkx()
    reach: set[str] = set()
    for i in g.inputs:
        reach |= nx.descendants(nxg, i)
    return [
        f"{p}: population receives no input (not reachable from any input)"
        for p in g.populations
        if p not in reach
    ]


HOST_VECTORS = {  # name: (length from "dims" | "dof" | "window", must be > 0)
    "x_mean": ("dims", False),
    "x_std": ("dims", True),
    "tau_mean": ("dof", False),
    "tau_std": ("dof", True),
    "feat_mean": ("window", False),
    "feat_std": ("window", True),
    "delta_std": ("dof", True),
}


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _is_number(v) -> bool:
    from nirc.limits import is_number

    return is_number(v)


def host_violations(
    fields: dict,
    vectors: dict[str, np.ndarray | None],
    layers: list[tuple[np.ndarray, np.ndarray]],
    window_size: int | None,
    channels: int,
) -> list[str]:
    """The host program (DESIGN §2): encoder, normalisation and readout.

    ``fields``: encoding, dof, prev_torque, residual, rate_gain, encoder_seed (as a manifest or a
    model config holds them, so their types are checked too); ``vectors``: theta and
    :data:`HOST_VECTORS`; ``layers``: the readout MLP (W [out, in], b [out]); ``window_size``: the
    readout's feature count, the window population's spike counts (``nirc.readout.readout_features``;
    None: the window population does not exist);
    ``channels``: the spiking part's input width.
    """
    from nirc.encoding import ENCODERS, encoder_params
    from nirc.errors import NircError
    from nirc.readout import (
        FEATURES,
        PREV_TORQUE_MODES,
        READOUT_BASES,
        check_torque_history,
        feature_width,
        takes_prev_torque,
    )

    out: list[str] = []
    enc, dof = fields.get("encoding"), fields.get("dof")
    spec = ENCODERS.get(enc) if isinstance(enc, str) else None
    if spec is None:
        out.append(f"host encoder: encoding {enc!r} is not one of {', '.join(ENCODERS)}")
    if not _is_int(dof) or dof < 1:
        return out + [f"host: dof = {dof!r} must be an integer ≥ 1 (the number of joints)"]
    prev = fields.get("prev_torque")
    if not (isinstance(prev, bool | np.bool_) or (isinstance(prev, str) and prev in PREV_TORQUE_MODES)):
        out.append(
            f"host: prev_torque = {str(prev)[:40]!r} must be one of {', '.join(PREV_TORQUE_MODES)} "
            "(or true/false)"
        )
        prev = False
    if not isinstance(fields.get("residual"), bool | np.bool_):
        out.append(f"host: residual = {str(fields.get('residual'))[:40]!r} must be true or false")
    elif fields["residual"] and not takes_prev_torque(prev):
        out.append("host: a residual readout adds the previous torque, but prev_torque is off")
    taps = fields.get("torque_history", 1)
    try:
        taps = check_torque_history(taps, "host readout: torque_history")
    except NircError as e:
        out.append(str(e))
        taps = 1
    if taps > 1 and not takes_prev_torque(prev):
        out.append(
            f"host readout: torque_history {taps} needs the previous-torque input (prev_torque is off)"
        )
    base = fields.get("base")
    if base is not None and (not isinstance(base, str) or base not in READOUT_BASES):
        out.append(f"host: base = {str(base)[:40]!r} must be one of {', '.join(READOUT_BASES)}")
    rate_gain = fields.get("rate_gain", 0.5)
    if not _is_number(rate_gain) or not rate_gain > 0:
        out.append(f"host encoder: rate_gain = {rate_gain!r} must be a finite number > 0")
    if not _is_int(fields.get("encoder_seed", 0)):
        out.append(f"host encoder: encoder_seed = {fields.get('encoder_seed')!r} must be an integer")
    joints, plant = fields.get("joints", []), fields.get("plant", "")
    if not isinstance(plant, str):
        out.append(f"host: plant = {plant!r} must be a name (a string)")
    if not isinstance(joints, list | tuple) or not all(isinstance(j, str) for j in joints):
        out.append(f"host: joints = {str(joints)[:60]!r} must be a list of joint names")
    elif joints and len(joints) != dof:
        out.append(f"host: joints names {len(joints)} joints, but dof = {dof}")
    if window_size is None:
        return out + [f"host: window population {fields.get('window_population')!r} does not exist"]
    dims = 3 * dof
    features = fields.get("features", "liquid")
    if not isinstance(features, str) or features not in FEATURES:
        out.append(f"host readout: features = {str(features)[:40]!r} must be one of {', '.join(FEATURES)}")
        features = "liquid"
    n_feat = feature_width(features, window_size, channels)  # nirc.readout.readout_features
    lengths = {"dims": dims, "dof": dof, "window": n_feat}
    stored = fields.get("encoder_params") or {}
    if not isinstance(stored, dict):
        out.append(f"host encoder: encoder_params = {str(stored)[:40]!r} must be a mapping")
        stored = {}
    params = None  # the encoder's checked parameters (channel count), once θ and the rest pass
    theta = vectors.get("theta")
    if theta is None or np.shape(theta) not in ((), (dims,)):
        out.append(f"host encoder: theta has shape {np.shape(theta)}, expected ({dims},) for {dof} joints")
    elif not np.all(np.isfinite(np.asarray(theta, dtype=np.float64))):
        out.append("host encoder: theta has non-finite values")
    elif spec is not None:  # the registry's own parameter ranges (θ > 0 for delta, ...)
        try:
            params = spec.check(
                dims, encoder_params(fields, {**stored, "theta": np.asarray(theta, dtype=np.float64)})
            )
        except (NircError, TypeError, ValueError) as e:
            out.append(f"host encoder: {e}")
            spec = None
    for k, (length, positive) in HOST_VECTORS.items():
        v = vectors.get(k)
        want = lengths[length]
        if v is None or np.shape(v) != (want,):
            out.append(f"host normalisation: {k} has shape {np.shape(v)}, expected ({want},)")
            continue
        a = np.asarray(v, dtype=np.float64)
        ok = np.isfinite(a) & (a > 0) if positive else np.isfinite(a)
        if not np.all(ok):
            need = "finite and > 0" if positive else "finite"
            out.append(
                f"host normalisation: {k} = {a[~ok].flat[0]:.6g} must be {need} ({int((~ok).sum())} value(s))"
            )
    if not layers:
        return out + ["host readout: no layers (the readout MLP is missing)"]
    torque_in = dof * taps if takes_prev_torque(prev) else 0
    n_in = n_feat + torque_in
    for k, (w, b) in enumerate(layers):
        if np.ndim(w) != 2 or np.shape(b) != (np.shape(w)[0],):
            out.append(
                f"host readout: layer {k} has weight shape {np.shape(w)} and bias shape {np.shape(b)}, "
                "expected [out, in] and [out]"
            )
            return out
        if not (
            np.all(np.isfinite(np.asarray(w, dtype=np.float64)))
            and np.all(np.isfinite(np.asarray(b, dtype=np.float64)))
        ):
            out.append(f"host readout: layer {k} has non-finite values")
        if np.shape(w)[1] != n_in:
            what = (
                f"({n_feat} {features} counts + {torque_in} previous torques)"
                if k == 0
                else "(the previous layer's outputs)"
            )
            out.append(f"host readout: layer {k} takes {np.shape(w)[1]} inputs, expected {n_in} {what}")
        n_in = np.shape(w)[0]
    if n_in != dof:
        out.append(f"host readout: last layer gives {n_in} outputs, expected {dof} joints")
    if spec is not None and params is not None and channels != spec.channels(dims, params):
        out.append(
            f"host encoder: {channels} input channels, expected {spec.channels(dims, params)} "
            f"for the {enc} encoder of 3 x {dof} values"
        )
    return out


def check_host(g: Graph, ctx: CompileContext) -> list[str]:
    h = g.host
    if h is None:
        return []
    win = g.populations.get(h.window_population)
    fields = {
        "encoding": h.encoding,
        "dof": h.dof,
        "prev_torque": h.prev_torque,
        "residual": h.residual,
        "rate_gain": h.rate_gain,
        "encoder_seed": h.encoder_seed,
        "window_population": h.window_population,
        "plant": h.plant,
        "joints": list(h.joints),
        "features": h.features,
        "base": h.base,
        "torque_history": h.torque_history,
        "encoder_params": {k: v for k, v in h.encoder_params.items() if k != "theta"},
    }
    vectors = {k: getattr(h, k) for k in ("theta", *HOST_VECTORS)}
    channels = sum(i.size for i in g.inputs.values())
    return host_violations(fields, vectors, h.layers, None if win is None else win.size, channels)


def steps_violations(steps, channels: int, neurons: int) -> list[str]:
    """Steps per sample: an integer ≥ 1 whose simulation fits this machine (nirc/limits.py)."""
    from nirc.errors import NircError
    from nirc.limits import check_steps

    try:
        check_steps(steps, channels, neurons, "steps_per_sample")
    except NircError as e:
        return [str(e)]
    return []


def check_resources(g: Graph, ctx: CompileContext) -> list[str]:
    channels = sum(i.size for i in g.inputs.values())
    neurons = sum(p.size for p in g.populations.values())
    return steps_violations(g.discretization.steps_per_sample, channels, neurons)


def _encoder_channels(h) -> int:
    """Channels of the host's encoder for 3·dof values (the registry's count, its parameters)."""
    from nirc.encoding import encoder_spec

    spec = encoder_spec(h.encoding)
    if not h.encoder_params:  # older models: the paper's two channels per value
        return 2 * 3 * h.dof
    return spec.channels(3 * h.dof, dict(h.encoder_params))


def _core_members(g: Graph):
    """(core id, population, neuron indices) for every core after partitioning."""
    for p in g.populations.values():
        if p.core is None:
            continue
        core = np.asarray(p.core).reshape(-1)
        order = np.argsort(core, kind="stable")  # by core; within a core ascending, as flatnonzero
        ids, starts = np.unique(core[order], return_index=True)
        for c, a, b in zip(ids, starts, np.r_[starts[1:], core.size], strict=True):
            yield int(c), p, order[a:b]


def check_core_limits(g: Graph, ctx: CompileContext) -> list[str]:
    """Per-core neurons, input axons, output axons, synaptic memory; cores per chip."""
    chip = ctx.chip
    if (
        chip is None
        or not target_spec(ctx.target).integer
        or all(p.core is None for p in g.populations.values())
    ):
        return []
    out = []
    cores: dict[int, dict] = {}
    for c, p, idx in _core_members(g):
        # sources: distinct (source node, index) pairs, one per bias channel
        info = cores.setdefault(c, {"neurons": 0, "sources": {}, "synapses": 0, "names": set()})
        info["neurons"] += len(idx)
        info["names"].add(p.name)
        for conn in g.incoming(p.name):
            _, cols = nonzero_coords(conn.weight[idx])
            seen = info["sources"].get(conn.src)
            info["sources"][conn.src] = np.unique(cols if seen is None else np.concatenate([seen, cols]))
            info["synapses"] += int(cols.size)
            if conn.bias is not None:
                info["sources"][f"{conn.name}.bias"] = np.zeros(1, np.int64)
    for info in cores.values():
        info["sources"] = sum(int(v.size) for v in info["sources"].values())
    # output axons: distinct destination cores per neuron and connection, summed per source core
    from nirc.passes.partition import output_axons_per_core

    out_axons: dict[int, int] = {}
    for conn in g.connections.values():
        src = g.populations.get(conn.src)
        if src is None or src.core is None or g.populations[conn.dst].core is None:
            continue
        per = output_axons_per_core(src.core, g.populations[conn.dst].core, conn.weight)
        for c in np.unique(src.core):
            out_axons[int(c)] = out_axons.get(int(c), 0) + int(per[c])
    for c, info in sorted(cores.items()):
        names = "/".join(sorted(info["names"]))
        tag = f"{names} (core {c})"
        if info["neurons"] > chip.max_neurons_per_core:
            out.append(
                f"{tag}: neurons ({info['neurons']}) exceed the per-core limit "
                f"({chip.max_neurons_per_core}); raise --max-neurons-per-core or let the partitioner split"
            )
        if info["sources"] > chip.max_input_axons:
            out.append(
                f"{tag}: input axons ({info['sources']}) exceed the per-core limit "
                f"({chip.max_input_axons}); split the population or raise --max-input-axons"
            )
        if info["synapses"] > chip.max_synapses_per_core:
            kib = info["synapses"] * chip.bits_per_synapse / 8 / 1024
            out.append(
                f"{tag}: synaptic memory ({kib:.1f} KiB, {info['synapses']} synapses) exceeds the "
                f"per-core limit ({chip.synaptic_memory_bytes / 1024:.0f} KiB); split the population or "
                "raise --synaptic-memory"
            )
        if out_axons.get(c, 0) > chip.max_output_axons:
            out.append(
                f"{tag}: output axons ({out_axons[c]}) exceed the per-core limit "
                f"({chip.max_output_axons}); raise --max-output-axons"
            )
    chips = chip.chips_for(len(cores))  # cores beyond one chip's fill further chips
    if chips > chip.max_chips:
        out.append(
            f"chip: cores used ({len(cores)}) need {chips} chips of {chip.max_cores} cores, more than "
            f"the limit ({chip.max_chips}); raise --max-chips or --max-cores"
        )
    return out


PRE_CHECKS: list[Check] = [
    check_connection_shapes,
    check_decays,
    check_thresholds,
    check_non_spiking,
    check_fixedpoint_inputs,
    check_reachable,
    check_host,
    check_resources,
]
POST_PARTITION_CHECKS: list[Check] = [check_core_limits]


def run_checks(g: Graph, ctx: CompileContext, checks: list[Check]) -> None:
    violations: list[str] = []
    for check in checks:
        violations += check(g, ctx)
    if violations:
        raise DesignRuleError(violations)


class Validate:
    name = "validate"
    requires: frozenset[str] = frozenset()
    ensures = frozenset({"valid"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        run_checks(g, ctx, PRE_CHECKS)
        g.reports[self.name] = {"checks": [c.__name__ for c in PRE_CHECKS], "violations": 0}
        return g


class ValidateResources:
    name = "validate_resources"
    requires = frozenset({"partitioned"})
    ensures = frozenset({"fits_chip"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        run_checks(g, ctx, POST_PARTITION_CHECKS)
        g.reports[self.name] = {"checks": [c.__name__ for c in POST_PARTITION_CHECKS], "violations": 0}
        return g

"""Cross-backend equivalence helper (in the style of tinygrad's ``helper_test_op``) and small artifacts.

:func:`check_backends` takes a function that compiles one graph for a given target, runs the
same seeded inputs (a raster whose length is not a multiple of T, a teacher-forced dataset of
two episodes, and a few closed-loop-style ``step`` calls) through the numpy reference and every
other backend case, compares shapes first and values second, and returns what it measured.

Tolerances are stated here, once, next to what was observed when they were set (synthetic
liquids of 40–64 neurons, T = 5–8, ~30 raster steps and 16 samples, seeds 0–2, CPU):

===========  =====================  ==============  ==========================  ===============
case         spikes                 counts          torque                      counters
===========  =====================  ==============  ==========================  ===============
torch64      identical              identical       rtol 1e-12 (observed: 0)    equal
onnx         identical              identical       rtol 1e-6 + atol 1e-9·σ_τ   equal
                                                    (observed ≤ 2.2e-16 abs,
                                                    ≤ 2e-14 rel, ≤ 7e-16·σ_τ)
torch32      agreement ≥ 99 %       not required    |Δτ| ≤ 0.05·σ_τ             not required
             (observed: 100 %)                      (observed: 0)
===========  =====================  ==============  ==========================  ===============

σ_τ is the artifact's per-joint torque scale (``host/tau_std``). float32 voltages differ from
float64 by ~1e-6; a spike flips only where a voltage lands that close to the threshold, and a
flipped spike changes a count by one, hence the torque bound in units of σ_τ rather than a
relative one. The liquid is chaotic: after a first flip the float32 raster drifts away from the
float64 one (observed on a 256-neuron delta liquid: first flip at step 17,014 of 20,000, 99.4 %
agreement overall), so the 99 % bound is for runs of a few thousand steps from reset. Cases
for other targets (the fixed-point backend) are passed through ``extra`` with their own, looser,
:class:`Tolerance`; only ``spikes/<P>`` keys of ``run_raster`` are compared (fixed point also
returns ``u/<P>``, ``v/<P>``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from nirc.artifact import Artifact
from nirc.hostprog import host_side

# ---------------------------------------------------------------------------------------------
# Tolerances (see the table in the module docstring)


@dataclass(frozen=True)
class Tolerance:
    """How close a backend must be to the numpy reference.

    ``min_spike_agreement``: fraction of (step, neuron) raster entries that must be equal (1.0:
    identical). ``counts_identical``: the per-sample spike counts of the window population.
    Torque passes where ``|τ − τ_ref| ≤ torque_rtol·|τ_ref| + torque_atol·σ_τ``.
    ``counters_equal``: every event counter of ``nirc.energy.Counters`` equal.
    """

    min_spike_agreement: float = 1.0
    counts_identical: bool = True
    torque_rtol: float = 1e-12
    torque_atol: float = 1e-12  # in units of σ_τ per joint
    counters_equal: bool = True


TORCH64 = Tolerance()
ONNX_DOUBLE = Tolerance(torque_rtol=1e-6, torque_atol=1e-9)
TORCH32 = Tolerance(
    min_spike_agreement=0.99, counts_identical=False, torque_rtol=0.0, torque_atol=0.05, counters_equal=False
)


@dataclass(frozen=True)
class BackendCase:
    """One backend configuration to compare against numpy: artifact target, load options, tolerance."""

    name: str
    target: str  # the artifact is compiled for this target and run by backends.<package>
    options: dict[str, Any] = field(default_factory=dict)
    tol: Tolerance = TORCH64
    package: str | None = None  # backends.<package>; default: the target's name


FLOAT_CASES: tuple[BackendCase, ...] = (
    BackendCase("torch64", "torch", {"dtype": "float64"}, TORCH64),
    BackendCase("torch32", "torch", {"dtype": "float32"}, TORCH32),
    BackendCase("onnx", "onnx", {}, ONNX_DOUBLE),
)


def load_backend(art: Artifact, package: str, **options: Any):
    """``backends.<package>.load(art, **options)``."""
    return importlib.import_module(f"backends.{package}").load(art, **options)


# ---------------------------------------------------------------------------------------------
# Seeded inputs and one pass of every executor call


@dataclass
class Inputs:
    raster: np.ndarray  # [steps, channels], steps not a multiple of T
    x: np.ndarray | None = None  # raw samples [N, 3·dof]
    prev_tau: np.ndarray | None = None  # [N, dof]
    episode: np.ndarray | None = None  # [N], two episodes
    sample_raster: np.ndarray | None = None  # encoder output of x (fresh encoder), [N·T, channels]


def seeded_inputs(art: Artifact, seed: int = 0, windows: int = 3, samples: int = 16) -> Inputs:
    """A raster of ``windows·T + T//2 + 1`` steps (0/1 or currents, per the input kind), and, when
    the artifact has a host program, ``samples`` raw control samples of a smooth random walk
    around the training statistics."""
    rng = np.random.default_rng(seed)
    ((name, inp),) = art.manifest["inputs"].items()
    T = int(art.manifest["steps_per_sample"])
    steps = windows * T + T // 2 + 1
    if inp["kind"] == "spikes":
        raster = (rng.random((steps, int(inp["size"]))) < 0.15).astype(np.uint8)
    else:
        raster = rng.random((steps, int(inp["size"])))
    if not art.manifest.get("host"):
        return Inputs(raster)
    h = host_side(art)
    walk = np.cumsum(rng.normal(0, 0.3, (samples, len(h.x_mean))), axis=0)
    x = h.x_mean + h.x_std * walk
    prev_tau = h.readout.tau_mean + h.readout.tau_std * rng.normal(0, 1, (samples, h.dof))
    episode = np.r_[np.zeros(samples // 2, dtype=np.int64), np.ones(samples - samples // 2, dtype=np.int64)]
    return Inputs(raster, x, prev_tau, episode, h.encode(x))


def run_all(ex, inp: Inputs, steps_per_sample: int, window: str | None) -> dict[str, Any]:
    """Every executor call on ``inp``; returns arrays and counters keyed by what produced them."""
    out: dict[str, Any] = {}
    ex.reset()
    ex.reset_counters()
    for k, v in ex.run_raster(inp.raster).items():
        if k.startswith("spikes/"):
            out[f"raster/{k}"] = np.asarray(v)
    out["raster/counters"] = ex.counters.as_dict()
    if inp.x is None:
        return out
    ex.reset()
    ex.reset_counters()
    spikes = np.asarray(ex.run_raster(inp.sample_raster)[f"spikes/{window}"])
    out["samples/counts"] = spikes.reshape(len(inp.x), steps_per_sample, -1).sum(1)
    if ex.host.membrane:  # a non-spiking window: the window-end membranes are the features
        ex.reset()
        out["samples/membranes"] = np.asarray(ex.counts_for(inp.x))
    ex.reset()
    ex.reset_counters()
    out["dataset/torque"] = np.asarray(ex.run_dataset(inp.x, inp.prev_tau, inp.episode))
    out["dataset/counters"] = ex.counters.as_dict()
    ex.reset()
    ex.reset_counters()
    half = len(inp.x) // 2
    out["step/torque"] = np.stack([np.asarray(ex.step(inp.x[k], inp.prev_tau[k])) for k in range(half)])
    out["step/counters"] = ex.counters.as_dict()
    return out


# ---------------------------------------------------------------------------------------------
# The helper


def compare(
    ref: dict[str, Any], got: dict[str, Any], tol: Tolerance, tau_scale: np.ndarray | None, label: str
) -> dict[str, float]:
    """Shapes first (every key, every array), then values; returns the measured differences."""
    assert set(got) == set(ref), f"{label}: outputs {sorted(got)} differ from the reference's {sorted(ref)}"
    for k, r in ref.items():
        if isinstance(r, np.ndarray):
            assert got[k].shape == r.shape, f"{label}: {k} has shape {got[k].shape}, reference {r.shape}"
    m: dict[str, float] = {}
    spikes = [k for k in ref if k.startswith("raster/spikes/")]
    agree = [np.mean(got[k] == ref[k]) for k in spikes]
    m["spike_agreement"] = float(min(agree)) if agree else 1.0
    assert m["spike_agreement"] >= tol.min_spike_agreement, (
        f"{label}: spike agreement {m['spike_agreement']:.6f} < {tol.min_spike_agreement}"
    )
    if "samples/counts" in ref:
        d = np.abs(got["samples/counts"] - ref["samples/counts"])
        m["counts_max_abs"] = float(d.max(initial=0))
        if tol.counts_identical:
            assert m["counts_max_abs"] == 0, f"{label}: spike counts differ by up to {m['counts_max_abs']}"
    if "samples/membranes" in ref:
        d = np.abs(got["samples/membranes"] - ref["samples/membranes"])
        m["membranes_max_abs"] = float(d.max(initial=0))
        scale = np.abs(ref["samples/membranes"]).max(initial=0)
        assert m["membranes_max_abs"] <= tol.torque_rtol * scale + tol.torque_atol * max(scale, 1e-300), (
            f"{label}: window-end membranes differ by up to {m['membranes_max_abs']:.3g} "
            f"(largest {scale:.3g})"
        )
    for key in ("dataset/torque", "step/torque"):
        if key not in ref:
            continue
        a, b = got[key], ref[key]
        d = np.abs(a - b)
        m[f"{key}_max_abs"] = float(d.max(initial=0))
        m[f"{key}_max_rel"] = float((d / np.maximum(np.abs(b), 1e-300)).max(initial=0))
        m[f"{key}_max_per_sigma"] = float((d / tau_scale).max(initial=0))
        bound = tol.torque_rtol * np.abs(b) + tol.torque_atol * tau_scale
        worst = np.unravel_index(np.argmax(d - bound), d.shape) if d.size else None
        assert np.all(d <= bound), (
            f"{label}: {key} differs by {d[worst]:.3g} at {worst} "
            f"(ref {b[worst]:.6g}, bound {bound[worst]:.3g})"
        )
    for key in [k for k in ref if k.endswith("/counters")]:
        if tol.counters_equal:
            diff = {c: (got[key][c], v) for c, v in ref[key].items() if got[key][c] != v}
            assert not diff, f"{label}: {key} differ (got, ref): {diff}"
    return m


def check_backends(
    make_artifact: Callable[[str], Artifact],
    seed: int = 0,
    cases: Sequence[BackendCase] = FLOAT_CASES,
    extra: Sequence[BackendCase] = (),
    **input_options: Any,
) -> dict[str, dict[str, float]]:
    """Run the same seeded inputs through numpy and every case; assert the tolerances; return the
    measured differences per case (``spike_agreement``, ``counts_max_abs``, torque max abs/rel/per σ).

    ``make_artifact(target)`` compiles the fixture's graph for ``target``. ``extra`` extends the
    comparison (e.g. ``BackendCase("fixedpoint", "fixedpoint", tol=Tolerance(...))``)."""
    ref_art = make_artifact("numpy")
    inp = seeded_inputs(ref_art, seed, **input_options)
    T = int(ref_art.manifest["steps_per_sample"])
    window = (ref_art.manifest.get("host") or {}).get("window_population")
    ref = run_all(load_backend(ref_art, "numpy"), inp, T, window)
    tau_scale = host_side(ref_art).readout.tau_std if ref_art.manifest.get("host") else None
    report = {}
    for case in (*cases, *extra):
        ex = load_backend(make_artifact(case.target), case.package or case.target, **case.options)
        report[case.name] = compare(ref, run_all(ex, inp, T, window), case.tol, tau_scale, case.name)
    return report


# ---------------------------------------------------------------------------------------------
# Small artifacts for tests (no plant needed)


def synthetic_dataset(n: int = 240, dof: int = 7, seed: int = 0):
    """A smooth random-walk ``nirc.dataset.Dataset`` of two episodes (train on the first 2/3)."""
    from nirc.dataset import Dataset

    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(0, 0.01, (n, dof)), axis=0)
    qd = np.gradient(q, 0.01, axis=0)
    qdd = np.gradient(qd, 0.01, axis=0)
    tau = np.cumsum(rng.normal(0, 0.05, (n, dof)), axis=0)
    episode = np.r_[np.zeros(n // 2), np.ones(n - n // 2)].astype(np.int64)
    meta = {
        "plant": "synthetic",
        "joints": [f"j{i}" for i in range(dof)],
        "units": {},
        "train_end": 2 * n // 3,
    }
    return Dataset(q, qd, qdd, tau, episode, 0.01, meta)


@cache
def trained_model(
    encoding: str = "delta",
    neurons: int = 64,
    steps: int = 8,
    seed: int = 0,
    features: str = "liquid",
    prev_torque: str = "applied",
    readout: str = "mlp",
    torque_history: int = 1,
) -> dict:
    """A small trained LSM model dict (a few epochs: accuracy is irrelevant, the program is what
    counts). ``features``/``prev_torque``/``readout`` select the absolute-state variants (e.g. a
    population code with skip features and no torque input)."""
    from models.liquid import LiquidConfig
    from models.lsm import TrainConfig, train_lsm

    cfg = TrainConfig(
        encoding=encoding,
        steps=steps,
        epochs=3,
        hidden=[32, 16],
        readout=readout,
        features=features,
        prev_torque=prev_torque,
        torque_history=torque_history,
        residual=prev_torque != "none",
        fields=5,
        liquid=LiquidConfig(neurons=neurons, seed=seed, w_in=0.3),
        seed=seed,
    )
    return train_lsm(synthetic_dataset(seed=seed), cfg, progress=False)


def model_graph(encoding: str = "delta", neurons: int = 64, steps: int = 8, **variant: str):
    from nirc.frontend import model_to_graph

    return model_to_graph(trained_model(encoding, neurons, steps, **variant))


def population_skip_graph(readout: str = "mlp"):
    """A population-coded model without torque input whose readout sees the liquid's and the input
    channels' counts (the no-torque profile of `nirc train`, small)."""
    return model_graph(
        "population", neurons=40, steps=6, features="both", prev_torque="none", readout=readout
    )


def torque_history_graph():
    """The recording profile's shape, small: delta code, liquid + input counts, a ridge readout
    that sees the last 3 torques (the host keeps the history)."""
    return model_graph("delta", neurons=40, steps=5, features="both", readout="ridge", torque_history=3)


def rich_graph(host: bool = True):
    """The LSM graph made to use every feature of the float programs: a refractory period of 2,
    a second population ``aux`` (liquid → aux → liquid), and biases on the input connection and
    on liquid → aux (arriving from step 1 on). T = 6."""
    from nirc.ir import Connection, Population

    g = model_graph("delta", neurons=48, steps=6)
    rng = np.random.default_rng(7)
    liq = g.populations["liquid"]
    liq.refractory = 2
    n, m = liq.size, 12
    g.populations["aux"] = Population(
        "aux", m, delta_i=rng.uniform(0.1, 0.5, m), delta_v=0.2, v_th=0.8, bias=0.01, refractory=0
    )
    w_la = rng.normal(0, 0.3, (m, n)) * (rng.random((m, n)) < 0.3)
    w_al = rng.normal(0, 0.2, (n, m)) * (rng.random((n, m)) < 0.3)
    g.connections["liquid_to_aux"] = Connection(
        "liquid_to_aux", "liquid", "aux", w_la, bias=rng.uniform(0.0, 0.1, m)
    )
    g.connections["aux_to_liquid"] = Connection("aux_to_liquid", "aux", "liquid", w_al)
    c = g.connections["input_to_liquid"]
    g.connections[c.name] = Connection(
        c.name, c.src, c.dst, c.weight, bias=rng.uniform(-0.02, 0.05, n) * (rng.random(n) < 0.5)
    )
    if not host:
        g.host = None
    return g


def compiler(graph_fn: Callable[[], Any]) -> Callable[[str], Artifact]:
    """``make_artifact(target)`` for :func:`check_backends`: compile a fresh copy of the graph (cached)."""
    from nirc.compiler import compile_graph

    cache: dict[str, Artifact] = {}

    def make(target: str) -> Artifact:
        if target not in cache:
            cache[target] = compile_graph(graph_fn(), target)
        return cache[target]

    return make


def snn_graph(host: bool = True, hidden: int = 24, seed: int = 3, reset_per_sample: bool = False):
    """A trained-SNN-shaped graph (DESIGN §2 "Trained spiking networks"): the delta model's input
    → a recurrent LIF layer ``hidden`` → a non-spiking (li) output ``out`` of dof neurons whose
    window-end membranes the host reads (a diagonal "membrane" readout). T = 6. The output
    population has a bias and δ_i < 1 (a CubaLI), so every term of the update is exercised."""
    from nirc.ir import Connection, Population

    g = model_graph("delta", neurons=48, steps=6)
    rng = np.random.default_rng(seed)
    ch, dof = g.inputs["input"].size, 7
    h = Population("hidden", hidden, delta_i=rng.uniform(0.2, 0.6, hidden), delta_v=0.25, v_th=1.0, bias=0.0)
    out = Population(
        "out", dof, delta_i=0.5, delta_v=rng.uniform(0.05, 0.3, dof), v_th=0.0, bias=0.02, kind="li"
    )
    w_in = rng.normal(0.1, 0.15, (hidden, ch)) * (rng.random((hidden, ch)) < 0.5)
    w_rec = rng.normal(0, 0.2, (hidden, hidden)) * (rng.random((hidden, hidden)) < 0.3)
    w_out = rng.normal(0, 0.4, (dof, hidden))
    g.populations = {"hidden": h, "out": out}
    g.connections = {
        "input_to_hidden": Connection("input_to_hidden", "input", "hidden", w_in),
        "hidden_to_hidden": Connection("hidden_to_hidden", "hidden", "hidden", w_rec),
        "hidden_to_out": Connection(
            "hidden_to_out", "hidden", "out", w_out, bias=rng.uniform(-0.05, 0.05, dof)
        ),
    }
    from nirc.ir import OutputNode

    g.outputs = {"torque": OutputNode("torque", "out")}
    if not host:
        g.host = None
        return g
    hp = g.host
    hp.window_population, hp.readout_kind = "out", "membrane"
    hp.layers = [(np.diag(rng.uniform(0.5, 2.0, dof)), rng.normal(0, 0.1, dof))]
    hp.feat_mean, hp.feat_std = np.zeros(dof), np.ones(dof)
    hp.prev_torque, hp.residual, hp.features = "none", False, "liquid"
    hp.reset_per_sample = reset_per_sample
    return g

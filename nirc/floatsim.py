"""The float network step of DESIGN §2, written once over numpy arrays and torch tensors (core:
the compiler's calibration, training, the numpy backend and the torch backend all run it; the
ONNX program is checked against it operation by operation in the tests).

Semantics per timestep t, for each population P (every connection takes one timestep)::

    d_P[t] = Σ_{c: input → P} x_c[t−1] · W_cᵀ  +  Σ_{c → P} bias_c · [t ≥ 1]       (input_drive)
    a_P[t] = d_P[t] + Σ_{c: Q → P} s_Q[t−1] · W_cᵀ                                 (network_step)
    (i, v, s)_P[t] = cuba_lif_step(i_P[t−1], v_P[t−1], a_P[t])                   (nirc.neuron)

``x_c[t]`` is the input row presented at step t (``x[−1]``: the last row before this run, zero
after a reset), ``s_Q`` a population's spikes, ``t`` counts steps since the last reset (a
connection bias is sent every step from the first and, like every input, arrives one step
later). Arrays may carry leading batch axes ([..., n]); the functions only add, multiply,
compare and call each connection's ``project`` (its product with Wᵀ), so numpy and torch
run the same code. Additions happen in connection order, input drive first.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nirc.neuron import LIFParams, cuba_lif_step

Array = Any  # numpy.ndarray or torch.Tensor


def _is_torch(x: Array) -> bool:
    return type(x).__module__.startswith("torch")


def delayed(last: Array, seq: Array) -> Array:
    """The row each step receives over a one-step connection: ``[last, seq[0], …, seq[−2]]``
    along the step axis (−2) of ``seq`` [..., steps, n]; ``last`` [..., n] is the row before."""
    if _is_torch(seq):
        import torch

        return torch.cat([last.unsqueeze(-2).to(seq.dtype), seq[..., :-1, :]], dim=-2)
    return np.concatenate([np.asarray(last, dtype=seq.dtype)[..., None, :], seq[..., :-1, :]], axis=-2)


def as_float(s: Array, like: Array) -> Array:
    """Spikes (bool) as the float type of ``like``, for the next step's products."""
    return s.to(like.dtype) if _is_torch(s) else s.astype(like.dtype)


@dataclass(frozen=True)
class Projection:
    """One connection as the step uses it: ``project(rows [..., src]) -> [..., dst]`` is the
    product with Wᵀ (dense, CSR or a torch tensor: the backend's choice), ``bias`` [dst] or None."""

    name: str
    src: str
    dst: str
    project: Callable[[Array], Array]
    bias: Array | None = None


def input_drive(
    projections: list[Projection], inputs: Mapping[str, Array], last: Mapping[str, Array], t0: int
) -> dict[str, Array]:
    """``d_P`` for every destination P of an input connection or a bias, for all steps of the run
    at once: [..., steps, n_P]. ``inputs``: the rows of this run per input, [..., steps, C];
    ``last``: each input's row before the run; ``t0``: steps since reset before the run."""
    drive: dict[str, Array] = {}
    for c in projections:
        if c.src in inputs:
            term = c.project(delayed(last[c.src], inputs[c.src]))
            drive[c.dst] = term if c.dst not in drive else drive[c.dst] + term
        if c.bias is not None:
            ref = next(iter(inputs.values()))
            if c.dst not in drive:
                shape = (*ref.shape[:-1], c.bias.shape[-1])
                drive[c.dst] = ref.new_zeros(shape) if _is_torch(ref) else np.zeros(shape, ref.dtype)
            first = 1 if t0 < 1 else 0  # the bias sent at step 0 arrives at step 1
            d = drive[c.dst]
            d[..., first:, :] = d[..., first:, :] + c.bias
    return drive


def network_step(
    populations: list[FloatPopulation],
    recurrent: list[Projection],
    i: Mapping[str, Array],
    v: Mapping[str, Array],
    refr: Mapping[str, Array | None],
    prev: Mapping[str, Array],
    drive: Mapping[str, Array | None],
    surrogate: Callable[[Array], Array] | None = None,
) -> tuple[dict[str, Array], dict[str, Array], dict[str, Array | None], dict[str, Array]]:
    """One timestep of the whole network (pure): ``a_P = d_P + Σ_c project_c(s_src[t−1])``, then
    :func:`nirc.neuron.cuba_lif_step` for every population.

    ``prev``: every population's spikes of the previous step as floats; ``drive``: ``d_P[t]``
    (None or absent: no input drive). Returns new ``(i, v, refr, spikes)`` (spikes bool; float
    0/1 with a surrogate gradient when training passes ``surrogate``, see ``cuba_lif_step``)."""
    ni, nv, nr, ns = {}, {}, {}, {}
    for p in populations:
        a = drive.get(p.name)
        for c in recurrent:
            if c.dst == p.name:
                term = c.project(prev[c.src])
                a = term if a is None else a + term
        if a is None:
            a = i[p.name] * 0.0
        ni[p.name], nv[p.name], ns[p.name], nr[p.name] = cuba_lif_step(
            i[p.name], v[p.name], refr[p.name], a, p.params, surrogate
        )
    return ni, nv, nr, ns


@dataclass
class FloatPopulation:
    name: str
    size: int
    params: LIFParams


@dataclass
class FloatConnection:
    name: str
    src: str
    dst: str
    weight: np.ndarray  # [dst, src]
    bias: np.ndarray | None = None


@dataclass
class FloatState:
    i: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    refr: dict[str, np.ndarray | None]
    last_spikes: dict[str, np.ndarray]  # spikes (or input row) of the previous step, by source name
    t: int = 0  # steps run since reset (connection biases arrive from step 1 on)


@dataclass
class FloatNetwork:
    inputs: dict[str, int]
    populations: list[FloatPopulation]
    connections: list[FloatConnection]
    _projections: list[Projection] = field(default_factory=list, repr=False)

    def initial_state(self) -> FloatState:
        z = {p.name: np.zeros(p.size) for p in self.populations}
        return FloatState(
            i={k: v.copy() for k, v in z.items()},
            v={k: v.copy() for k, v in z.items()},
            refr={
                p.name: (np.zeros(p.size, dtype=np.int64) if p.params.refractory > 0 else None)
                for p in self.populations
            },
            last_spikes={
                **{n: np.zeros(s) for n, s in self.inputs.items()},
                **{p.name: np.zeros(p.size) for p in self.populations},
            },
        )

    def projections(self) -> list[Projection]:
        """The connections as numpy projections (CSR for large sparse liquids)."""
        out = []
        for c in self.connections:
            m = _matrix(c.weight)
            fn = (
                _dense_projection(np.ascontiguousarray(m.T))
                if isinstance(m, np.ndarray)
                else _csr_projection(m)
            )
            out.append(Projection(c.name, c.src, c.dst, fn, c.bias))
        return out

    def run(
        self,
        rasters: dict[str, np.ndarray],
        state: FloatState,
        record_state: bool = False,
        state_ranges: bool = False,
    ) -> dict[str, np.ndarray]:
        """Advance ``state`` over ``steps`` rows of every input raster with :func:`network_step`;
        returns spikes per population (bool [steps, n]) and, with ``record_state``, ``i/<P>`` and
        ``v/<P>`` traces; with ``state_ranges``, ``max_abs_i/<P>`` and ``max_abs_v/<P>`` [n], the
        largest |i| and |v| of each neuron over the run (what the calibration needs, without
        [steps, n] traces: 3.2 GB for 2000 steps of a 100,000-neuron liquid)."""
        steps = len(next(iter(rasters.values()))) if rasters else 0
        out = {f"spikes/{p.name}": np.zeros((steps, p.size), dtype=bool) for p in self.populations}
        if record_state:
            for p in self.populations:
                out[f"i/{p.name}"] = np.zeros((steps, p.size))
                out[f"v/{p.name}"] = np.zeros((steps, p.size))
        if state_ranges:
            for p in self.populations:
                out[f"max_abs_i/{p.name}"] = np.zeros(p.size)
                out[f"max_abs_v/{p.name}"] = np.zeros(p.size)
        if steps == 0:
            return out
        if not self._projections:
            self._projections = self.projections()
        proj = self._projections
        x = {n: np.asarray(rasters[n], dtype=np.float64) for n in self.inputs}
        drive = input_drive(proj, x, state.last_spikes, state.t)
        recurrent = [c for c in proj if c.src not in self.inputs]
        prev = {p.name: state.last_spikes[p.name] for p in self.populations}
        i, v, refr = state.i, state.v, state.refr
        for t in range(steps):
            i, v, refr, s = network_step(
                self.populations, recurrent, i, v, refr, prev, {k: d[t] for k, d in drive.items()}
            )
            for p in self.populations:
                out[f"spikes/{p.name}"][t] = s[p.name]
                if record_state:
                    out[f"i/{p.name}"][t], out[f"v/{p.name}"][t] = i[p.name], v[p.name]
                if state_ranges:
                    for q, val in (("i", i[p.name]), ("v", v[p.name])):
                        m = out[f"max_abs_{q}/{p.name}"]
                        np.maximum(m, np.abs(val), out=m)
            prev = {k: as_float(b, i[k]) for k, b in s.items()}
        state.i, state.v, state.refr = dict(i), dict(v), dict(refr)
        for n in self.inputs:
            state.last_spikes[n] = x[n][-1]
        state.last_spikes.update(prev)
        state.t += steps
        return out


# below this a dense product is faster (the paper's 256-neuron liquid stays dense); at 1024 neurons and
# 10 % density the event product is twice the dense one (teacher-forced Baxter default: 553 vs 269
# samples/s, the same torques to the last bit)
SPARSE_MIN_NEURONS = 1024
SPARSE_MAX_DENSITY = 0.1


def _dense_projection(wt: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    return lambda x: x @ wt


def _csr_projection(m) -> Callable[[np.ndarray], np.ndarray]:
    """The product with a CSR weight: event-driven (only the synapses of nonzero sources, the same
    values as scipy's product: :mod:`nirc.sparse_events`) for one row at a time."""
    from nirc.sparse_events import event_product

    return event_product(m)


def _matrix(w):
    """Dense for small or dense weights, CSR for large sparse liquids (10,000 neurons); a weight
    that arrives as CSR (a sparse model file) is kept sparse unless it is small."""
    import scipy.sparse as sp

    if type(w).__module__.startswith("scipy.sparse"):
        small = w.shape[0] < SPARSE_MIN_NEURONS and w.shape[0] * w.shape[1] <= 1 << 22
        return w.toarray() if small else sp.csr_matrix(w, dtype=np.float64)
    if w.shape[0] < SPARSE_MIN_NEURONS or np.count_nonzero(w) > SPARSE_MAX_DENSITY * w.size:
        return w
    return sp.csr_matrix(w)

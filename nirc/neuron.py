"""The float current-based LIF neuron of DESIGN §2, written once for numpy and torch arrays.

Training (``models``), the numpy reference and the torch backend all call :func:`cuba_lif_step`;
the integer core of DESIGN §3 lives only in ``backends/fixedpoint`` and shares these equations,
not this code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Array = Any  # numpy.ndarray or torch.Tensor


@dataclass(frozen=True)
class LIFParams:
    """Per-population (scalar or per-neuron array) parameters of the discrete CUBA LIF.

    ``delta_i``/``delta_v`` are the per-step decay fractions of current and voltage,
    ``v_th`` the threshold, ``bias`` a constant added to v every step, ``refractory`` the
    number of steps after a spike during which v is held at 0 and cannot spike. ``spiking``
    False: the non-spiking leaky integrator (IR kind "li"), the same update without spike/reset.
    """

    delta_i: Array
    delta_v: Array
    v_th: Array
    bias: Array = 0.0
    refractory: int = 0
    spiking: bool = True


def cuba_lif_step(
    i: Array,
    v: Array,
    refr: Array | None,
    a: Array,
    p: LIFParams,
    surrogate: Callable[[Array], Array] | None = None,
) -> tuple[Array, Array, Array, Array | None]:
    """One timestep of the discrete current-based LIF (DESIGN §2).

    Equations, for input ``a[t]`` (weighted spikes of step t−1 plus connection biases)::

        i[t] = (1 − δ_i)·i[t−1] + a[t]
        v[t] = (1 − δ_v)·v[t−1] + i[t] + b
        s[t] = v[t] > θ_v
        v[t] = 0 where s[t]                         (the current is not reset)

    With a refractory period r > 0, for the r steps after a spike v is held at 0 and
    cannot spike, while i integrates as usual. ``refr`` counts the remaining refractory
    steps (None when r = 0).

    A non-spiking population (``p.spiking`` False) stops after the v update: no comparison,
    no reset, ``s`` all False.

    Works on numpy arrays and torch tensors alike (only arithmetic and comparisons).
    Returns ``(i, v, s, refr)`` with ``s`` boolean. Training passes ``surrogate``: a function
    of ``v − θ_v`` that returns the spikes as floats 0/1 (``v − θ_v > 0``) with a surrogate
    gradient; ``s`` is then that float tensor and the reset multiplies by ``1 − s`` (the same
    values). Refractory periods are not trained (``surrogate`` requires r = 0).
    """
    i = (1.0 - p.delta_i) * i + a
    v = (1.0 - p.delta_v) * v + i + p.bias
    if not p.spiking:
        return i, v, v != v, refr  # v != v: an all-False bool array of v's kind (v is finite)
    if surrogate is not None:
        if p.refractory > 0:
            raise ValueError("cuba_lif_step: a surrogate spike needs refractory 0")
        s = surrogate(v - p.v_th)
        return i, v * (1.0 - s), s, refr
    if refr is not None and p.refractory > 0:
        free = refr <= 0
        v = v * free  # held at 0 while refractory
        s = (v > p.v_th) & free
        refr = refr - 1 + (p.refractory + 1) * s  # bool * int promotes in numpy and torch
        refr = refr * (refr > 0)
    else:
        s = v > p.v_th
    v = v * (~s)
    return i, v, s, refr

"""The PSO search space as data (DESIGN §2, "PSO"): which configuration values a particle
sets, their ranges and kinds. ``models/pso.py`` reads it; nothing else defines a search range.

* the paper's space (delta, direct and rate encoders): n ∈ [100, 512] (int), P_input ∈
  [0.25, 0.85], C_ee ∈ [0.4, 1.7], C_ei ∈ [0.2, 1.5], C_ie ∈ [0.2, 1.5], C_ii ∈ [0.1, 0.7]
  (paper Table I, :data:`models.liquid.PSO_BOUNDS`);
* the absolute-state space (population and hybrid encoders): the liquid size up to 2048, P_input
  and the input weight scaled to the population code's many spikes, the four C's, the code's
  fields per value and peak rate (gain), and the readout kind (linear or MLP).

A position is a vector of floats, one per dimension; :func:`apply` rounds integer dimensions and
maps a choice dimension's [0, 1) value to one of its choices.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from models.liquid import PSO_BOUNDS
from nirc.errors import NircError


@dataclass(frozen=True)
class Dim:
    key: str  # a LiquidConfig field ("liquid") or a TrainConfig field ("config")
    lo: float
    hi: float
    kind: str = "float"  # "float" | "int" | "choice"
    part: str = "liquid"
    choices: tuple[str, ...] = ()

    def value(self, x: float):
        x = float(np.clip(x, self.lo, self.hi))
        if self.kind == "int":
            return int(round(x))
        if self.kind == "choice":
            return self.choices[
                min(len(self.choices) - 1, int((x - self.lo) / (self.hi - self.lo) * len(self.choices)))
            ]
        return x


PAPER_SPACE: tuple[Dim, ...] = (
    Dim("neurons", *PSO_BOUNDS["neurons"], kind="int"),
    *(Dim(k, *PSO_BOUNDS[k]) for k in ("p_input", "c_ee", "c_ei", "c_ie", "c_ii")),
)
ABSOLUTE_SPACE: tuple[Dim, ...] = (
    Dim("neurons", 100, 2048, kind="int"),
    Dim("p_input", 0.02, 0.25),
    Dim("w_in", 0.01, 0.3),
    *(Dim(k, *PSO_BOUNDS[k]) for k in ("c_ee", "c_ei", "c_ie", "c_ii")),
    Dim("fields", 4, 16, kind="int", part="config"),
    Dim("gain", 0.3, 1.0, part="config"),
    Dim("readout", 0.0, 1.0, kind="choice", part="config", choices=("linear", "mlp")),
)
ABSOLUTE_ENCODERS = ("population", "hybrid")


def space_for(cfg) -> tuple[Dim, ...]:
    """The search space of a base TrainConfig (by its encoder)."""
    return ABSOLUTE_SPACE if cfg.encoding in ABSOLUTE_ENCODERS else PAPER_SPACE


def with_bounds(space: tuple[Dim, ...], bounds: dict | None) -> tuple[Dim, ...]:
    """``space`` with some ranges narrowed (``{key: (lo, hi)}``); a range outside the space's is an error."""
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - {d.key for d in space})
    if unknown:
        raise NircError(f"PSO: no search dimension {unknown[0]!r}; valid: {', '.join(d.key for d in space)}")
    out = []
    for d in space:
        if d.key in bounds:
            lo, hi = (float(v) for v in bounds[d.key])
            if lo < d.lo or hi > d.hi or lo > hi:
                raise NircError(
                    f"PSO range for {d.key} [{lo}, {hi}] is outside the search space's [{d.lo}, {d.hi}]"
                )
            d = replace(d, lo=lo, hi=hi)
        out.append(d)
    return tuple(out)


def apply(base, space: tuple[Dim, ...], pos: np.ndarray):
    """The TrainConfig of a particle at ``pos`` (one value per dimension of ``space``)."""
    pos = np.asarray(pos, dtype=float)
    if pos.shape != (len(space),):
        raise NircError(f"PSO: a position has {pos.shape} values, the space {len(space)} dimensions")
    liquid = {d.key: d.value(x) for d, x in zip(space, pos, strict=True) if d.part == "liquid"}
    config = {d.key: d.value(x) for d, x in zip(space, pos, strict=True) if d.part == "config"}
    return replace(base, liquid=replace(base.liquid, **liquid), **config)


def describe(cfg, space: tuple[Dim, ...]) -> dict:
    """The searched values of a config (for the history and the report)."""
    return {d.key: getattr(cfg.liquid if d.part == "liquid" else cfg, d.key) for d in space}

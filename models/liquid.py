"""The liquid of DESIGN §2: n LIF neurons on a 3-D grid, distance-dependent random connectivity.

Connection probability from i to j is ``C_type · exp(−D_ij/λ)`` (paper eqs. j, k), clipped to 1,
with ``type`` ∈ {ee, ei, ie, ii} (pre→post, e = excitatory, i = inhibitory); self-connections
are allowed as in the paper. Input channels connect only to excitatory neurons, each with
probability ``P_input``. Weights are drawn once from the seed and never trained.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from nirc.errors import NircError
from nirc.neuron import LIFParams

# Paper Table I: the search ranges, also the validity bounds of a liquid config.
PSO_BOUNDS = {
    "neurons": (100, 512),
    "p_input": (0.25, 0.85),
    "c_ee": (0.4, 1.7),
    "c_ei": (0.2, 1.5),
    "c_ie": (0.2, 1.5),
    "c_ii": (0.1, 0.7),
}


@dataclass
class LiquidConfig:
    neurons: int = 128
    p_input: float = 0.5
    c_ee: float = 0.6
    c_ei: float = 0.8
    c_ie: float = 0.8
    c_ii: float = 0.3
    lam: float = 2.0  # λ, in grid units
    inhibitory_fraction: float = 0.2
    # weight magnitudes (in units of the threshold); sign from the presynaptic type
    w_in: float = 0.08
    w_ee: float = 0.15
    w_ei: float = 0.3
    w_ie: float = 0.3
    w_ii: float = 0.15
    delta_i: float = 0.3  # per-step current decay (τ_syn ≈ 3 steps)
    delta_v: float = 0.1  # per-step voltage decay (τ_mem ≈ 10 steps)
    v_th: float = 1.0
    bias: float = 0.0
    refractory: int = 0
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def validate(self, strict_paper_bounds: bool = True) -> None:
        for key, (lo, hi) in PSO_BOUNDS.items():
            val = getattr(self, key)
            if strict_paper_bounds and not (lo <= val <= hi):
                raise NircError(f"liquid: {key} = {val} is outside the paper's range [{lo}, {hi}]")
        if self.neurons < 1:
            raise NircError(f"liquid: neurons must be ≥ 1, got {self.neurons}")
        if not 0 <= self.inhibitory_fraction < 1:
            raise NircError(f"liquid: inhibitory_fraction must be in [0, 1), got {self.inhibitory_fraction}")
        for k in ("delta_i", "delta_v"):
            v = getattr(self, k)
            if not 0 < v <= 1:
                raise NircError(f"liquid: {k} must be in (0, 1], got {v}")
        if self.v_th <= 0:
            raise NircError(f"liquid: v_th must be > 0, got {self.v_th}")

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LiquidConfig:
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})

    def lif_params(self) -> LIFParams:
        return LIFParams(self.delta_i, self.delta_v, self.v_th, self.bias, self.refractory)


def grid_positions(n: int) -> np.ndarray:
    """First n points of the smallest near-cubic integer grid holding n points, [n, 3]."""
    a = max(1, round(n ** (1 / 3)))
    dims = [a, a, a]
    k = 0
    while dims[0] * dims[1] * dims[2] < n:
        dims[k % 3] += 1
        k += 1
    g = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
    return g[:n].astype(np.float64)


@dataclass
class Liquid:
    w_in: np.ndarray  # [n, channels]
    w_rec: np.ndarray  # [n, n], [post, pre]
    positions: np.ndarray  # [n, 3]
    inhibitory: np.ndarray  # [n] bool


def build_liquid(cfg: LiquidConfig, channels: int) -> Liquid:
    """Draw the fixed liquid from ``cfg.seed`` (same seed → same liquid)."""
    rng = np.random.default_rng(cfg.seed)
    n = int(cfg.neurons)
    pos = grid_positions(n)
    inhib = np.zeros(n, dtype=bool)
    inhib[rng.choice(n, size=int(round(cfg.inhibitory_fraction * n)), replace=False)] = True
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)  # [post, pre]
    pre_i, post_i = inhib[None, :], inhib[:, None]
    c = np.where(~pre_i & ~post_i, cfg.c_ee, 0.0) + np.where(~pre_i & post_i, cfg.c_ei, 0.0) \
        + np.where(pre_i & ~post_i, cfg.c_ie, 0.0) + np.where(pre_i & post_i, cfg.c_ii, 0.0)
    prob = np.clip(c * np.exp(-d / cfg.lam), 0.0, 1.0)
    connected = rng.random((n, n)) < prob
    mag = np.where(~pre_i & ~post_i, cfg.w_ee, 0.0) + np.where(~pre_i & post_i, cfg.w_ei, 0.0) \
        + np.where(pre_i & ~post_i, cfg.w_ie, 0.0) + np.where(pre_i & post_i, cfg.w_ii, 0.0)
    jitter = rng.uniform(0.5, 1.5, size=(n, n))
    w_rec = connected * mag * jitter * np.where(pre_i, -1.0, 1.0)
    in_mask = (rng.random((n, channels)) < cfg.p_input) & ~inhib[:, None]
    w_in = in_mask * cfg.w_in * rng.uniform(0.5, 1.5, size=(n, channels))
    return Liquid(w_in=w_in, w_rec=w_rec, positions=pos, inhibitory=inhib)

"""The float readout of DESIGN §2 (host side): MLP on [normalized spike counts, previous torque].

    z0 = [(counts − μ_c)/σ_c, (τ_prev − μ_τ)/σ_τ]        (τ_prev only with prev_torque on)
    z_{l+1} = relu(W_l z_l + b_l)  (linear last layer)
    τ̂ = z_L·σ_τ + μ_τ                     (direct)
    τ̂ = τ_prev + z_L·σ_Δ                   (residual: the MLP predicts the change, scaled by the
                                             training split's per-joint std of τ[k] − τ[k−1])

Shared by training (through torch, same equations) and the float backends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def mlp_forward(layers: list[tuple[np.ndarray, np.ndarray]], z: np.ndarray) -> np.ndarray:
    """ReLU MLP; ``layers`` is a list of (W [out, in], b [out]); the last layer is linear."""
    for k, (w, b) in enumerate(layers):
        z = z @ w.T + b
        if k < len(layers) - 1:
            z = np.maximum(z, 0.0)
    return z


def mlp_macs(layers: list[tuple[np.ndarray, np.ndarray]]) -> int:
    """Multiply-accumulates of one readout evaluation."""
    return int(sum(w.size for w, _ in layers))


@dataclass
class ReadoutSpec:
    """Everything the host needs to turn spike counts into torque."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    feat_mean: np.ndarray
    feat_std: np.ndarray
    tau_mean: np.ndarray
    tau_std: np.ndarray
    prev_torque: bool
    residual: bool
    delta_std: np.ndarray | None = None  # σ_Δ, needed when residual

    def inputs(self, counts: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        """The normalized readout input z0 (see module docstring)."""
        f = (np.asarray(counts, dtype=np.float64) - self.feat_mean) / self.feat_std
        if not self.prev_torque:
            return f
        p = (np.asarray(prev_tau, dtype=np.float64) - self.tau_mean) / self.tau_std
        return np.concatenate([f, p], axis=-1)

    def finish(self, out_norm: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        """Residual connection and de-normalization of the last layer's output."""
        if self.residual:
            return np.asarray(prev_tau, dtype=np.float64) + out_norm * self.delta_std
        return out_norm * self.tau_std + self.tau_mean

    def __call__(self, counts: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        return self.finish(mlp_forward(self.layers, self.inputs(counts, prev_tau)), prev_tau)
